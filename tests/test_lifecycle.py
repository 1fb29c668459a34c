"""Lifecycle: every transition, fault latching, re-arm only once the condition cleared, event records."""

from __future__ import annotations

import pytest

from hil.cycle.lifecycle import FaultReason, Lifecycle, LifecycleSettings, Observations, State

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

PERIOD = 1e-3


class Clock:
    def __init__(self) -> None:
        self.k = 0

    def obs(self, **kw: object) -> Observations:
        self.k += 1
        return Observations(t=self.k * PERIOD, **kw)  # type: ignore[arg-type]


def active(settings: LifecycleSettings | None = None) -> tuple[Lifecycle, Clock]:
    lc, c = Lifecycle(settings or LifecycleSettings()), Clock()
    lc.arm()
    assert lc.update(c.obs()) is State.INACTIVE
    assert lc.update(c.obs()) is State.ACTIVE
    lc.drain_events()
    return lc, c


def test_starting_waits_for_sensors_then_inactive() -> None:
    lc, c = Lifecycle(), Clock()
    assert lc.state is State.STARTING and not lc.commands_allowed
    for _ in range(50):  # no feedback yet: stale, but that is expected while starting
        assert lc.update(c.obs(sensors_ready=False, stale=True)) is State.STARTING
    assert lc.update(c.obs()) is State.INACTIVE
    assert not lc.commands_allowed
    assert lc.events == [{"t": pytest.approx(51 * PERIOD), "event": "transition", "from": "starting",
                          "to": "inactive", "reason": "sensors ready"}]


def test_inactive_never_commands_without_arm() -> None:
    lc, c = Lifecycle(), Clock()
    for _ in range(100):
        lc.update(c.obs())
    assert lc.state is State.INACTIVE and not lc.commands_allowed


def test_arm_from_configuration_activates_after_one_inactive_cycle() -> None:
    lc, c = Lifecycle(), Clock()
    lc.arm()
    assert lc.update(c.obs(sensors_ready=False)) is State.STARTING
    assert lc.update(c.obs()) is State.INACTIVE
    assert lc.update(c.obs()) is State.ACTIVE and lc.commands_allowed
    assert [e["to"] for e in lc.drain_events()] == ["inactive", "active"]
    assert lc.events == []


def test_disarm_returns_to_inactive() -> None:
    lc, c = active()
    lc.disarm()
    assert lc.update(c.obs()) is State.INACTIVE
    assert lc.events[-1]["reason"] == "disarmed"


def test_stale_feedback_beyond_n_periods_faults() -> None:
    lc, c = active(LifecycleSettings(stale_periods=3))
    for _ in range(3):
        assert lc.update(c.obs(stale=True)) is State.ACTIVE
    assert lc.update(c.obs(stale=True)) is State.FAULT
    assert lc.fault is FaultReason.STALE_FEEDBACK and not lc.commands_allowed


def test_stale_feedback_while_inactive_is_reported_and_holds_an_arm_request_instead_of_faulting() -> None:
    """Inactive, the valves are null whatever the feedback does: a starved rig is said, not latched (a latched fault
    there needed rearm before the first arm of a service that started on a busy host)."""
    lc, c = Lifecycle(LifecycleSettings(stale_periods=3)), Clock()
    lc.update(c.obs())
    lc.drain_events()
    for _ in range(50):
        assert lc.update(c.obs(stale=True)) is State.INACTIVE
    assert [e["event"] for e in lc.drain_events()] == ["feedback_stale"]
    lc.arm()
    for _ in range(5):  # the request waits while the feedback is stale ...
        assert lc.update(c.obs(stale=True)) is State.INACTIVE and not lc.commands_allowed
    assert lc.update(c.obs()) is State.ACTIVE  # ... and is honoured on the first fresh cycle
    assert [(e["event"], e.get("to")) for e in lc.drain_events()] == [("feedback_fresh", None),
                                                                       ("transition", "active")]
    for _ in range(3):
        assert lc.update(c.obs(stale=True)) is State.ACTIVE
    assert lc.update(c.obs(stale=True)) is State.FAULT and lc.fault is FaultReason.STALE_FEEDBACK
    lc.rearm()  # in fault the staleness is a cause still present: rearm waits for it to clear
    assert lc.update(c.obs(stale=True)) is State.FAULT and lc.events[-1]["event"] == "rearm_refused"
    lc.rearm()
    assert lc.update(c.obs()) is State.INACTIVE


def test_intermittent_staleness_does_not_accumulate() -> None:
    lc, c = active(LifecycleSettings(stale_periods=3))
    for _ in range(20):
        for _ in range(3):
            lc.update(c.obs(stale=True))
        lc.update(c.obs())
    assert lc.state is State.ACTIVE


