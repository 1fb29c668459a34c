"""Lifecycle of the controller (after ros2_control): only an explicitly armed, healthy controller commands valves.

    starting ──sensors ready──▶ inactive ──armed──▶ active
        │                          ▲  │  ◀─disarm──   │
        │                     rearm│  └──fault──┐     │ fault
        └──────────fault──────────▶ fault ◀─────┴─────┘     any ──stop()──▶ stopping (terminal)

- *starting*: waiting for the first feedback; valves null.
- *inactive*: sensors read and the filter running, valves held at their null command.
- *active*: commands go out. The only state where :attr:`Lifecycle.commands_allowed` is True.
- *fault*: valves null, latched with its reason until :meth:`Lifecycle.rearm` finds the condition cleared; a fault
  also drops the arm request, so leaving fault never re-activates by itself.
- *stopping*: shutdown; valves null; terminal.

A fault is raised by stale feedback for more than ``stale_periods`` consecutive cycles while commanding (in
*inactive* the valves are already null: stale feedback there is a ``feedback_stale`` event, ``feedback_fresh`` when it
returns, and an arm request waits until the feedback is fresh again), a burst of at least
``invalid_count`` invalid frames within ``invalid_window_s``, the firmware's fault flag, a firmware restart (its
Booting flag rose again: the rig's state is unknown until an operator re-arms), a motion mismatch (a displacement
reading unchanged while the commanded flow should have moved the piston by many quanta: a stuck sensor, a blocked or
saturated valve), a following error
(setpoint minus estimate) beyond ``following_error_m`` while commanding (a saturated valve or a failing sensor: the
loop no longer controls what it measures) or a leg that does not settle at the trajectory's start after the approach,
a network/setpoint output outside limits or not finite, or a CAN error
(interface down, bus-off). A logging failure or failed pressure sensors are *not* faults: they only mark the
health ``degraded`` with their cause (energy records would be lost or the measured-power term unknown; the leg is
still safe).

Pure: :meth:`Lifecycle.update` takes one cycle's :class:`Observations` and returns the state; every transition is
appended to :attr:`Lifecycle.events` as a dict for the log.
"""

from __future__ import annotations

import collections
import enum
from dataclasses import dataclass
from typing import Any


class State(enum.Enum):
    STARTING = "starting"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FAULT = "fault"
    STOPPING = "stopping"


class FaultReason(enum.Enum):
    STALE_FEEDBACK = "stale_feedback"
    INVALID_FRAMES = "invalid_frames"
    FIRMWARE_FAULT = "firmware_fault"
    OUTPUT_INVALID = "output_invalid"
    CAN_ERROR = "can_error"
    FIRMWARE_RESTART = "firmware_restart"
    FOLLOWING_ERROR = "following_error"
    MOTION_MISMATCH = "motion_mismatch"


@dataclass(frozen=True)
class LifecycleSettings:
    stale_periods: int = 3  # consecutive stale cycles tolerated; one more faults
    invalid_count: int = 5  # invalid frames ...
    invalid_window_s: float = 0.1  # ... within this window fault
    following_error_m: float = 0.002  # m, |s_ref − ŝ| of any HDU; normal peaks: 0.2 mm (Table 8), 0.74 mm (random)


@dataclass(frozen=True)
class Observations:
    """What the cycle saw, reduced to what the lifecycle decides on."""

    t: float  # s, the cycle's time (monotonic clock)
    sensors_ready: bool = True  # every HDU estimator has had a measurement
    stale: bool = False  # some HDU estimate is stale
    invalid_frames: int = 0  # frames rejected by the codec this cycle (any kind)
    firmware_fault: bool = False  # the firmware's status frame reports a fault
    output_ok: bool = True  # network output / setpoints finite and within limits
    can_ok: bool = True  # interface up, no bus error
    firmware_restarted: bool = False  # the firmware rebooted since commands were last allowed (Booting still set)
    following_error: float = 0.0  # m, largest |s_ref − ŝ| over the HDUs this cycle (0 when not commanding)
    unsettled: bool = False  # the leg did not reach the trajectory's start within the settle timeout
    motion_mismatch: bool = False  # a displacement reading did not change while the valve should have moved it
    logging_ok: bool = True  # the MCAP logger keeps up (health only)
    pressures_ok: bool = True  # no pressure sensor reported failed (health only: the servo uses nominal pressures)
    detail: str = ""  # free text copied into a fault event (e.g. the CAN error message)


