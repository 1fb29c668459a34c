"""Where a cycle's compute goes: ``Controller.step`` per stage, in lockstep with the simulated rig, no bus, no OS.

    python -m hil.bench.stages [--rate 1000] [--seconds 4]

The stages are the controller's own timers (``CycleOutput.stages_us``): read (validate and decode), filter
(sampling times and the Kalman filter), energy, ik (setpoint: trajectory, EIKNN, drive map), servo, write (lifecycle
and encoding), records. The first 0.5 s (approach, settling) is left out. The rig runs in the same process between
cycles, so a loaded machine shows in the p99 more than in the p50: read the p50 first.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from typing import Any

import numpy as np

from hil.cycle.controller import CycleOutput
from hil.service.closed_loop import run_lockstep
from hil.service.config import Config

WARM_S = 0.5


def measure(rate_hz: float = 1000.0, seconds: float = 4.0) -> dict[str, dict[str, float]]:
    """p50 / p99 / mean µs per stage and of their sum, over the cycles after the first ``WARM_S``."""
    stages: dict[str, list[float]] = {}
    skip = int(WARM_S * rate_hz)

    def on_cycle(k: int, t: float, out: CycleOutput, rig: Any) -> None:
        if k < skip or not out.stages_us:
            return
        for name, us in out.stages_us.items():
            stages.setdefault(name, []).append(us)
        stages.setdefault("total", []).append(sum(out.stages_us.values()))

    config = replace(Config(), control=replace(Config().control, rate_hz=rate_hz))
    run_lockstep(config, seconds, on_cycle=on_cycle)
    return {name: {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)), "mean": float(np.mean(v))}
            for name, v in stages.items()}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.bench.stages", description=__doc__.split("\n")[0])
    p.add_argument("--rate", type=float, default=1000.0, help="control rate, Hz")
    p.add_argument("--seconds", type=float, default=4.0, help="simulated seconds")
    args = p.parse_args(argv)
    print("| stage | p50 µs | p99 µs | mean µs |\n|---|---|---|---|")
    for name, f in measure(args.rate, args.seconds).items():
        print(f"| {name} | {f['p50']:.1f} | {f['p99']:.1f} | {f['mean']:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
