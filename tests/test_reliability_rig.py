"""Reliability: rig faults from firmware_sim against the controller, in lockstep on simulated time (deterministic).

Each fault is injected while the leg tracks the Table-8 line (the leg starts at the line's start pose, so tracking
begins after a 0.1 s approach). Tracking is judged on the rig's *true* piston positions (forward kinematics of the
plant state against the desired foot), so a sensor fault cannot hide or fake an error. The expected behaviour per
fault is stated in each test and in RELIABILITY.md: keeps tracking, degrades with a health flag, or goes to the safe
state (null commands) within a bounded time and recovers after re-arming.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pytest

from firmware_sim.faults import FaultSchedule, make_fault
from firmware_sim.firmware import BOOT_TIME, Rig
from hil.cycle.controller import Controller, CycleOutput
from hil.leg.drive import joint_angle
from hil.leg.kinematics import foot_position
from hil.leg.params import LEG
from hil.service.closed_loop import build_controller, run_lockstep
from hil.service.config import Config

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

LINE = replace(Config().trajectory, kind="table8", start=(0.0, -0.6), end=(0.4, -0.7), duration=2.0, loop=True)
CONFIG = replace(Config(), trajectory=LINE)
T = CONFIG.control.period
TRAVEL = np.array([0.4, 0.1])  # m, |end − start| of the line per axis: the % of travel of the Table-8 bound
FAULT_AT = 0.3  # s, well into tracking


@dataclass
class Run:
    """What a faulted run did, cycle by cycle."""

    t: list[float] = field(default_factory=list)
    state: list[str] = field(default_factory=list)
    fault: list[str | None] = field(default_factory=list)
    enabled: list[bool] = field(default_factory=list)
    u: list[tuple[float, ...]] = field(default_factory=list)
    true_error: list[np.ndarray | None] = field(default_factory=list)  # |desired − true foot| while tracking
    health: list[dict[str, Any]] = field(default_factory=list)
    energy: list[dict[str, Any]] = field(default_factory=list)
    events: list[tuple[float, str]] = field(default_factory=list)
    controller: Controller | None = None
    rig: Rig | None = None
    injected_drops: int = 0

    def peak_pct(self, t0: float, t1: float = np.inf) -> float:
        errs = [e for t, e in zip(self.t, self.true_error, strict=True) if e is not None and t0 <= t < t1]
        assert errs, "no tracked cycle in the window"
        return float(np.max(100.0 * np.max(errs, axis=0) / TRAVEL))

    def first(self, predicate: Callable[[int], bool], after: float = 0.0) -> float:
        return next(t for i, t in enumerate(self.t) if t >= after and predicate(i))


def start_pose() -> np.ndarray:
    theta0, ok = build_controller(CONFIG).start_pose()
    assert ok
    return theta0


THETA0 = None


def run_fault(faults: list[dict[str, Any]], seconds: float,
              actions: dict[float, Callable[[Controller], None]] | None = None,
              count_drops: bool = False) -> Run:  # fmt: skip
    """Run the line with ``faults``; ``actions`` are operator requests (re-arm, arm) at given times."""
    global THETA0
    if THETA0 is None:
        THETA0 = start_pose()
    controller = build_controller(CONFIG)
    run = Run(controller=controller)
    pending = sorted((actions or {}).items())

    def on_cycle(k: int, t: float, out: CycleOutput, rig: Rig) -> None:
        if k == 0:
            run.rig = rig
            if count_drops:
                _count_drops(rig, run)
        foot = out.records["/foot"]
        x_true = rig.plant.state().x
        true_foot = foot_position(joint_angle(x_true + LEG.limits.L0))
        run.t.append(t)
        run.state.append(out.state.value)
        run.fault.append(out.records["/health"]["fault"])
        run.enabled.append(out.records["/command"]["enabled"])
        run.u.append(tuple(out.records["/command"]["u"]))
        run.true_error.append(np.abs(true_foot - np.asarray(foot["desired"])) if foot["tracking"] else None)
        run.health.append(out.records["/health"])
        run.energy.append(out.records["/energy"])
        run.events += [(t, e["text"]) for e in out.events]
        while pending and t >= pending[0][0] - 1e-9:
            pending.pop(0)[1](controller)

    run_lockstep(CONFIG, seconds, faults=FaultSchedule([make_fault(f) for f in faults]), on_cycle=on_cycle,
                 theta0=THETA0, controller=controller)  # fmt: skip
    return run


def _count_drops(rig: Rig, run: Run) -> None:
    """Spy on the rig's outgoing queue: a frame handed to _queue that never reaches the bus was dropped."""
    queue = rig._queue

    def counting(encoded: tuple[int, bytes], t: float) -> None:
        before = rig._out.sequence
        queue(encoded, t)
        run.injected_drops += rig._out.sequence == before

    rig._queue = counting  # type: ignore[method-assign]


def rearm_then_arm(at: float) -> dict[float, Callable[[Controller], None]]:
    return {at: lambda c: c.rearm(), at + 0.01: lambda c: c.arm()}


