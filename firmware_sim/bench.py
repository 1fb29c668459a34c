"""Benchmark of the simulated rig: ``python -m firmware_sim.bench`` prints the real-time factors.

Figures (one core, wall time, best of ``repeats``): the plant alone (coupled leg + 3 HDUs, fixed-step RK4), and the
whole rig per 1 ms period (plant + truth energies + sensor model + frame encoding), both as simulated seconds per
wall second. Real time needs a factor > 1; the target is ≥ 3 (one simulated second in ≤ 1/3 s).
"""

from __future__ import annotations

import json
import time

import numpy as np

from firmware_sim.firmware import FirmwareConfig, Rig
from firmware_sim.plant import STEP, Plant, PlantConfig
from hil.leg.drive import joint_angle
from hil.leg.params import LEG

MID = np.full(3, LEG.limits.L0 + 0.035)


def _best(fn: object, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()  # type: ignore[operator]
        best = min(best, time.perf_counter() - t0)
    return best


def measure(sim_seconds: float = 1.0, repeats: int = 3, step: float = STEP) -> dict[str, float]:
    """Real-time factors of the plant and of the rig (simulated s per wall s) and the per-step costs."""
    plant = Plant(joint_angle(MID), PlantConfig(step=step))  # compiles the kernels
    plant.set_command(np.array([1.0, -1.0, 0.5]))
    state = {"t": 0.0}

    def plant_run() -> None:
        state["t"] += sim_seconds
        plant.advance_to(state["t"])

    plant_wall = _best(plant_run, repeats)
    rig = Rig(joint_angle(MID), FirmwareConfig(), PlantConfig(step=step))
    clock = {"k": 0}
    periods = round(sim_seconds * 1000)

    def rig_run() -> None:
        for _ in range(periods):
            clock["k"] += 1
            t = clock["k"] * 1e-3
            rig.step_until(t)
            rig.frames_due(t)

    rig_wall = _best(rig_run, repeats)
    return {
        "step_us": step * 1e6,
        "plant_realtime_factor": sim_seconds / plant_wall,
        "plant_wall_per_sim_s": plant_wall / sim_seconds,
        "plant_us_per_step": plant_wall / (sim_seconds / step) * 1e6,
        "rig_realtime_factor": sim_seconds / rig_wall,
        "rig_us_per_1ms_period": rig_wall / periods * 1e6,
    }


def main() -> None:
    for step in (STEP, 10e-6):
        print(json.dumps({k: round(v, 3) for k, v in measure(step=step).items()}))


if __name__ == "__main__":
    main()