def test_invalid_frame_burst_in_window_faults_but_sparse_ones_do_not() -> None:
    lc, c = active(LifecycleSettings(invalid_count=5, invalid_window_s=0.1))
    for _ in range(40):  # one bad frame every 30 ms: at most 4 in any 100 ms
        lc.update(c.obs(invalid_frames=1))
        for _ in range(29):
            lc.update(c.obs())
    assert lc.state is State.ACTIVE
    lc.update(c.obs(invalid_frames=3))
    assert lc.update(c.obs(invalid_frames=2)) is State.FAULT
    assert lc.fault is FaultReason.INVALID_FRAMES


@pytest.mark.parametrize(
    ("obs", "reason"),
    [
        ({"firmware_fault": True}, FaultReason.FIRMWARE_FAULT),
        ({"output_ok": False}, FaultReason.OUTPUT_INVALID),
        ({"can_ok": False, "detail": "bus-off"}, FaultReason.CAN_ERROR),
    ],
)
def test_fault_reasons_from_active(obs: dict, reason: FaultReason) -> None:
    lc, c = active()
    assert lc.update(c.obs(**obs)) is State.FAULT
    assert lc.fault is reason and not lc.armed
    ev = lc.events[-1]
    assert ev["from"] == "active" and ev["to"] == "fault" and ev["reason"] == reason.value
    assert ev["detail"] == obs.get("detail", "")


def test_fault_from_inactive_blocks_arming() -> None:
    lc, c = Lifecycle(), Clock()
    lc.update(c.obs())
    assert lc.update(c.obs(firmware_fault=True)) is State.FAULT
    lc.arm()
    assert lc.update(c.obs()) is State.FAULT


def test_several_conditions_latch_the_most_fundamental_and_record_all() -> None:
    lc, c = active()
    lc.update(c.obs(can_ok=False, output_ok=False))
    assert lc.fault is FaultReason.CAN_ERROR
    assert lc.events[-1]["all"] == ["can_error", "output_invalid"]


def test_logging_failure_only_degrades() -> None:
    lc, c = active()
    assert lc.update(c.obs(logging_ok=False)) is State.ACTIVE
    assert lc.degraded and lc.commands_allowed
    assert lc.events[-1]["event"] == "degraded"
    lc.update(c.obs(logging_ok=False))
    assert len(lc.events) == 1  # reported on change, not every cycle
    lc.update(c.obs())
    assert not lc.degraded and lc.events[-1]["event"] == "recovered"


def test_fault_is_latched_after_the_condition_clears() -> None:
    lc, c = active()
    lc.update(c.obs(firmware_fault=True))
    for _ in range(100):
        assert lc.update(c.obs()) is State.FAULT
    assert lc.fault is FaultReason.FIRMWARE_FAULT


def test_rearm_refused_while_condition_present_then_granted() -> None:
    lc, c = active()
    lc.update(c.obs(firmware_fault=True))
    lc.rearm()
    assert lc.update(c.obs(firmware_fault=True)) is State.FAULT
    assert lc.events[-1] == {"t": pytest.approx(c.k * PERIOD), "event": "rearm_refused", "fault": "firmware_fault",
                             "present": ["firmware_fault"]}
    # a refused request is dropped, not kept pending
    assert lc.update(c.obs()) is State.FAULT
    lc.rearm()
    assert lc.update(c.obs()) is State.INACTIVE
    assert lc.fault is None and lc.events[-1]["cleared"] == "firmware_fault"
    # re-arming does not activate by itself: arm is explicit
    assert lc.update(c.obs()) is State.INACTIVE
    lc.arm()
    assert lc.update(c.obs()) is State.ACTIVE


def test_rearm_waits_for_the_invalid_frame_window_to_drain() -> None:
    lc, c = active(LifecycleSettings(invalid_count=5, invalid_window_s=0.1))
    lc.update(c.obs(invalid_frames=5))
    lc.rearm()
    assert lc.update(c.obs()) is State.FAULT  # the burst is still inside the window
    for _ in range(100):
        lc.update(c.obs())
    lc.rearm()
    assert lc.update(c.obs()) is State.INACTIVE


def test_rearm_outside_fault_is_ignored() -> None:
    lc, c = active()
    lc.rearm()
    assert lc.update(c.obs()) is State.ACTIVE
    assert lc.events == []


@pytest.mark.parametrize("start", ["starting", "inactive", "active", "fault"])
def test_stop_from_any_state_is_terminal(start: str) -> None:
    lc, c = Lifecycle(), Clock()
    if start != "starting":
        lc.arm()
        lc.update(c.obs())
        if start in ("active", "fault"):
            lc.update(c.obs())
        if start == "fault":
            lc.update(c.obs(can_ok=False))
    assert lc.state.value == start
    assert lc.stop("SIGTERM") is State.STOPPING
    assert lc.events[-1] == {"t": pytest.approx(c.k * PERIOD), "event": "transition", "from": start,
                             "to": "stopping", "reason": "SIGTERM"}
    lc.arm()
    lc.rearm()
    assert lc.update(c.obs()) is State.STOPPING and not lc.commands_allowed