def null_from(run: Run, t0: float, t1: float = np.inf) -> bool:
    cycles = [i for i, t in enumerate(run.t) if t0 <= t < t1]
    return bool(cycles) and all(not run.enabled[i] and run.u[i] == (0.0, 0.0, 0.0) for i in cycles)


@pytest.fixture(scope="module")
def baseline() -> Run:
    return run_fault([], 1.0)


def test_baseline_tracks_the_line_within_one_percent(baseline: Run) -> None:
    assert set(baseline.state[5:]) == {"active"}
    assert baseline.peak_pct(0.15) <= 1.0


@pytest.mark.parametrize("rate", [0.01, 0.10])
def test_frame_drops_keep_tracking_and_every_lost_frame_is_counted(rate: float) -> None:
    """1 % and 10 % of feedback frames lost: keeps tracking within the 1 % bound, no fault; lost_frames == drops."""
    run = run_fault([{"kind": "drop", "at_s": FAULT_AT, "until_s": 0.8, "params": {"rate": rate}}], 1.0,
                    count_drops=True)  # fmt: skip
    assert set(run.state[5:]) == {"active"}, run.events
    assert run.peak_pct(0.15) <= 1.0
    rejected = run.health[-1]["rejected"]
    assert run.injected_drops > 0.5 * rate * 0.5 * 4100  # ~4.1 frames per ms over the 0.5 s window
    assert rejected["lost_frames"] == run.injected_drops
    assert rejected["bad_checksum"] == rejected["repeated_counter"] == 0


def test_all_frames_dropped_goes_to_the_safe_state_and_recovers_after_rearm() -> None:
    """100 % drops: stale → fault and null commands within max_age + 2 periods; re-arm after the rig is back."""
    until = 0.5
    run = run_fault([{"kind": "drop", "at_s": FAULT_AT, "until_s": until, "params": {"rate": 1.0}}], 1.4,
                    actions=rearm_then_arm(0.55))  # fmt: skip
    bound = FAULT_AT + CONFIG.estimator.max_age_s + 2 * T
    assert run.first(lambda i: run.fault[i] == "stale_feedback") <= bound
    assert null_from(run, bound, 0.55)
    assert run.first(lambda i: run.state[i] == "active", after=0.55) <= 0.57
    assert run.peak_pct(0.9) <= 1.0  # tracking again (the approach back to the start took ~0.3 s)


def test_delay_and_jitter_within_the_staleness_limit_keep_tracking() -> None:
    run = run_fault([{"kind": "delay", "at_s": FAULT_AT, "until_s": 0.8,
                      "params": {"delay_s": 0.002, "jitter_s": 0.001}}], 1.0)  # fmt: skip
    assert set(run.state[5:]) == {"active"}, run.events
    assert run.peak_pct(0.15) <= 1.0


def test_delay_beyond_the_staleness_limit_goes_to_the_safe_state() -> None:
    run = run_fault([{"kind": "delay", "at_s": FAULT_AT, "until_s": 0.6, "params": {"delay_s": 0.010}}], 0.7)
    bound = FAULT_AT + CONFIG.estimator.max_age_s + 2 * T
    assert run.first(lambda i: run.fault[i] == "stale_feedback") <= bound
    assert null_from(run, bound)


def test_stuck_displacement_sensor_goes_to_the_safe_state_before_the_leg_runs_away() -> None:
    """A frozen knee reading while the valve moves the piston: motion_mismatch within 50 ms, true error stays
    small; re-arm is refused while the reading stays frozen and granted once it lives again."""
    run = run_fault([{"kind": "stuck_sensor", "at_s": FAULT_AT, "until_s": 0.6, "params": {"hdu": 2}}], 1.4,
                    actions={0.45: lambda c: c.rearm(), **rearm_then_arm(0.65)})  # fmt: skip
    faulted = run.first(lambda i: run.fault[i] == "motion_mismatch")
    assert faulted <= FAULT_AT + 0.05
    assert null_from(run, faulted + T, 0.65)
    assert run.peak_pct(0.15, faulted + T) <= 1.0  # caught before the knee ran away (unchecked: 30 %)
    assert any("rearm_refused" in text for t, text in run.events if 0.45 <= t < 0.5)
    assert run.first(lambda i: run.state[i] == "active", after=0.65) <= 0.67
    # the leg rejoins the line with a transient (measured 1.05 % at 1.1 s; 0.99 % when the line started at the start
    # network's guess, 3.9° higher at the hip than the start chosen for it) ...
    assert run.peak_pct(1.1) <= 1.2
    assert run.peak_pct(1.3) <= 0.3  # ... that has settled 0.65 s after the re-arm (measured 0.15 %; 0.12 %)


def test_sensor_spikes_are_gated_by_the_filter_and_counted() -> None:
    """1 mm spikes on 5 % of the knee readings: the Kalman gate rejects them, tracking (true) stays within 1 %."""
    run = run_fault([{"kind": "sensor_spike", "at_s": FAULT_AT,
                      "params": {"hdu": 2, "magnitude": 0.001, "rate": 0.05}}], 1.0)  # fmt: skip
    assert set(run.state[5:]) == {"active"}, run.events
    assert run.peak_pct(0.15) <= 1.0
    spikes = run.health[-1]["spikes_rejected"]
    assert spikes[0] == spikes[2] == 0 and spikes[1] >= 0.5 * 0.05 * 700


