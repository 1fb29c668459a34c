"""Timing of the lattice DP on the docs/model.md §5.6 example line (2 s, N = 125), and of the DP planner
(``control.planner = "dp"``) per second of path on that line and on the looped gait: ``python -m hil.dp.bench``."""

from __future__ import annotations

import time

import numba

from hil.dp.lattice import LatticeSettings, solve
from hil.trajectory import swing_gait, table8_line


def measure(sizes: tuple[int, ...] = (256, 1024, 2048), repeats: int = 3) -> dict[str, float]:
    """Wall and CPU seconds per DP run: best of ``repeats``, after a warm-up that pays numba's compile/cache load."""
    line = table8_line("S1T1")
    out: dict[str, float] = {"threads": float(numba.get_num_threads())}
    started = time.perf_counter()
    solve(line, LatticeSettings(n_theta=sizes[0]))
    out["first_call_s"] = time.perf_counter() - started
    for n_theta in sizes:
        best, cpu = float("inf"), float("inf")
        for _ in range(repeats):
            started, cpu_started = time.perf_counter(), time.process_time()
            result = solve(line, LatticeSettings(n_theta=n_theta))
            best = min(best, time.perf_counter() - started)
            cpu = min(cpu, time.process_time() - cpu_started)
        out[f"n_theta_{n_theta}_s"] = best
        out[f"n_theta_{n_theta}_cpu_s"] = cpu  # all threads together: robust against a busy machine
        out[f"n_theta_{n_theta}_cost_J"] = result.cost
    return out


def measure_planner(n_theta: int = 1024, repeats: int = 2) -> dict[str, float]:
    """Seconds of planning per second of path (best of ``repeats``): the S1T1 line (free start, as `hil run` plans
    an unlooped line) and one 4 s step of the gait (looped: the cyclic DP)."""
    from hil.dp.planner import plan_hip

    out: dict[str, float] = {}
    for name, path in (("line", table8_line("S1T1")), ("gait_cyclic", swing_gait(period=4.0))):
        best = min(plan_hip(path, path.t, n_theta=n_theta).seconds_per_second for _ in range(repeats))
        out[f"planner_{name}_s_per_s"] = best
    return out


if __name__ == "__main__":
    for key, value in measure_planner().items():
        print(f"{key:24s} {value:.4f}")
    for key, value in measure().items():
        print(f"{key:24s} {value:.4f}")
