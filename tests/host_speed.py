"""How fast this host runs Python right now, against the build machine idle: what real-time bounds scale by.

The probe is the one the docs quote (README, docs/systemd.md): a Python loop of plain steps, here 10⁶ of them five
times, the median. The 2-core build machine otherwise idle takes 0.44 s for 10⁷ steps, :data:`REFERENCE_S` for 10⁶
(measured 2026-12-22: 33-57 ms for 10⁶ at load 14, other sessions' tests at idle priority beside it; 120-240 ms while
two of them compiled numba kernels at normal priority; a host slowed 5x takes 4-6 s for 10⁷). A test measures it in
the same minute as its real-time part (just before it), so the factor is the share of the CPU the test got.

A bound scaled by it still fails: a hang, a lost frame, a fault with no stall to explain it, or any figure beyond the
bound times the measured slowdown (at most :data:`MAX_SLOWDOWN`: beyond that the host is not one these bounds are
for, and the test fails rather than accept anything).
"""

from __future__ import annotations

import statistics
import time

REFERENCE_S = 0.044  # s for STEPS steps on the build machine otherwise idle (0.44 s for 10⁷, docs/systemd.md)
STEPS = 1_000_000
MAX_SLOWDOWN = 8.0


def _loop() -> float:
    t0 = time.perf_counter()
    for _ in range(STEPS):
        pass
    return time.perf_counter() - t0


def slowdown(repeats: int = 5) -> float:
    """This host's Python against the reference now: ≥ 1 (a faster host counts as the reference)."""
    return max(1.0, statistics.median(_loop() for _ in range(repeats)) / REFERENCE_S)


def scaled(bound: float, factor: float) -> float:
    """A wall-clock bound stated for the reference host, on a host ``factor`` times slower (capped)."""
    return bound * min(factor, MAX_SLOWDOWN)
