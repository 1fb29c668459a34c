"""The mismatch campaign: the service, tuned for the nominal leg, against simulated rigs whose leg differs from it.

Each case is a rig leg (:func:`rig_leg`: the nominal :data:`hil.leg.params.LEG` with some parameters scaled) run in
lockstep against the shipped configuration at the demo's 100 Hz on the Table-8 line and the swing gait. A case
passes when the peak foot error over the tracking window (forward kinematics of the measured displacements, as
``hil demo`` reports it) is within 1 % of the path's travel on both axes, the service is still active at the end,
and it never sent an unvalidated command: an enabled valve command only while active, finite and within ±u_max, and
none that the rig's firmware rejected.

The ranges are issue 22's (the service assumes the nominal leg): valve rated area A0 x0.7-1.3, supply p_s 8-12 MPa,
friction (F_c, F_s) and viscous damping B_p x0.5-2, link masses x0.8-1.5, internal leakage C_ip x1-5, oil viscosity
x0.5-3; each alone at both ends, four combined corners, and seeded random combinations. tests/test_mismatch.py runs
the grid; ``python -m hil.sim.mismatch`` prints the table (RELIABILITY.md carries it).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, replace

import numpy as np

from hil.cycle.controller import CycleOutput
from hil.cycle.lifecycle import State
from hil.leg.params import LEG, Leg
from hil.service.closed_loop import run_lockstep
from hil.service.config import Config, load_config
from hil.sim.demo import DEMO_PLANT, GAIT_PERIOD, demo_firmware

RATE_HZ = 100.0  # the demo's rate (hil.sim.demo.DEMO_RATE): the figures were taken there
SECONDS = 5.0  # per run: the approach (about 1 s) and 4 s of tracking, one gait step or two passes of the line
BOUND_PCT = 1.0  # Table 8: peak foot error within 1 % of travel
TRAJECTORIES = ("table8", "gait")

# name → (lowest, highest) factor on the nominal value; p_s in Pa, absolute
RANGES: dict[str, tuple[float, float]] = {
    "A0": (0.7, 1.3), "p_s": (8.0e6, 12.0e6), "friction": (0.5, 2.0), "B_p": (0.5, 2.0), "masses": (0.8, 1.5),
    "C_ip": (1.0, 5.0), "nu": (0.5, 3.0),
}  # fmt: skip


def rig_leg(A0: float = 1.0, p_s: float = LEG.hdu.p_s, friction: float = 1.0, B_p: float = 1.0,
            masses: float = 1.0, C_ip: float = 1.0, nu: float = 1.0, leg: Leg = LEG) -> Leg:  # fmt: skip
    """``leg`` with its valve rated area, damping, leakage, friction forces, link masses and oil viscosity scaled
    by the factors given, and its supply at ``p_s`` (Pa). The plant's pressure ceiling keeps its ratio to the supply
    (12 MPa over 10 MPa on the nominal leg), as a rig's relief valve is set above its own pump."""
    h, f = leg.hdu, leg.friction
    hdu = replace(h, A0=h.A0 * A0, B_p=h.B_p * B_p, C_ip=h.C_ip * C_ip, p_s=p_s, p_max=h.p_max * p_s / h.p_s)
    return replace(leg, hdu=hdu, friction=replace(f, F_c=f.F_c * friction, F_s=f.F_s * friction),
                   masses=replace(leg.masses, m=tuple(m * masses for m in leg.masses.m)),  # type: ignore[arg-type]
                   oil=replace(leg.oil, nu=leg.oil.nu * nu))  # fmt: skip


@dataclass(frozen=True)
class Case:
    name: str
    factors: Mapping[str, float]

    @property
    def leg(self) -> Leg:
        return rig_leg(**self.factors)


def _corner(ends: str) -> dict[str, float]:
    """A combined corner: 'l'/'h' per parameter of RANGES, in its order."""
    return {k: RANGES[k][0 if e == "l" else 1] for k, e in zip(RANGES, ends, strict=True)}


def cases(random_cases: int = 4, seed: int = 22) -> list[Case]:
    """Nominal, each parameter alone at both ends of its range (leakage: its top), four combined corners, and
    ``random_cases`` combinations drawn uniformly (log-uniformly for the factors) from the ranges."""
    out = [Case("nominal", {})]
    for name, (lo, hi) in RANGES.items():
        ends = (hi,) if name == "C_ip" else (lo, hi)
        out += [Case(f"{name} {_label(name, v)}", {name: v}) for v in ends]
    # the weakest valve on the lowest supply with the heaviest, stickiest, leakiest leg, its opposite, and the two
    # crossings of valve strength with load
    for label, ends in (("weak+heavy", "llhhhhh"), ("strong+light", "hhllllh"), ("weak+light", "lllllhl"),
                        ("strong+heavy", "hhhhhhh")):  # fmt: skip
        out.append(Case(f"corner {label}", _corner(ends)))
    rng = np.random.default_rng(seed)
    for k in range(random_cases):
        factors = {}
        for name, (lo, hi) in RANGES.items():
            u = rng.uniform()
            factors[name] = lo + u * (hi - lo) if name == "p_s" else math.exp(math.log(lo) + u * math.log(hi / lo))
        out.append(Case(f"random {seed}-{k}", factors))
    return out


