"""The in-process figures: each part's own ``measure()``, called with a size for ``--quick`` or the full run.

Nothing is re-measured here: every figure comes from the module that owns the part, so ``python -m <module>`` and
``hil bench`` print the same thing. A part that cannot be measured (a missing model file, an import error) is
reported as ``{"not_measured": reason}`` and the rest goes on.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any


def _guarded(fn: Callable[[], dict[str, Any]]) -> dict[str, Any]:
    started = time.perf_counter()
    try:
        out = dict(fn())
    except Exception as exc:  # a benchmark part failing must not lose the others' figures
        return {"not_measured": f"{type(exc).__name__}: {exc}"}
    out["bench_s"] = round(time.perf_counter() - started, 2)
    return out


def _inference() -> dict[str, Any]:
    from hil.offline.bench import measure

    return measure(dp=False)


def _dp(quick: bool) -> dict[str, Any]:
    from hil.dp.bench import measure, measure_planner

    planner = measure_planner(n_theta=256 if quick else 1024, repeats=1 if quick else 2)
    return {**measure(sizes=(256,) if quick else (256, 1024, 2048), repeats=1 if quick else 2), **planner}


def _plant(quick: bool) -> dict[str, Any]:
    from firmware_sim.bench import measure

    return measure(sim_seconds=0.2 if quick else 1.0, repeats=1 if quick else 3)


def _codec(quick: bool) -> dict[str, Any]:
    from hil.codec.bench import measure

    figures = measure(number=2000 if quick else 20000)
    return {k: v for k, v in figures.items() if k != "frames"} | {"frames": figures["frames"]}


def _estimator(quick: bool) -> dict[str, Any]:
    from hil.cycle.estimator import measure

    return measure(cycles=2000 if quick else 20000)


def _servo(quick: bool) -> dict[str, Any]:
    from hil.cycle.servo import measure

    return measure(cycles=2000 if quick else 20000)


def _mcap(quick: bool) -> dict[str, Any]:
    from hil.service.mcap_log import measure

    return measure(n=20000 if quick else 200_000)


def _zenoh(quick: bool) -> dict[str, Any]:
    from hil.service.telemetry import measure

    return measure(n=20000 if quick else 200_000)


def measure_components(quick: bool) -> dict[str, dict[str, Any]]:
    """Every in-process part, in the order of the cycle, then the offline tools."""
    return {
        "codec": _guarded(lambda: _codec(quick)),
        "estimator": _guarded(lambda: _estimator(quick)),
        "inference": _guarded(_inference),
        "servo": _guarded(lambda: _servo(quick)),
        "mcap": _guarded(lambda: _mcap(quick)),
        "zenoh": _guarded(lambda: _zenoh(quick)),
        "plant": _guarded(lambda: _plant(quick)),
        "dp": _guarded(lambda: _dp(quick)),
    }
