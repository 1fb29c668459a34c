"""Does the configured rate hold on this machine? ``hil run`` measures it at start-up, before anything may move.

The service starts inactive, so its first cycles command the valves' null whatever they cost: those are the ones
measured. Before the first cycle the cycle thread, with its CPU and priority already applied, runs the bare
deadline grid for :data:`BARE_S` (:func:`hil.service.pacing.bare_loop`: what the machine alone misses); then the real
cycle for :data:`WARM_UP_S` (at least :data:`MIN_CYCLES` cycles) with the feedback it gets. The rate holds when both:

- the cycle's compute p99 (drain, step, send, publish: what :class:`~hil.service.runner.TimingStats` times) fits in
  the period, and
- its deadline misses exceed the bare loop's by less than :data:`~hil.service.pacing.MISS_MARGIN_PCT` of cycles
  (the bench's criterion, ``hil bench``) or by fewer than :data:`MIN_EXCESS_MISSES` misses: a second holds 200
  cycles at 200 Hz, where one miss is 0.5 %; a sound machine misses once in a while (the bench's 20 s runs: 0.1 % at
  200 Hz here), and one miss in a short window says nothing of a 0.1 % rate, two do.

When it does not, the service says so in one line with a rate that would (:func:`rate_that_would_hold`) and refuses
every arm (``--arm``, ``control.arm``, ``hil ctl arm``) while it keeps running inactive, unless
``control.allow_overrun = true``: then the line is a warning, and the arm is not held back for the measurement.
While it measures (about a second), an arm request waits (``--arm``) or is refused with the reason (``hil ctl``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from hil.service.pacing import PacingFigures, excess_misses_hold

BARE_S = 0.5  # s of the bare grid before the first cycle (the floor under the cycle's misses)
WARM_UP_S = 1.0  # s of real cycles measured
MIN_CYCLES = 20  # ... and at least this many (2 s at 10 Hz)
MIN_EXCESS_MISSES = 2  # misses beyond the bare loop's share that count against the rate (see above)
# The rate offered instead: the highest of these whose period is at least HEADROOM times the compute p99. Twice: the
# cycle's compute grows at lower rates (more frames drained per cycle, colder caches: hil bench's 1 kHz p99 of
# 1375 µs became 2560 µs at 500 Hz on the build machine), so a period just above the p99 would not hold either.
RATES_OFFERED = (5000.0, 2000.0, 1000.0, 500.0, 200.0, 100.0, 50.0, 20.0, 10.0, 5.0)
HEADROOM = 2.0


def rate_that_would_hold(compute_p99_us: float, below_hz: float) -> float | None:
    """The highest offered rate under ``below_hz`` (the one that did not hold) with room for the measured compute
    (None: not even the lowest)."""
    return next((r for r in RATES_OFFERED if r < below_hz and 1e6 / r >= HEADROOM * compute_p99_us), None)


@dataclass(frozen=True)
class RateVerdict:
    rate_hz: float
    cycles: int
    compute_p99_us: float
    miss_pct: float
    bare_miss_pct: float
    holds: bool
    would_hold_hz: float | None  # None when it holds
    allow_overrun: bool

    def line(self) -> str:
        """What ``hil run`` logs: one line, with what to do."""
        budget = 1e6 / self.rate_hz
        figures = (f"compute p99 {self.compute_p99_us:.0f} µs of a {budget:.0f} µs period, deadline misses "
                   f"{self.miss_pct:.2f} % against the bare loop's {self.bare_miss_pct:.2f} % over {self.cycles} "
                   "cycles")  # fmt: skip
        if self.holds:
            room = rate_that_would_hold(self.compute_p99_us, math.inf)
            more = (f"; its compute leaves room for up to {room:g} Hz (hil bench measures whether that holds)"
                    if room is not None and room > self.rate_hz else "")  # fmt: skip
            return f"control.rate_hz = {self.rate_hz:g} holds on this machine ({figures}){more}"
        offer = f"{self.would_hold_hz:g} Hz would" if self.would_hold_hz else "no rate down to 5 Hz would"
        action = ("arming anyway (control.allow_overrun = true)" if self.allow_overrun else
                  "not arming: lower control.rate_hz, or set control.allow_overrun = true to arm anyway")  # fmt: skip
        return f"control.rate_hz = {self.rate_hz:g} does not hold on this machine ({figures}); {offer}; {action}"

    def as_dict(self) -> dict[str, Any]:
        return {"rate_hz": self.rate_hz, "holds": self.holds, "would_hold_hz": self.would_hold_hz,
                "cycles": self.cycles, "compute_p99_us": round(self.compute_p99_us, 1),
                "miss_pct": round(self.miss_pct, 3), "bare_miss_pct": round(self.bare_miss_pct, 3),
                "allow_overrun": self.allow_overrun}  # fmt: skip


def judge(rate_hz: float, compute_us: list[float], misses: int, bare: PacingFigures,
          allow_overrun: bool) -> RateVerdict:  # fmt: skip
    """The verdict from the measured cycles (their compute times, µs; the misses among them) and the bare loop."""
    cycles = len(compute_us)
    p99 = float(np.percentile(compute_us, 99)) if compute_us else math.inf
    miss_pct = 100.0 * misses / max(cycles, 1)
    few = misses - bare.miss_pct * cycles / 100.0 < MIN_EXCESS_MISSES
    holds = cycles > 0 and p99 <= 1e6 / rate_hz and (few or excess_misses_hold(miss_pct, bare.miss_pct))
    return RateVerdict(rate_hz, cycles, p99, miss_pct, bare.miss_pct, holds,
                       None if holds else rate_that_would_hold(p99, rate_hz), allow_overrun)  # fmt: skip


class RateCheck:
    """The start-up measurement as the service runs it: the bare loop's figures, then the first cycles', then the
    verdict; :attr:`refusal` is why an arm is refused now ('' when arming is allowed)."""

    def __init__(self, rate_hz: float, allow_overrun: bool, arm_requested: bool) -> None:
        self.rate_hz, self.allow_overrun = rate_hz, allow_overrun
        self.arm_requested = arm_requested  # --arm / control.arm: armed once the verdict allows it
        self.bare: PacingFigures | None = None
        self.verdict: RateVerdict | None = None

    @property
    def measuring(self) -> bool:
        return self.verdict is None

    @property
    def refusal(self) -> str:
        if self.allow_overrun:
            return ""
        if self.verdict is None:
            return (f"measuring this machine's control cycle at {self.rate_hz:g} Hz (its first {WARM_UP_S:g} s, "
                    "valves at null): arm again in a moment")  # fmt: skip
        return "" if self.verdict.holds else self.verdict.line()

    @staticmethod
    def done(elapsed_s: float, cycles: int) -> bool:
        """Enough measured: the warm-up time and the least number of cycles."""
        return elapsed_s >= WARM_UP_S and cycles >= MIN_CYCLES

    def finish(self, compute_us: list[float], misses: int) -> RateVerdict:
        """The verdict on the cycles so far (all of them measured: the check starts with the first)."""
        assert self.bare is not None, "the bare loop runs before the first cycle"
        self.verdict = judge(self.rate_hz, compute_us, misses, self.bare, self.allow_overrun)
        return self.verdict

    def as_dict(self) -> dict[str, Any]:
        if self.verdict is None:
            return {"rate_hz": self.rate_hz, "holds": None, "measuring": True, "allow_overrun": self.allow_overrun}
        return {**self.verdict.as_dict(), "measuring": False}
