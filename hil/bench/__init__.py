"""`hil bench [--quick] [--json]`: measure every headline figure on this machine and write BENCHMARKS.md.

Measures first how often the machine itself takes a CPU away (:mod:`hil.bench.platform`: the floor under every miss
figure), then the control loop across processes (firmware-sim and ``hil run`` on udp_multicast in a private network
namespace) at 100, 200, 500, 1000 and 2000 Hz, each beside the bare deadline grid (no work, the same pacing and thread
placement, in the same run), and the highest rate whose deadline misses exceed the bare loop's by < 0.1 %; at 100 and
500 Hz with each cycle started by the feedback frame (``control.trigger = "feedback"``); then each part in
isolation through its own ``measure()`` (codec, estimator, inference, servo, MCAP, Zenoh, plant, DP). ``--quick``
(< 2 min): one short run per rate and small sizes; the full run (< 15 min): three longer runs per rate, a bisection
for the highest rate, and full sizes. Figures are printed, never asserted.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from hil.bench.anchors import can_budget
from hil.bench.components import measure_components
from hil.bench.loop import NamespaceError, max_rate, measure_rates
from hil.bench.platform import measure as measure_platform
from hil.bench.report import AIM, kept_sections, machine, markdown, verdict
from hil.cli import UsageError
from hil.service.pacing import MISS_MARGIN_PCT

RATES = (100.0, 200.0, 500.0, 1000.0, 2000.0)  # 200 Hz: the shipped rate (hil/config/default.toml)
FEEDBACK_RATES = (100.0, 500.0)  # also measured with control.trigger = "feedback", beside the clock
QUICK = {"seconds": 3.0, "repeats": 1, "refinements": 0, "platform_s": 1.0}
FULL = {"seconds": 20.0, "repeats": 3, "refinements": 3, "platform_s": 10.0}


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="short runs and small sizes (< 2 min)")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.add_argument("--output", type=Path, default=Path("BENCHMARKS.md"), help="markdown file to write")
    parser.add_argument("--no-write", action="store_true", help="do not write the markdown file")
    parser.add_argument("--rates", type=float, nargs="+", default=list(RATES), help="control rates, Hz")
    parser.add_argument("--seconds", type=float, default=None, help="armed seconds per loop run")
    parser.add_argument("--no-loop", action="store_true", help="skip the cross-process loop")


def closing_note(result: dict[str, Any]) -> str:
    """Whether the aim is reached, and if not, what stands in the way, from this run's own figures."""
    v = verdict(result)
    if not v["measured"]:
        return "The 1 kHz loop was not measured, so the aim (1 kHz, < 0.1 % misses, p99 ≤ 1 ms, compute p99 ≤ 300 µs) "\
               "is unverified on this machine."  # fmt: skip
    entry = next(e for e in result["loop"] if e["rate_hz"] == AIM["rate_hz"] and "error" not in e)
    stages = sorted(entry["stages_us"].items(), key=lambda kv: -kv[1]["p50"])
    where = ", ".join(f"{k} {v['p50']:.0f} µs" for k, v in stages)
    failed = [k for k, ok in v["checks"].items() if not ok]
    if v["reached"]:
        return f"The aim is reached at 1 kHz on this machine. Per stage (p50): {where}."
    held = result.get("max_rate_hz")
    parts = [f"The aim is not reached at 1 kHz on this machine ({', '.join(failed)} outside it); the highest rate "
             f"that holds is {f'{held:g} Hz' if held else 'none of those measured'}. What stands in the way, measured "
             f"in this run: (1) the cycle's own compute, p50 / p99 {entry['compute_us']['p50']:.0f} / "
             f"{entry['compute_us']['p99']:.0f} µs against the 300 µs budget; per stage (p50): {where}; the rest is "
             "the drain, the send and the /timing record, each a Python call per frame"]  # fmt: skip
    if entry.get("bare"):
        parts[0] += (f"; the cycle missed {entry['deadline_miss_pct']:g} % of its deadlines where the bare deadline "
                     "grid beside it, on the same CPU and priority with no work, missed "
                     f"{entry['bare']['miss_pct']:g} %")  # fmt: skip
    cycle_cpu = max(result.get("platform", []), key=lambda p: p["cpu"], default=None)
    if cycle_cpu is not None and cycle_cpu["gaps_over_1ms"]:
        parts.append(f"(2) the machine itself: a thread spinning alone on the cycle's CPU {cycle_cpu['cpu']} lost it "
                     f"{cycle_cpu['gaps_over_1ms']} times for more than 1 ms in {cycle_cpu['seconds']:g} s (longest "
                     f"{cycle_cpu['max_gap_ms']:g} ms), and < 0.1 % misses at 1 kHz allows "
                     f"{cycle_cpu['seconds']:g} in that time whatever the cycle costs")  # fmt: skip
    elif cycle_cpu is not None:
        parts.append(f"(2) not the machine this time: a thread spinning alone on the cycle's CPU {cycle_cpu['cpu']} "
                     f"never lost it for more than 1 ms in {cycle_cpu['seconds']:g} s (longest "
                     f"{cycle_cpu['max_gap_ms']:g} ms)")  # fmt: skip
    rig = entry.get("rig_realtime") or {}
    if "cpu_pct" in rig:
        parts.append(f"(3) the simulated rig, which a lab PC does not carry, took {rig['cpu_pct']:g} % of a CPU at "
                     "1 kHz, so the service's other threads (logger, publisher) share one core with the cycle")
    return "; ".join(parts) + "."


