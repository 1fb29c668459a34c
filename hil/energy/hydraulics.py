"""Flow-dependent hydraulic loss of one HDU (docs/model.md §2.6, paper Eqs. 36–38): model P's valve and pipe parts.

Velocities v are piston velocities ṡ in m/s (+ = extension), element-wise over any shape. The valve is model P's
fixed orifice A0 per metering edge; each flow path is a hose, one metering edge and one valve↔chamber passage.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numba.extending import register_jitable
from numpy.typing import ArrayLike, NDArray

from hil.leg.params import LEG, Hdu, Leg, Lines, Oil, Pipe

Array = NDArray[np.float64]

RE_TURBULENT = 2300.0  # above it λ follows Blasius [A]; the leg's flows stay below 500


def chamber_flows(v: ArrayLike, hdu: Hdu = LEG.hdu) -> tuple[Array, Array]:
    """(q_in, q_out) in m³/s, both ≥ 0: supply → receiving chamber, emptying chamber → tank.

    Extending fills the cap side (A1) and empties the rod side (A2); retracting the reverse.
    """
    v = np.asarray(v, dtype=float)
    speed = np.abs(v)
    extending = v >= 0.0
    q_in = np.where(extending, hdu.A1, hdu.A2) * speed
    q_out = np.where(extending, hdu.A2, hdu.A1) * speed
    return q_in, q_out


def valve_pressure_drop(q: ArrayLike, hdu: Hdu = LEG.hdu, oil: Oil = LEG.oil) -> Array:
    """Eq. 36, one metering edge of fixed area A0: Δp = (ρ/2)^(1/(2m)) · (|q|/(C_q A0))^(1/m), Pa."""
    m = hdu.throttle_index
    return (oil.rho / 2.0) ** (1.0 / (2.0 * m)) * (np.abs(np.asarray(q, dtype=float)) / (hdu.C_q * hdu.A0)) ** (1.0 / m)


def reynolds_number(q: ArrayLike, pipe: Pipe, oil: Oil = LEG.oil) -> Array:
    """Re = |q|·d / (A_p·ν)."""
    return np.abs(np.asarray(q, dtype=float)) * pipe.d / (pipe.area * oil.nu)


def pipe_coefficients(pipe: Pipe, oil: Oil = LEG.oil) -> tuple[float, float, float, float]:
    """(laminar, local, Blasius, Re per flow) of one pipe: the constants of :func:`pipe_drop_kernel`.

    laminar  C·μ·L / (2 d² A_p)                     Pa·s/m³   (Eq. 38, λ = C/Re: Δp ∝ |q|)
    local    ζ·ρ / (2 A_p²)                          Pa·s²/m⁶  (Eq. 37: Δp ∝ q²)
    Blasius  0.3164·(d/(A_p ν))^−0.25·(L/d)·ρ/(2 A_p²)         (Eq. 38 above Re 2300: Δp ∝ |q|^1.75)
    Re/q     d / (A_p·ν)                             s/m³
    """
    area = pipe.area
    re_per_q = pipe.d / (area * oil.nu)
    laminar = pipe.lam_C * oil.mu * pipe.length / (2.0 * pipe.d**2 * area)
    local = pipe.zeta * oil.rho / (2.0 * area**2)
    blasius = 0.3164 * re_per_q**-0.25 * (pipe.length / pipe.d) * oil.rho / (2.0 * area**2)
    return laminar, local, blasius, re_per_q


@register_jitable
def along_drop_kernel(q: Any, laminar: float, blasius: float, re_per_q: float) -> tuple[Any, Any]:
    """(Δp, dΔp/d|q|) of Eq. 38 at flow |q| (m³/s): laminar C·μ·L·|q|/(2 d² A_p), Blasius above Re 2300.

    The one form of the law: plain arithmetic that runs element-wise on numpy arrays and compiles with numba on
    floats (the rig's plant, the accounting's kernel); the branch is a 0/1 factor, |q|^1.75 two square roots.
    """
    a = np.abs(q)
    turbulent = 1.0 * (a * re_per_q >= RE_TURBULENT)
    a34 = np.sqrt(a * np.sqrt(a))  # |q|^0.75
    drop = laminar * a + turbulent * (blasius * a * a34 - laminar * a)
    slope = laminar + turbulent * (1.75 * blasius * a34 - laminar)
    return drop, slope


@register_jitable
def pipe_drop_kernel(q: Any, laminar: float, local: float, blasius: float, re_per_q: float) -> tuple[Any, Any]:
    """(Δp, dΔp/d|q|) of one pipe, local (Eq. 37) plus along-path (Eq. 38), at flow |q|; Pa, Pa·s/m³."""
    a = np.abs(q)
    drop, slope = along_drop_kernel(a, laminar, blasius, re_per_q)
    return drop + local * a * a, slope + 2.0 * local * a


def local_pressure_drop(q: ArrayLike, pipe: Pipe, oil: Oil = LEG.oil) -> Array:
    """Eq. 37: Δp = ζ·ρ·q² / (2 A_p²), Pa."""
    q = np.asarray(q, dtype=float)
    return pipe_coefficients(pipe, oil)[1] * q * q


def along_pressure_drop(q: ArrayLike, pipe: Pipe, oil: Oil = LEG.oil) -> Array:
    """Eq. 38: Δp = λ(Re)·(L/d)·ρ q² / (2 A_p²), Pa, with λ = C/Re (Table 3) or Blasius 0.3164·Re^−0.25 above 2300.

    The laminar branch is written as C·μ·L·|q| / (2 d² A_p), which is the same law without dividing by Re at q = 0.
    """
    laminar, _, blasius, re_per_q = pipe_coefficients(pipe, oil)
    return along_drop_kernel(np.asarray(q, dtype=float), laminar, blasius, re_per_q)[0]


def pipe_pressure_drop(q: ArrayLike, pipe: Pipe, oil: Oil = LEG.oil) -> Array:
    """Local plus along-path drop of one pipe segment, Pa."""
    return pipe_drop_kernel(np.asarray(q, dtype=float), *pipe_coefficients(pipe, oil))[0]


def line_coefficients(lines: Lines = LEG.lines, oil: Oil = LEG.oil) -> Array:
    """(2, 8): the line between the valve and each chamber's metering edge, as :func:`pipe_coefficients` of its hose
    (columns 0-3) and of the chamber's passage (4-7); row 0 chamber 1 (cap side), row 1 chamber 2 (rod side).

    Every metering edge of a chamber has the same line in series: its supply edge (P→A, P→B) the supply hose and the
    passage into the chamber, its return edge (A→T, B→T) the passage out and the return hose, the two hoses alike
    (model P's flow paths, :func:`flow_paths`). The simulated rig's valve law runs through them
    (:func:`hil.leg.valve.valve_flows`), so the pipe loss model P accounts is the one the plant dissipates.
    """
    hose = pipe_coefficients(lines.hose, oil)
    return np.array([[*hose, *pipe_coefficients(passage, oil)] for passage in (lines.passage1, lines.passage2)])


@register_jitable
def line_drop_kernel(q: Any, line: Array) -> tuple[Any, Any]:
    """(Δp, dΔp/d|q|) of one chamber's line (a row of :func:`line_coefficients`) at flow |q|: hose plus passage."""
    hose, hose_slope = pipe_drop_kernel(q, line[0], line[1], line[2], line[3])
    passage, passage_slope = pipe_drop_kernel(q, line[4], line[5], line[6], line[7])
    return hose + passage, hose_slope + passage_slope


@dataclass(frozen=True)
class FlowPaths:
    """Flows (m³/s) and pressure drops (Pa) of the in-path and the out-path of one HDU, element-wise."""

    q_in: Array
    q_out: Array
    dp_hose_in: Array  # supply hose
    dp_valve_in: Array  # metering edge P→A (extending) or P→B (retracting)
    dp_passage_in: Array  # passage of the receiving chamber
    dp_passage_out: Array  # passage of the emptying chamber
    dp_valve_out: Array  # metering edge A→T or B→T
    dp_hose_out: Array  # return hose

    @property
    def valve_power(self) -> Array:
        """Σ Δp·q over the two metering edges, W."""
        return self.dp_valve_in * self.q_in + self.dp_valve_out * self.q_out

    @property
    def pipe_power(self) -> Array:
        """Σ Δp·q over hoses and passages, W."""
        in_path = (self.dp_hose_in + self.dp_passage_in) * self.q_in
        return in_path + (self.dp_passage_out + self.dp_hose_out) * self.q_out


def flow_paths(v: ArrayLike, leg: Leg = LEG) -> FlowPaths:
    """Both flow paths of one HDU at piston velocity v (m/s)."""
    v = np.asarray(v, dtype=float)
    q_in, q_out = chamber_flows(v, leg.hdu)
    lines, oil = leg.lines, leg.oil
    cap_in, rod_in = pipe_pressure_drop(q_in, lines.passage1, oil), pipe_pressure_drop(q_in, lines.passage2, oil)
    cap_out, rod_out = pipe_pressure_drop(q_out, lines.passage1, oil), pipe_pressure_drop(q_out, lines.passage2, oil)
    extending = v >= 0.0
    return FlowPaths(
        q_in=q_in,
        q_out=q_out,
        dp_hose_in=pipe_pressure_drop(q_in, lines.hose, oil),
        dp_valve_in=valve_pressure_drop(q_in, leg.hdu, oil),
        dp_passage_in=np.where(extending, cap_in, rod_in),
        dp_passage_out=np.where(extending, rod_out, cap_out),
        dp_valve_out=valve_pressure_drop(q_out, leg.hdu, oil),
        dp_hose_out=pipe_pressure_drop(q_out, lines.hose, oil),
    )


def hydraulic_loss_power(v: ArrayLike, leg: Leg = LEG) -> tuple[Array, Array]:
    """Model P's hydraulic loss power of one HDU split as (valve, pipe), W, element-wise in v."""
    paths = flow_paths(v, leg)
    return paths.valve_power, paths.pipe_power
