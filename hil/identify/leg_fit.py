"""The identified leg: both fits on the signals, and a Leg with what they determined (the rest as it was).

Two sets of equations, fitted apart because they share no parameter: flow continuity (hil.identify.flow: A0, p_s,
C_ip and the oil's viscosity ν, through the lines' laminar drop in series with the valve's edges) and the force
balance (hil.identify.force: link masses, F_c, F_s, B_p). Pure: signals and a leg in, estimates and a leg out.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

from hil.identify.flow import fit_flow
from hil.identify.force import fit_force
from hil.identify.lsq import Estimate, Fit
from hil.identify.signals import Signals
from hil.leg.params import Leg


@dataclass(frozen=True)
class Identification:
    """What the logs determined: the fits, every estimate (fitted or kept), and the leg they give."""

    fits: dict[str, Fit]
    estimates: tuple[Estimate, ...]
    leg: Leg

    @property
    def not_identified(self) -> tuple[Estimate, ...]:
        return tuple(e for e in self.estimates if not e.identified)


def with_estimates(leg: Leg, estimates: tuple[Estimate, ...]) -> Leg:
    """``leg`` with every identified estimate put in its place (the others keep ``leg``'s value)."""
    value = {e.name: e.value for e in estimates if e.identified}
    hdu = {k: value[k] for k in ("A0", "p_s", "C_ip", "B_p") if k in value}
    friction = {k: value[k] for k in ("F_c", "F_s") if k in value}
    oil = {k: value[k] for k in ("nu",) if k in value}
    m = tuple(value.get(f"m{i + 1}", leg.masses.m[i]) for i in range(3))
    return replace(leg, hdu=replace(leg.hdu, **hdu), friction=replace(leg.friction, **friction),
                   oil=replace(leg.oil, **oil), masses=replace(leg.masses, m=m))  # fmt: skip


def identify(signals: Signals, leg: Leg, on_iteration: Callable[[str], None] | None = None) -> Identification:
    """Fit both sets of equations on ``signals`` from ``leg``'s values (the nominal of every estimate).
    ``on_iteration(stage)`` is called at each optimiser iteration (a progress bar)."""
    fits = {}
    for stage, fitter in (("flow", fit_flow), ("force", fit_force)):
        fits[stage] = fitter(signals, leg, on_iteration=(lambda s=stage: on_iteration(s)) if on_iteration else None)
    estimates = (*fits["flow"].estimates, *fits["force"].estimates)
    return Identification(fits, estimates, with_estimates(leg, estimates))
