"""The cycle's deadline grid, and the same grid with no work in it: the floor under every miss figure.

:class:`~hil.service.runner.Service` paces its cycles by absolute deadlines ``t0 + k·period`` (ros2_control's
``next += period; sleep_until(next)``): a cycle that ends past the next deadline is a miss, counted, and the schedule
skips ahead instead of bursting to catch up (:func:`next_slot`, the one rule for both loops here).

:func:`bare_loop` runs that grid with nothing in it, on the calling thread with the thread's CPU and priority as
they are (the service's cycle thread applies ``control.cpu_affinity`` / ``realtime_priority`` first, and so does
``python -m hil.service.pacing`` with ``--cpu`` / ``--priority``). Whatever it misses is the machine's (a sleep
woken late, the CPU taken away), not the cycle's: a configured rate holds on a machine when the service's misses
exceed the bare loop's by less than :data:`MISS_MARGIN_PCT` (``hil bench`` side by side at each rate; ``hil run``
at start-up, :mod:`hil.service.rate_check`).

    python -m hil.service.pacing --rate 1000 --seconds 2 [--cpu 1] [--priority 50]   # one JSON line
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

from hil.service.realtime import RealtimeSettings, claim, release

MISS_MARGIN_PCT = 0.1  # a rate holds while the cycle's misses exceed the bare loop's by less than this (% of cycles)


def excess_misses_hold(miss_pct: float, bare_miss_pct: float) -> bool:
    """The cycle's misses (% of cycles) exceed the bare loop's by less than the margin (to a millionth of a percent:
    0.3 − 0.2 is not 0.1 in floating point)."""
    return round(miss_pct - bare_miss_pct, 6) < MISS_MARGIN_PCT


def next_slot(end: float, t0: float, k: int, period: float) -> tuple[int, bool]:
    """The index of the next cycle's deadline after a cycle that ended at ``end`` and was followed by slot ``k``;
    and whether it overran that slot (a miss: the schedule skips to the first deadline still ahead)."""
    if end > t0 + k * period:
        return int((end - t0) / period) + 1, True
    return k, False


@dataclass(frozen=True)
class PacingFigures:
    """What a loop on the deadline grid did: cycles run, deadlines missed, the wake-up lateness."""

    rate_hz: float
    seconds: float
    cycles: int
    misses: int
    late_p99_us: float  # how late a cycle started after its deadline (the sleep's wake-up), 99th percentile

    @property
    def miss_pct(self) -> float:
        return 100.0 * self.misses / max(self.cycles, 1)

    def as_dict(self) -> dict[str, float | int]:
        return {**asdict(self), "miss_pct": round(self.miss_pct, 3)}


def bare_loop(rate_hz: float, seconds: float, stop: Callable[[], bool] | None = None) -> PacingFigures:
    """The service's deadline grid at ``rate_hz`` for ``seconds`` with no work in the cycle, on this thread;
    ``stop`` ends it early (checked once a cycle: a SIGTERM during the service's start-up check)."""
    period = 1.0 / rate_hz
    late: list[float] = []
    misses = 0
    clock, sleep = time.monotonic, time.sleep
    t0 = clock()
    k = 0
    while True:
        deadline = t0 + k * period
        now = clock()
        if deadline > now:
            sleep(deadline - now)
            now = clock()
        if now - t0 >= seconds or (stop is not None and stop()):
            break
        late.append(now - deadline)
        k, missed = next_slot(clock(), t0, k + 1, period)
        misses += missed
    late.sort()
    p99 = late[min(len(late) - 1, int(0.99 * len(late)))] * 1e6 if late else float("nan")
    return PacingFigures(rate_hz, seconds, len(late), misses, round(p99, 1))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.service.pacing", description=__doc__.split("\n")[0])
    p.add_argument("--rate", type=float, required=True, help="Hz")
    p.add_argument("--seconds", type=float, default=2.0)
    p.add_argument("--cpu", type=int, nargs="*", default=[], help="CPUs of the loop's thread (control.cpu_affinity)")
    p.add_argument("--priority", type=int, default=0, help="SCHED_FIFO priority (control.realtime_priority)")
    args = p.parse_args(argv)
    if not 5 <= args.rate <= 5000 or not args.seconds > 0:
        p.error(f"--rate {args.rate:g} must be within 5..5000 Hz and --seconds {args.seconds:g} positive")
    got = claim(RealtimeSettings(tuple(args.cpu), args.priority))
    try:
        figures = bare_loop(args.rate, args.seconds)
    finally:
        release()
    print(json.dumps({**figures.as_dict(), "realtime": got.as_dict()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
