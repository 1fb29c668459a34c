"""Identification measured on simulated rigs whose legs differ from nominal: ``python -m hil.identify.heldout``.

Each rig leg is drawn from the ranges of issue 22 (valve area ×0.7-1.3, supply 8-11 MPa, F_c, F_s, B_p ×0.5-2 each,
link masses ×0.8-1.5 each, leakage ×1-5, viscosity ×0.5-3). The supply stays below 11 MPa: above it the simulated
firmware raises FaultOverPressure at once (FirmwareConfig.relief_pressure is not part of the leg). The nominal
service drives the excite path on that rig in lockstep (hil demo's rig and limits, 200 Hz, its MCAP log), and
``hil identify``'s core fits the log. A parameter passes when its estimate is within 10 % of the truth or its
95 % interval holds the truth. Then the energy the service accounts with the identified leg: ``hil demo --lockstep
--rig-leg RIG --model-leg IDENTIFIED`` (the 6 s Table-8 line), model P and the energy drawn from the supply against
the rig's ground truth over the tracking window; model P passes within 3 %, the drawn energy within 5 %. The tests
draw their rigs from TEST_SEEDS, this campaign from HELDOUT_SEEDS: the sets are disjoint, so no held-out rig is one
the tests saw.

    python -m hil.identify.heldout [--seeds 2201 2202 ...] [--duration 60] [--rate 100] [--out DIR] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from hil.identify.leg_fit import Identification, identify
from hil.identify.signals import read_signals
from hil.leg.params import LEG, Leg

TEST_SEEDS = (1, 2)  # the rigs of tests/test_identify.py
HELDOUT_SEEDS = tuple(range(2201, 2209))  # the campaign's; never used by a test
RELATIVE_TOLERANCE = 0.10
MODEL_P_TOLERANCE, DRAWN_TOLERANCE = 0.03, 0.05  # issue 22: accounted against the rig's truth, identified leg
# The service's shipped rate (hil/config/default.toml). At hil demo's 100 Hz the flow balance over 10 ms intervals
# (the pressures inside one not resolved) read ν 6-11 % high on rigs 2201-2203 and model P came out 3.1-4.0 % high
# after identification; at 200 Hz ν +0.9 % and model P +0.4 % on rig 2201 (docs/identify.md)
RATE_HZ = 200.0


def draw_rig_leg(seed: int, leg: Leg = LEG) -> Leg:
    """A rig leg from the ranges of the module doc, deterministic for ``seed``."""
    rng = np.random.default_rng(seed)
    h, f, o, m = leg.hdu, leg.friction, leg.oil, leg.masses
    log_uniform = lambda lo, hi: float(np.exp(rng.uniform(np.log(lo), np.log(hi))))  # noqa: E731
    hdu = replace(h, A0=h.A0 * rng.uniform(0.7, 1.3), p_s=rng.uniform(8.0e6, 11.0e6), C_ip=h.C_ip * rng.uniform(1, 5),
                  B_p=h.B_p * log_uniform(0.5, 2.0))  # fmt: skip
    friction = replace(f, F_c=f.F_c * log_uniform(0.5, 2.0), F_s=f.F_s * log_uniform(0.5, 2.0))
    masses = replace(m, m=tuple(float(v * rng.uniform(0.8, 1.5)) for v in m.m))
    return replace(leg, hdu=hdu, friction=friction, oil=replace(o, nu=o.nu * rng.uniform(0.5, 3.0)), masses=masses)


def truth_of(name: str, leg: Leg) -> float:
    """The value of an estimate's parameter in ``leg``."""
    if name in ("m1", "m2", "m3"):
        return leg.masses.m[int(name[1]) - 1]
    for part in (leg.hdu, leg.friction, leg.oil):
        if hasattr(part, name):
            return float(getattr(part, name))
    raise KeyError(name)


def excite_log(rig: Leg, log_dir: Path, duration: float, rate_hz: float = RATE_HZ) -> dict[str, Any]:
    """Run the nominal service on the excite path against a rig of leg ``rig`` (lockstep); the log's path and how
    the run ended."""
    from hil.service.closed_loop import run_lockstep
    from hil.service.config import load_config
    from hil.service.mcap_log import McapLogger
    from hil.sim.demo import DEMO_PLANT, demo_firmware, ride_through_pauses

    config = load_config()
    config = ride_through_pauses(replace(
        config, control=replace(config.control, rate_hz=rate_hz, arm=True, energy_comparison=False),
        trajectory=replace(config.trajectory, kind="excite", loop=False, duration=duration),
        logging=replace(config.logging, dir=log_dir), telemetry=replace(config.telemetry, enabled=False)))
    logger = McapLogger(config.logging, metadata={"job": "hil.identify.heldout", "rig_leg": rig.digest()})
    result, _, _ = run_lockstep(config, duration + 4.0, firmware=demo_firmware(rate_hz), logger=logger,
                                plant=replace(DEMO_PLANT, leg=rig))  # fmt: skip
    return {"mcap": result.mcap, "state": result.state, "fault": result.fault, "peak_error_pct": result.peak_error_pct}


@dataclass(frozen=True)
class Scored:
    name: str
    truth: float
    estimate: float
    low: float | None
    high: float | None
    identified: bool
    passed: bool  # within RELATIVE_TOLERANCE of the truth or inside the interval (identified ones only)


def score(result: Identification, rig: Leg) -> list[Scored]:
    out = []
    for e in result.estimates:
        truth = truth_of(e.name, rig)
        lo, hi = e.interval if e.identified else (None, None)
        close = abs(e.value - truth) <= RELATIVE_TOLERANCE * abs(truth)
        inside = lo is not None and hi is not None and lo <= truth <= hi
        out.append(Scored(e.name, truth, e.value, lo, hi, e.identified, e.identified and (close or inside)))
    return out