class Lifecycle:
    """The state machine. Call :meth:`update` once per cycle; :meth:`arm`, :meth:`disarm`, :meth:`rearm` and
    :meth:`stop` are requests from configuration, the command line or signals, acted on at the next update
    (``stop`` at once)."""

    def __init__(self, settings: LifecycleSettings = LifecycleSettings()) -> None:
        self.settings = settings
        self.state = State.STARTING
        self.fault: FaultReason | None = None
        self.fault_detail = ""
        self.degraded_causes: tuple[str, ...] = ()  # "logging", "pressures": health says what is degraded
        self.events: list[dict[str, Any]] = []
        self._armed = False
        self._rearm_requested = False
        self._stale_cycles = 0
        self._stale_reported = False  # a feedback_stale event was recorded in inactive and no feedback_fresh since
        self._invalid: collections.deque[tuple[float, int]] = collections.deque()
        self._invalid_in_window = 0
        self._t = 0.0

    @property
    def commands_allowed(self) -> bool:
        """True only in ``active``: everywhere else the shell sends the valves' null command."""
        return self.state is State.ACTIVE

    @property
    def degraded(self) -> bool:
        return bool(self.degraded_causes)

    @property
    def armed(self) -> bool:
        return self._armed

    def arm(self) -> None:
        """Request activation; honoured from inactive (or once starting has reached inactive)."""
        if self.state is not State.STOPPING:
            self._armed = True

    def disarm(self) -> None:
        """Stop commanding: active → inactive at the next update."""
        self._armed = False

    def rearm(self) -> None:
        """Ask to leave fault for inactive; granted at the next update only if no fault condition is present."""
        if self.state is State.FAULT:
            self._rearm_requested = True

    def stop(self, reason: str = "stop requested") -> State:
        """Enter ``stopping`` now, from any state."""
        if self.state is not State.STOPPING:
            self._transition(State.STOPPING, reason=reason)
        self._armed = False
        return self.state

    def drain_events(self) -> list[dict[str, Any]]:
        """Return and forget the events recorded since the last call."""
        events, self.events = self.events, []
        return events

    def _record(self, event: str, **fields: Any) -> None:
        self.events.append({"t": self._t, "event": event, **fields})

    def _transition(self, to: State, **fields: Any) -> None:
        self._record("transition", **{"from": self.state.value, "to": to.value, **fields})
        self.state = to

    def _count_invalid(self, t: float, n: int) -> int:
        if n > 0:
            self._invalid.append((t, n))
            self._invalid_in_window += n
        while self._invalid and self._invalid[0][0] <= t - self.settings.invalid_window_s:
            self._invalid_in_window -= self._invalid.popleft()[1]
        return self._invalid_in_window

    def fault_conditions(self, obs: Observations) -> list[FaultReason]:
        """Reasons present in this cycle, most fundamental first (the first one is latched). Updates counters."""
        invalid = self._count_invalid(obs.t, obs.invalid_frames)
        # before the first feedback none is expected: staleness only counts from inactive on
        starting = self.state is State.STARTING
        self._stale_cycles = self._stale_cycles + 1 if obs.stale and not starting else 0
        # inactive, the valves are null whatever the feedback does: a slow rig or a busy host starving it is
        # reported (an event, health's staleness), not latched as a fault that needs rearm before any arm; in fault it
        # is still a cause present, so rearm waits for it to clear
        stale_is_fault = self.state is not State.INACTIVE
        reasons = []
        if not obs.can_ok:
            reasons.append(FaultReason.CAN_ERROR)
        if obs.firmware_fault:
            reasons.append(FaultReason.FIRMWARE_FAULT)
        if obs.firmware_restarted and not starting:
            reasons.append(FaultReason.FIRMWARE_RESTART)
        if invalid >= self.settings.invalid_count:
            reasons.append(FaultReason.INVALID_FRAMES)
        if self._stale_beyond_limit and stale_is_fault:
            reasons.append(FaultReason.STALE_FEEDBACK)
        if not obs.output_ok and not starting:
            reasons.append(FaultReason.OUTPUT_INVALID)
        if obs.motion_mismatch:
            reasons.append(FaultReason.MOTION_MISMATCH)
        if obs.following_error > self.settings.following_error_m or obs.unsettled:
            reasons.append(FaultReason.FOLLOWING_ERROR)
        return reasons

    @property
    def _stale_beyond_limit(self) -> bool:
        return self._stale_cycles > self.settings.stale_periods

    def _report_staleness(self) -> None:
        stale = self._stale_beyond_limit
        if stale != self._stale_reported:
            self._record("feedback_stale" if stale else "feedback_fresh", cycles=self._stale_cycles)
            self._stale_reported = stale

    def update(self, obs: Observations) -> State:
        """Advance by one cycle and return the state the cycle must act on."""
        self._t = obs.t
        causes = tuple(c for c, ok in (("logging", obs.logging_ok), ("pressures", obs.pressures_ok)) if not ok)
        if causes != self.degraded_causes:  # health changes are events, not transitions
            for cause in sorted(set(causes) ^ set(self.degraded_causes)):
                self._record("degraded" if cause in causes else "recovered", cause=cause)
            self.degraded_causes = causes
        if self.state is State.STOPPING:
            return self.state
        reasons = self.fault_conditions(obs)
        if self.state is State.FAULT:
            if self._rearm_requested:
                self._rearm_requested = False
                if reasons:
                    self._record("rearm_refused", fault=self.fault.value if self.fault else None,
                                 present=[r.value for r in reasons])
                else:
                    self._transition(State.INACTIVE, reason="rearmed", cleared=self.fault.value if self.fault else None)
                    self.fault, self.fault_detail = None, ""
            return self.state
        if reasons:
            self.fault, self.fault_detail = reasons[0], obs.detail
            self._armed = False
            self._transition(State.FAULT, reason=reasons[0].value, all=[r.value for r in reasons], detail=obs.detail)
            return self.state
        if self.state is State.STARTING:
            if obs.sensors_ready:
                self._transition(State.INACTIVE, reason="sensors ready")
        elif self.state is State.INACTIVE:
            self._report_staleness()
            if self._armed and not obs.stale:  # an arm request waits for fresh feedback
                self._transition(State.ACTIVE, reason="armed")
        elif self.state is State.ACTIVE and not self._armed:
            self._transition(State.INACTIVE, reason="disarmed")
        return self.state
