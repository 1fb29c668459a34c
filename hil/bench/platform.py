"""The machine's own interruptions: how often a busy thread loses its CPU, and for how long.

What cyclictest measures for a real-time kernel, here in Python: one thread, pinned to one CPU, spins on
``time.perf_counter`` and keeps every gap between two consecutive reads longer than ``threshold_s``. Nothing of ours
runs meanwhile, so each gap is the machine's: an interrupt, another task, or, on a virtual machine, the hypervisor
running something else on the physical CPU (the guest's *steal* time, read from /proc/stat beside it). A control
cycle that meets such a gap longer than its slack misses its deadline whatever its own code costs, so this is the
floor under the loop's miss figures.

Normal scheduling, not SCHED_FIFO: a real-time thread that never sleeps is throttled by the kernel
(``kernel.sched_rt_runtime_us``: 50 ms of every second at the default), which would read as the machine's gaps and is
an artefact of spinning (the service's cycle thread sleeps most of each period and is never throttled).

    python -m hil.bench.platform [--seconds 10]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any

THRESHOLD_S = 100e-6  # a gap shorter than this is the loop's own jitter, not an interruption


def _steal_ticks(cpu: int) -> int | None:
    """The CPU's steal time so far, in clock ticks (None where /proc/stat does not say)."""
    try:
        with open("/proc/stat") as f:
            for line in f:
                if line.startswith(f"cpu{cpu} "):
                    fields = line.split()
                    return int(fields[8]) if len(fields) > 8 else None
    except OSError:
        return None
    return None


def gaps(cpu: int, seconds: float, threshold_s: float = THRESHOLD_S) -> dict[str, Any]:
    """Spin on ``cpu`` for ``seconds``; the gaps longer than ``threshold_s`` and the CPU's steal time meanwhile."""
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {cpu})
    try:
        steal0 = _steal_ticks(cpu)
        found: list[float] = []
        clock = time.perf_counter
        prev = start = clock()
        end = start + seconds
        while prev < end:
            now = clock()
            if now - prev > threshold_s:
                found.append(now - prev)
            prev = now
        steal1 = _steal_ticks(cpu)
    finally:
        os.sched_setaffinity(0, before)
    tick_ms = 1e3 / os.sysconf("SC_CLK_TCK")
    lost = sum(found)
    steal = None if steal0 is None or steal1 is None else round((steal1 - steal0) * tick_ms, 1)
    return {"cpu": cpu, "seconds": seconds, "threshold_us": threshold_s * 1e6,
            "gaps": len(found), "gaps_over_1ms": sum(g > 1e-3 for g in found),
            "gaps_over_5ms": sum(g > 5e-3 for g in found), "max_gap_ms": round(max(found, default=0.0) * 1e3, 2),
            "lost_pct": round(100.0 * lost / seconds, 3),
            "steal_ms": steal}  # fmt: skip


def measure(seconds: float) -> list[dict[str, Any]]:
    """Each CPU this process may use, one after the other (the rig's first CPU and the cycle's last among them)."""
    return [gaps(cpu, seconds) for cpu in sorted(os.sched_getaffinity(0))]


def describe(entry: dict[str, Any]) -> str:
    steal = "" if entry["steal_ms"] is None else f"; steal {entry['steal_ms']:g} ms"
    return (f"CPU {entry['cpu']}: {entry['gaps']} gaps > {entry['threshold_us']:g} µs in {entry['seconds']:g} s, "
            f"{entry['gaps_over_1ms']} > 1 ms, {entry['gaps_over_5ms']} > 5 ms, longest {entry['max_gap_ms']:g} ms, "
            f"{entry['lost_pct']:g} % of the time lost{steal}")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.bench.platform", description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=10.0, help="s of spinning per CPU")
    args = p.parse_args(argv)
    if not args.seconds > 0:
        p.error(f"--seconds {args.seconds}: must be positive")
    for entry in measure(args.seconds):
        print(describe(entry), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