def accounted_energy(rig: Leg, model: Leg, folder: Path) -> dict[str, Any]:
    """``hil demo --lockstep --json`` on the rig of leg ``rig`` with the service believing ``model`` (both written
    as leg files in ``folder``): the demo's energy figures, and whether model P and the drawn energy pass."""
    import contextlib
    import io

    from hil import cli
    from hil.leg.legfile import write_leg

    folder.mkdir(parents=True, exist_ok=True)
    write_leg(folder / "rig.toml", rig, "hil.identify.heldout: the rig's truth")
    write_leg(folder / "identified.toml", model, "hil.identify.heldout: identified")
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = cli.main(["demo", "--lockstep", "--no-telemetry", "--json", "--rig-leg", str(folder / "rig.toml"),
                         "--model-leg", str(folder / "identified.toml"), "--log-dir", str(folder / "demo")])
    e = json.loads(printed.getvalue())["energy_J"]
    model_p = e["accounted_model_P"] / e["ground_truth"] - 1.0
    drawn = e["accounted_drawn"] / e["ground_truth_drawn"] - 1.0
    return {"exit": code, "accounted_model_P": e["accounted_model_P"], "ground_truth": e["ground_truth"],
            "accounted_drawn": e["accounted_drawn"], "ground_truth_drawn": e["ground_truth_drawn"],
            "model_P_error": model_p, "drawn_error": drawn,
            "passed": code == 0 and abs(model_p) <= MODEL_P_TOLERANCE and abs(drawn) <= DRAWN_TOLERANCE}  # fmt: skip


def run(seeds: tuple[int, ...], duration: float, out: Path, rate_hz: float = RATE_HZ,
        progress: bool = True) -> list[dict[str, Any]]:  # fmt: skip
    rows = []
    for seed in seeds:
        rig = draw_rig_leg(seed)
        began = time.perf_counter()
        log = excite_log(rig, out / f"rig-{seed}", duration, rate_hz)
        simulated = time.perf_counter() - began
        began = time.perf_counter()
        signals = read_signals([Path(log["mcap"])])
        result = identify(signals, LEG)
        identify_s = time.perf_counter() - began
        energy = accounted_energy(rig, result.leg, out / f"rig-{seed}" / "energy")
        rows.append({"seed": seed, "run": log, "simulate_s": simulated, "identify_s": identify_s,
                     "scores": [s.__dict__ for s in score(result, rig)], "energy": energy})  # fmt: skip
        if progress:
            nu = next(e for e in result.estimates if e.name == "nu")
            print(f"rig {seed}: {log['state']} {log['fault'] or ''}, identified in {identify_s:.1f} s; nu "
                  f"{100 * (nu.value / rig.oil.nu - 1):+.1f} % (±{100 * nu.half_width / nu.value:.1f} %); model P "
                  f"{100 * energy['model_P_error']:+.2f} %, drawn {100 * energy['drawn_error']:+.2f} %",
                  file=sys.stderr)  # fmt: skip
    return rows


def markdown(rows: list[dict[str, Any]]) -> str:
    """The table of docs/identify.md: per rig and parameter, truth, estimate, interval, pass."""
    lines = ["| rig | run | parameter | truth | estimate | 95 % interval | error | pass |",
             "|---|---|---|---|---|---|---|---|"]
    for row in rows:
        run_ = row["run"]["fault"] or row["run"]["state"]
        for s in row["scores"]:
            interval = f"[{s['low']:.4g}, {s['high']:.4g}]" if s["identified"] else "not identified (nominal kept)"
            error = f"{100 * (s['estimate'] / s['truth'] - 1):+.1f} %"
            verdict = ("yes" if s["passed"] else "**no**") if s["identified"] else "-"
            lines.append(f"| {row['seed']} | {run_} | {s['name']} | {s['truth']:.4g} | {s['estimate']:.4g} | "
                         f"{interval} | {error} | {verdict} |")  # fmt: skip
            run_ = ""
    lines += ["", "| rig | model P accounted / truth J | error | drawn accounted / truth J | error | pass |",
              "|---|---|---|---|---|---|"]
    for row in rows:
        e = row["energy"]
        lines.append(f"| {row['seed']} | {e['accounted_model_P']:.3f} / {e['ground_truth']:.3f} | "
                     f"{100 * e['model_P_error']:+.2f} % | {e['accounted_drawn']:.1f} / "
                     f"{e['ground_truth_drawn']:.1f} | {100 * e['drawn_error']:+.2f} % | "
                     f"{'yes' if e['passed'] else '**no**'} |")  # fmt: skip
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hil.identify.heldout", description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=list(HELDOUT_SEEDS))
    parser.add_argument("--duration", type=float, default=60.0, help="s of excite path per rig (default 60)")
    parser.add_argument("--rate", type=float, default=RATE_HZ, help=f"control rate, Hz (default {RATE_HZ:g})")
    parser.add_argument("--out", type=Path, default=Path("logs/identify-heldout"), help="folder of the logs")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if set(args.seeds) & set(TEST_SEEDS):
        parser.error(f"seeds {sorted(set(args.seeds) & set(TEST_SEEDS))} are the tests' rigs; a held-out rig is not")
    rows = run(tuple(args.seeds), args.duration, args.out, args.rate)
    print(json.dumps(rows) if args.json else markdown(rows))
    identified = [s for row in rows for s in row["scores"] if s["identified"]]
    return 0 if all(s["passed"] for s in identified) and all(row["energy"]["passed"] for row in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