def _label(name: str, value: float) -> str:
    return f"{value / 1e6:g} MPa" if name == "p_s" else f"x{value:g}"


@dataclass(frozen=True)
class CaseResult:
    case: str
    trajectory: str
    peak_pct: tuple[float, float]  # x, y: % of travel
    state: str
    fault: str | None
    tracked_cycles: int
    unvalidated: int  # enabled commands outside active or not finite within ±u_max, and commands the rig rejected
    adapted: dict[str, list[float]]  # the servo's flow gains and offset at the end

    @property
    def passed(self) -> bool:
        return (self.state == State.ACTIVE.value and self.unvalidated == 0 and self.tracked_cycles > 0
                and max(self.peak_pct) <= BOUND_PCT)  # fmt: skip


def config(trajectory: str, base: Config | None = None) -> Config:
    """The shipped configuration at RATE_HZ on ``trajectory`` (the gait at its demo period), without the methods'
    energy comparison (a child process per run; it changes nothing in the loop)."""
    c = load_config(None) if base is None else base
    c = replace(c, control=replace(c.control, rate_hz=RATE_HZ, energy_comparison=False))
    if trajectory == "gait":
        c = replace(c, trajectory=replace(c.trajectory, kind="gait", duration=GAIT_PERIOD, loop=True))
    return c


def run_case(case: Case, trajectory: str, seconds: float = SECONDS, base: Config | None = None) -> CaseResult:
    """One lockstep run of ``case`` on ``trajectory`` (the demo's firmware and plant step at RATE_HZ)."""
    cfg = config(trajectory, base)
    u_max = LEG.hdu.u_max
    bad = [0]

    def check(k: int, t: float, out: CycleOutput, rig: object) -> None:
        command = out.records.get("/command")
        if command is not None and command["enabled"]:
            u = command["u"]
            if out.state is not State.ACTIVE or not all(math.isfinite(x) and abs(x) <= u_max for x in u):
                bad[0] += 1

    result, controller, rig = run_lockstep(cfg, seconds, firmware=demo_firmware(RATE_HZ), on_cycle=check,
                                           plant=replace(DEMO_PLANT, leg=case.leg))  # fmt: skip
    counts = rig.receiver.counters
    rejected = (counts.wrong_length + counts.bad_checksum + counts.out_of_range + counts.repeated_counter
                + counts.reordered)  # fmt: skip
    servo = controller.servo
    return CaseResult(case.name, trajectory, (result.peak_error_pct["x"], result.peak_error_pct["y"]),
                      result.state, result.fault, result.tracked_cycles, bad[0] + rejected,
                      {"flow_gain_extend": servo.flow_gain[0].tolist(),
                       "flow_gain_retract": servo.flow_gain[1].tolist(), "offset": servo.offset.tolist()})  # fmt: skip


def campaign(selected: list[Case] | None = None, seconds: float = SECONDS) -> Iterator[CaseResult]:
    base = load_config(None)
    for case in cases() if selected is None else selected:
        for trajectory in TRAJECTORIES:
            yield run_case(case, trajectory, seconds, base)


def table_row(r: CaseResult) -> str:
    state = r.state + (f" ({r.fault})" if r.fault else "") + ("" if r.unvalidated == 0 else f", {r.unvalidated} bad")
    return f"| {r.case} | {r.trajectory} | {r.peak_pct[0]:.2f} / {r.peak_pct[1]:.2f} | {state} |"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hil.sim.mismatch", description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=SECONDS, help=f"per run (default {SECONDS:g} s)")
    parser.add_argument("--case", action="append", default=None,
                        help="run only the case of this name (repeatable; default: all)")
    args = parser.parse_args(argv)
    if not args.seconds > 0:
        print(f"python -m hil.sim.mismatch: --seconds {args.seconds}: must be positive", file=sys.stderr)
        return 2
    every = cases()
    chosen = every
    if args.case:
        names = {c.name for c in every}
        unknown = [n for n in args.case if n not in names]
        if unknown:
            print(f"python -m hil.sim.mismatch: unknown case {unknown[0]!r}; cases: {', '.join(sorted(names))}",
                  file=sys.stderr)  # fmt: skip
            return 2
        chosen = [c for c in every if c.name in args.case]
    print("| rig's leg | path | peak error x / y (% of travel) | state |\n|---|---|---|---|")
    t0, failed = time.perf_counter(), 0
    for r in campaign(chosen, args.seconds):
        failed += not r.passed
        print(table_row(r), flush=True)
    print(f"\n{len(chosen) * len(TRAJECTORIES)} runs of {args.seconds:g} s in {time.perf_counter() - t0:.0f} s, "
          f"{failed} outside the bound")  # fmt: skip
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
