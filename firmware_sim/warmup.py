"""The simulated rig's kernels compiled or loaded before ``firmware-sim`` says it runs, not in its first frames.

The rig's own: it needs the plant, the firmware and the cache (:mod:`hil.compile_watch`), nothing of the service
(whose warm-up, :mod:`hil.service.warmup`, runs this rig and the service together).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from firmware_sim.firmware import FirmwareConfig, Rig
from firmware_sim.plant import DEFAULT_PLANT
from hil.compile_watch import CompileWatch, WarmUp
from hil.leg.drive import joint_angle
from hil.numba_cache import cache_dir


def warm_up_rig(plant: Any = None) -> WarmUp:
    """The simulated rig's kernels alone, for ``firmware-sim`` (a process without the service): its plant
    integrated for a few frame periods and its frames built."""
    plant = plant or DEFAULT_PLANT
    t0 = time.perf_counter()
    with CompileWatch(warn=False) as watch:
        rig = Rig(joint_angle(np.full(3, 0.035) + plant.leg.limits.L0, plant.leg), FirmwareConfig(), plant)
        rig.step_until(0.005)
        list(rig.frames_due(0.005))
    return WarmUp(time.perf_counter() - t0, tuple(watch.compiled), str(cache_dir()))