def run(quick: bool, rates: tuple[float, ...], seconds: float | None, loop: bool,
        progress: Any = sys.stderr) -> dict[str, Any]:  # fmt: skip
    plan = QUICK if quick else FULL
    seconds = seconds if seconds is not None else plan["seconds"]
    started = time.monotonic()
    result: dict[str, Any] = {"quick": quick, "machine": machine(), "loop_seconds": seconds,
                              "loop_repeats": plan["repeats"], "loop": [], "loop_status": {}, "can": can_budget()}
    result["max_rate_hz"] = None
    result["max_rate"] = {"max_rate_hz": None, "first_failing_hz": None, "miss_margin_pct": MISS_MARGIN_PCT,
                          "refined": []}
    print(f"hil bench: the machine's own interruptions, {plan['platform_s']:g} s per CPU ...", file=progress,
          flush=True)
    result["platform"] = measure_platform(plan["platform_s"])
    if loop:
        print(f"hil bench: control loop at {', '.join(f'{r:g}' for r in rates)} Hz, {seconds:g} s each ...",
              file=progress, flush=True)  # fmt: skip
        try:
            result["loop"] = measure_rates(rates, seconds, plan["repeats"])
            result["max_rate"] = max_rate(result["loop"], seconds, plan["refinements"])
            result["max_rate_hz"] = result["max_rate"]["max_rate_hz"]
            feedback_rates = tuple(r for r in rates if r in FEEDBACK_RATES)
            if feedback_rates:
                listed = ", ".join(f"{r:g}" for r in feedback_rates)
                print(f"hil bench: cycles started by the feedback frame at {listed} Hz ...", file=progress, flush=True)
                result["loop_feedback"] = measure_rates(feedback_rates, seconds, plan["repeats"], trigger="feedback")
        except NamespaceError as exc:
            result["loop_status"] = {"not_measured": f"no private network namespace ({exc}); udp_multicast is "
                                                     "never used outside one"}  # fmt: skip
    else:
        result["loop_status"] = {"not_measured": "skipped (--no-loop)"}
    print("hil bench: parts in isolation ...", file=progress, flush=True)
    result["components"] = measure_components(quick)
    result["machine_end"] = machine()
    result["elapsed_s"] = round(time.monotonic() - started, 1)
    result["verdict"] = verdict(result)
    result["closing_note"] = closing_note(result)
    return result


def main(args: argparse.Namespace) -> int:
    if args.seconds is not None and not args.seconds > 0:
        raise UsageError(f"--seconds {args.seconds}: must be positive")
    if any(not 5 <= r <= 5000 for r in args.rates):
        raise UsageError(f"--rates {args.rates}: each must be within 5..5000 Hz (the service's range)")
    result = run(args.quick, tuple(args.rates), args.seconds, not args.no_loop)
    command = "hil bench" + (" --quick" if args.quick else "")
    if not args.no_write:
        args.output.write_text(markdown(result, command, result["closing_note"]) + kept_sections(args.output))
        print(f"hil bench: wrote {args.output}", file=sys.stderr)
    if args.json:
        print(json.dumps(result, default=str))
    else:
        print(result["closing_note"])
    return 0
