"""`hil identify LOG.mcap [LOG.mcap ...] --out leg.toml [--json] [--leg START.toml]`: the rig's leg from its logs.

Reads the service's MCAP logs (finished or crashed), fits the valve's rated area, the supply pressure, the
leakage, the friction and the link masses (hil.identify.leg_fit), prints each estimate with its 95 % interval and
what the data could not determine, and writes a leg file with what they did (the rest as ``--leg`` has it, nominal
by default). Bad input (a file that is not MCAP, a log without pressures, one too short): one line, exit 2, and
nothing written.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from hil.cli import UsageError
from hil.identify.leg_fit import Identification, identify
from hil.identify.lsq import Estimate
from hil.identify.signals import Signals, read_signals
from hil.leg_option import add_leg_option, leg_of


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("logs", nargs="+", type=Path, metavar="LOG.mcap",
                        help="service logs of the rig (hil run or hil demo; the excite path: hil ctl load --kind "
                             "excite); several are fitted together")  # fmt: skip
    parser.add_argument("--out", type=Path, required=True, metavar="LEG.toml", help="the leg file to write")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    add_leg_option(parser, what="the leg to start from, kept where the logs do not determine a parameter")


def _number(v: float) -> str:
    return f"{v:.4g}"


def format_table(result: Identification, signals: Signals) -> str:
    lines = [f"{len(signals.sources)} log(s): {signals.intervals} commanded control intervals "
             f"({signals.seconds:.1f} s)"]  # fmt: skip
    for stage, fit in result.fits.items():
        condition = "nothing left to fit" if np.isnan(fit.condition) else f"condition {fit.condition:.3g}"
        lines.append(f"  {stage}: {fit.residuals} equations, rms residual {fit.rms:.3g}, {condition}")
    lines.append(f"{'parameter':<9} {'unit':<10} {'nominal':>10} {'estimate':>10}  95 % interval")
    for e in result.estimates:
        if e.identified:
            lo, hi = e.interval
            change = 100.0 * (e.value / e.nominal - 1.0) if e.nominal else float("nan")
            lines.append(f"{e.name:<9} {e.unit:<10} {_number(e.nominal):>10} {_number(e.value):>10}  "
                         f"[{_number(lo)}, {_number(hi)}] ({change:+.1f} % of nominal)")  # fmt: skip
        else:
            lines.append(f"{e.name:<9} {e.unit:<10} {_number(e.nominal):>10} {'nominal':>10}  not identified: "
                         f"{e.reason}")  # fmt: skip
    return "\n".join(lines)


def _comment(result: Identification, signals: Signals) -> str:
    kept = ", ".join(e.name for e in result.not_identified) or "none"
    when = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    return (f"identified by hil identify at {when} from {', '.join(Path(s).name for s in signals.sources)}\n"
            f"({signals.seconds:.1f} s commanded); not determined by those logs, kept: {kept}")


def main(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from hil.leg.legfile import write_leg

    start = leg_of(args.leg)
    if args.out.is_dir():
        raise UsageError(f"--out {args.out}: is a folder; give the leg file to write, e.g. {args.out / 'leg.toml'}")
    began = time.perf_counter()
    signals = read_signals(args.logs)
    with tqdm(desc="identify", unit=" iterations", file=sys.stderr, disable=None) as bar:
        def step(stage: str) -> None:
            bar.set_postfix_str(stage, refresh=False)
            bar.update()

        result = identify(signals, start, on_iteration=step)
    write_leg(args.out, result.leg, _comment(result, signals))
    seconds = time.perf_counter() - began
    if args.json:
        print(json.dumps(as_dict(result, signals, args.out, seconds)))
    else:
        print(format_table(result, signals))
        kept = [e.name for e in result.not_identified]
        print(f"left nominal (not determined by these logs): {', '.join(kept) if kept else 'none'}")
        print(f"wrote {args.out} (leg digest {result.leg.digest()}) in {seconds:.1f} s")
    return 0


def as_dict(result: Identification, signals: Signals, out: Path, seconds: float) -> dict[str, Any]:
    def fit_dict(stage: str) -> dict[str, Any]:
        f = result.fits[stage]
        condition = None if np.isnan(f.condition) else f.condition  # JSON has no NaN
        return {"equations": f.residuals, "rms": f.rms, "condition": condition, "evaluations": f.evaluations}

    estimates: list[Estimate] = list(result.estimates)
    return {"logs": list(signals.sources), "intervals": signals.intervals, "commanded_s": signals.seconds,
            "fits": {stage: fit_dict(stage) for stage in result.fits},
            "estimates": {e.name: e.as_dict() for e in estimates},
            "not_identified": [e.name for e in result.not_identified],
            "out": str(out), "digest": result.leg.digest(), "seconds": seconds}  # fmt: skip