def test_pressure_sensor_failure_degrades_accounting_and_says_so() -> None:
    """A failed cap-side transducer: no fault, the servo uses nominal pressures and keeps tracking; /energy says
    pressures_valid false, /health degraded with cause "pressures" while it lasts."""
    run = run_fault([{"kind": "pressure_sensor_failure", "at_s": FAULT_AT, "until_s": 0.7,
                      "params": {"hdu": 1, "chamber": 1}}], 1.0)  # fmt: skip
    assert set(run.state[5:]) == {"active"}, run.events
    assert run.peak_pct(0.15) <= 1.0
    during = [i for i, t in enumerate(run.t) if FAULT_AT + 0.02 <= t < 0.7]
    before = [i for i, t in enumerate(run.t) if 0.1 <= t < FAULT_AT]
    assert all(run.energy[i]["pressures_valid"] for i in before)
    assert all(not run.energy[i]["pressures_valid"] for i in during)
    assert all(run.health[i]["degraded_causes"] == ["pressures"] for i in during)
    assert all(np.isnan(run.energy[i]["p_hyd_meas"]).all() for i in during)  # unknown, not zero
    assert all(np.isnan(run.energy[i]["p_drawn"]).all() for i in during)  # likewise, and not totalled:
    assert run.energy[during[-1]]["e_drawn"] == run.energy[during[0]]["e_drawn"]
    assert run.health[-1]["degraded_causes"] == [] and any("recovered" in text for _, text in run.events)


def test_mild_valve_saturation_keeps_tracking_and_reports_the_following_error(baseline: Run) -> None:
    # 0.4 V: here the leg lags 4.5x the baseline (0.53 mm, peak 2.1 % of travel). From the start chosen for the line
    # (hil.eiknn.start_search) its motion needs more valve opening than from the start network's guess, where 0.3 V
    # lagged 3.2x; from the chosen start 0.3 V lags 11x (1.3 mm, 5.1 %), 0.45 V 2.4x
    run = run_fault([{"kind": "valve_saturation", "at_s": FAULT_AT, "params": {"limit_V": 0.4}}], 1.0)
    assert set(run.state[5:]) == {"active"}, run.events
    assert run.peak_pct(0.15) <= 3.0
    follow = max(h["following_error"] for h in run.health)
    assert follow > 2 * max(h["following_error"] for h in baseline.health)  # health shows the lag
    assert follow <= CONFIG.lifecycle.following_error_m


def test_severe_valve_saturation_goes_to_the_safe_state() -> None:
    run = run_fault([{"kind": "valve_saturation", "at_s": FAULT_AT, "until_s": 0.6, "params": {"limit_V": 0.05}}],
                    1.3, actions=rearm_then_arm(0.65))  # fmt: skip
    faulted = run.first(lambda i: run.fault[i] in ("motion_mismatch", "following_error"))
    assert faulted <= FAULT_AT + 0.3
    assert null_from(run, faulted + T, 0.65)
    assert run.first(lambda i: run.state[i] == "active", after=0.65) <= 0.67


def test_firmware_reset_stops_commanding_until_rearmed_after_boot() -> None:
    """A firmware reset (counters restart, valves null, Booting for 0.5 s): fault firmware_restart at the next status
    frame; re-arm refused while the rig still boots, granted after; then tracking resumes."""
    reset = 0.5
    run = run_fault([{"kind": "counter_restart", "at_s": reset}], 1.8,
                    actions={0.7: lambda c: c.rearm(), **rearm_then_arm(reset + BOOT_TIME + 0.05)})  # fmt: skip
    faulted = run.first(lambda i: run.fault[i] == "firmware_restart")
    assert faulted <= reset + 0.01 + 2 * T  # FW_STATUS comes every 10 ms
    assert null_from(run, faulted + T, reset + BOOT_TIME + 0.05)
    assert any("rearm_refused" in text for t, text in run.events if 0.7 <= t < 0.75)
    assert run.health[-1]["rejected"]["sender_restarts"] == 1
    assert run.first(lambda i: run.state[i] == "active", after=reset + BOOT_TIME) <= reset + BOOT_TIME + 0.07
    # the re-engagement under gravity load (integrator restarted from zero) costs a transient, then the 1 % bound.
    # The transient is largest at the first tracking cycle, where the settle tolerance (0.5 mm per HDU) lets the
    # motion begin: at the policy network's start pose that is up to 2.3 mm of foot error in y (2.3 % of the 100 mm
    # travel; 1.9 % at the paper network's start pose)
    resumed = run.first(lambda i: run.true_error[i] is not None, after=reset + BOOT_TIME)
    assert run.peak_pct(resumed) <= 2.5
    assert run.peak_pct(1.6) <= 1.0
