"""When the trajectory's motion starts and which sample each cycle takes, in lockstep with the simulated rig.

- A cycle that wakes late still takes the sample of its own deadline: otherwise it rounds to the next one, and the
  on-time cycle after it takes that again (a period of zero feed-forward mid-move, which the VM rig showed).
- After an overrun (deadlines passed without a cycle) the setpoint skips ahead to its sample instead of feeding
  forward the whole gap in one period (a 2-4x velocity burst).
- The motion begins only once the leg has settled at the trajectory's start; a leg that cannot get there within
  the settle timeout is a following-error fault that says so.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from firmware_sim.firmware import FirmwareConfig, Rig
from hil.cycle.controller import STUCK_FRAMES, CycleOutput
from hil.service.closed_loop import build_controller, run_lockstep
from hil.service.config import Config, ConfigError, parse_config

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

RATE_HZ = 100.0
FIRMWARE = FirmwareConfig(command_timeout=5 / RATE_HZ)  # a few periods, as the 1 kHz default is
LINE = replace(Config().trajectory, kind="table8", start=(0.0, -0.6), end=(0.4, -0.7), duration=2.0, loop=False)


def config(**control: float) -> Config:
    base = Config()
    return replace(base, control=replace(base.control, rate_hz=RATE_HZ, **control), trajectory=LINE,
                   estimator=replace(base.estimator, max_age_s=2.5 / RATE_HZ))  # fmt: skip


class Cycles:
    """Per cycle: the controller's phase, the desired foot and its following error."""

    def __init__(self) -> None:
        self.phase: list[str] = []
        self.desired: list[list[float]] = []
        self.following: list[float] = []
        self.v_ref: list[list[float]] = []

    def __call__(self, k: int, t: float, out: CycleOutput, rig: Rig) -> None:
        self.phase.append("track" if out.records["/foot"]["tracking"] else "")
        self.desired.append(out.records["/foot"]["desired"])
        self.following.append(out.records["/health"]["following_error"])
        self.v_ref.append(out.records["/setpoint"]["v_ref"])


def test_a_late_cycle_takes_its_own_sample_and_the_next_one_moves_on() -> None:
    cycles = Cycles()
    # mid-line (the approach takes ~1 s): wakes 0.6 period late, which rounds to the next sample by wake time
    late = {k: 0.6 / RATE_HZ for k in range(180, 260, 10)}
    result, _, _ = run_lockstep(config(), 3.4, FIRMWARE, on_cycle=cycles, late_wakes=late)
    assert result.state == "active", result.fault
    tracked = [k for k, p in enumerate(cycles.phase) if p == "track"]
    assert tracked[0] < 180 and tracked[-1] > 260
    desired = np.array(cycles.desired)
    step = np.linalg.norm(np.diff(desired[tracked], axis=0), axis=1)
    middle = slice(20, len(step) - 20)  # the quintic line is at rest only at its ends
    assert np.all(step[middle] > 0), f"a sample repeated at cycles {np.array(tracked)[1:][middle][step[middle] == 0]}"
    # and each cycle advanced by one sample: no skipped one either
    assert np.max(step[middle]) < 2 * np.median(step[middle])


def test_after_an_overrun_the_setpoint_skips_ahead_without_a_velocity_burst() -> None:
    on_time, skipping = Cycles(), Cycles()
    result, _, _ = run_lockstep(config(), 3.4, FIRMWARE, on_cycle=on_time)
    # mid-line: twice two deadlines pass without a cycle, once three
    overruns = {200, 201, 230, 231, 232}
    skipped, _, _ = run_lockstep(config(), 3.4, FIRMWARE, on_cycle=skipping, overruns=overruns)
    assert result.state == skipped.state == "active", (result.fault, skipped.fault)
    v_on_time = np.max(np.abs(np.array(on_time.v_ref)))
    v_skipping = np.max(np.abs(np.array(skipping.v_ref)))
    # the feed-forward stays the trajectory's speed: before the fix it was 3x and 4x it after these overruns
    assert v_skipping <= 1.05 * v_on_time, (v_skipping, v_on_time)
    assert skipped.peak_error_pct["x"] <= 1.5 * result.peak_error_pct["x"] + 0.1
    assert skipped.peak_error_pct["y"] <= 1.5 * result.peak_error_pct["y"] + 0.1


def test_the_motion_starts_only_once_the_leg_has_settled_at_the_start() -> None:
    tolerance = 2e-6  # m: below where the approach ends at 100 Hz (3-6 µm with the adaptive servo), so the settle waits
    cycles = Cycles()
    result, _, _ = run_lockstep(config(settle_tolerance=tolerance), 3.6, FIRMWARE, on_cycle=cycles)
    assert result.state == "active", result.fault
    first = cycles.phase.index("track")
    # the cycle before the first tracked one is where the controller saw the leg within the tolerance
    assert cycles.following[first - 1] <= tolerance
    # it did wait: the approach's last setpoints were further off than that
    approach = [f for f, p in zip(cycles.following[:first - 1], cycles.phase, strict=False) if f > 0]
    assert max(approach[-10:]) > tolerance


def test_a_leg_that_never_settles_faults_with_the_reason() -> None:
    # a tolerance below the displacement quantum cannot be met: the fault comes settle_timeout after the approach
    result, controller, _ = run_lockstep(config(settle_tolerance=1e-9, settle_timeout=0.3), 2.0, FIRMWARE)
    assert result.state == "fault"
    assert result.fault == "following_error"
    assert "did not settle at the trajectory's start within 0.3 s" in controller.lifecycle.fault_detail
    assert result.tracked_cycles == 0


def test_settle_fields_are_checked() -> None:
    with pytest.raises(ConfigError, match=r"control\.settle_tolerance"):
        parse_config({"control": {"settle_tolerance": -1.0}})
    with pytest.raises(ConfigError, match=r"control\.settle_timeout"):
        parse_config({"control": {"settle_timeout": "soon"}})


def test_one_repeated_reading_of_a_moving_piston_is_not_a_stuck_sensor_several_are() -> None:
    controller = build_controller(config())
    controller._v_cmd = np.full(3, 0.021)  # m/s commanded: 42 µm per 2 ms frame, above the 20 quanta (25 µm)
    dx, t = np.full(3, 0.04), 0.0

    def frame(moved: bool) -> bool:
        nonlocal dx, t
        t += 2e-3
        if moved:
            dx = dx + 40e-6
        controller._check_frozen(dx.copy(), t)
        return controller.motion_mismatch

    assert not any(frame(True) for _ in range(5))
    assert not frame(False)  # one repeat (a 500 Hz bench run faulted on this)
    assert not frame(True)
    assert [frame(False) for _ in range(STUCK_FRAMES)] == [False] * (STUCK_FRAMES - 1) + [True]
