"""One control cycle, read → update → write, as a pure step: received frames in, frames to send and records out.

No clock, no bus, no files: the shell (:mod:`hil.service.runner`) owns those and calls :meth:`Controller.step` once
per period with the cycle's time. Order of a cycle:

1. validate and decode every frame that arrived (the codec counts each rejection by kind);
2. Kalman filter per HDU (predict-only when no displacement frame came);
3. desired foot position → EIKNN → joint angles → HDU position setpoint and velocity feed-forward;
4. servo law → valve commands;
5. lifecycle: only ``active`` sends enabled commands; everywhere else the valves get their null command;
6. energy accounting and the records for the log and telemetry.

On activation the leg first moves in HDU space to the trajectory's start pose (a quintic within the HDU speed and
acceleration limits); the trajectory starts when it is there.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from hil.codec import (
    CODEC,
    CONTROLLER,
    CapPressures,
    ControllerHeartbeat,
    ControllerState,
    EncodedFrame,
    FirmwareState,
    FirmwareStatus,
    FrameReceiver,
    HduDisplacement,
    Rejection,
    RejectKind,
    RodPressures,
    RollingCounter,
    ValveCommand,
)
from hil.cycle.accounting import EnergyAccountant
from hil.cycle.cycle_kernels import angle_kernel, displacement_kernel, foot_kernel, warm_up
from hil.cycle.estimator import LegEstimate, LegEstimator
from hil.cycle.frame_clock import SenderClock
from hil.cycle.lifecycle import Lifecycle, Observations, State
from hil.cycle.path_record import PathChange
from hil.cycle.servo import LegServo, Setpoint
from hil.cycle.trajectory_source import TrajectorySource
from hil.eiknn import EiknnSolver
from hil.leg.drive import drive_constants, hdu_displacement
from hil.leg.params import Leg

if TYPE_CHECKING:  # the service's types, named in signatures only: the cycle imports nothing of the shell
    from hil.cycle.leg_check import LegCheck
    from hil.service.config import Config
    from hil.service.path_energy import PathEnergyJob

Array = NDArray[np.float64]

HEARTBEAT_PERIOD = 0.01  # s, the DBC's cycle time of CTRL_HEARTBEAT
BOOTING_FOR = 0.5  # s the heartbeat carries the Booting flag after start (restart detection on the rig)
# Frame integrity failures count towards the invalid-frame burst; frames of other nodes (unknown ids) do not.
INTEGRITY_REJECTIONS = frozenset(
    {RejectKind.WRONG_LENGTH, RejectKind.BAD_CHECKSUM, RejectKind.OUT_OF_RANGE, RejectKind.REPEATED_COUNTER}
)
_HEARTBEAT_STATE = {
    State.STARTING: ControllerState.UNCONFIGURED,
    State.INACTIVE: ControllerState.INACTIVE,
    State.ACTIVE: ControllerState.ACTIVE,
    State.FAULT: ControllerState.FAULT,
    State.STOPPING: ControllerState.SHUTTING_DOWN,
}
NULL_COMMAND = (0.0, 0.0, 0.0)
# a cycle whose time since the last one is off the period by more than this fraction is irregular: the servo's
# adaptation skips the two periods it spans (hil.cycle.servo.LegServo.forget_commands); scheduling jitter is less
IRREGULAR_PERIOD = 0.25
ADAPT_MIN_RATE_HZ = 50.0  # Hz: below it the servo's adaptation is off (Controller.__init__ says why)


@dataclass
class Feedback:
    """The latest accepted values of each feedback frame."""

    dx: Array | None = None  # (3,) m piston displacements
    dx_time: float | None = None
    # every displacement frame of this cycle, in arrival order: the filter and the accounting take each one at its
    # sampling time; with the sender's periods since the frame before (the counter's step, 0 when unknown) and its
    # arrival when the sampling time came from the counter (None: timed by its arrival), for the filter's
    # arrival-jitter estimate
    dx_frames: list[tuple[float, Array, NDArray[np.bool_], int, float | None]] = field(default_factory=list)
    sensor_fault: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(3, dtype=bool))
    p1: Array = field(default_factory=lambda: np.full(3, np.nan))
    p2: Array = field(default_factory=lambda: np.full(3, np.nan))
    p_time: float | None = None
    firmware: FirmwareStatus | None = None


@dataclass(frozen=True)
class CycleOutput:
    frames: list[EncodedFrame]
    state: State
    records: dict[str, dict[str, Any]]  # channel → record (the /events channel is a list in ``events``)
    events: list[dict[str, Any]]
    stages_us: dict[str, float]
    path: PathChange | None = None  # the path changed at this cycle: the shell sends /path (hil.service.path_publisher)


def _following_error(x_ref: Array, x_hat: Array) -> float:
    """max |x_ref − x̂| over the HDUs, 0.0 when some entry is not finite (as np.max's NaN would be), in plain floats:
    numpy's dispatch on 3-vectors costs more than the arithmetic."""
    errors = [abs(a - b) for a, b in zip(x_ref.tolist(), x_hat.tolist(), strict=True)]
    return max(errors) if all(math.isfinite(e) for e in errors) else 0.0


def _finite_or_zero(v: Array) -> Array:
    """v with its non-finite entries 0.0 (np.where(np.isfinite(v), v, 0.0) in plain floats)."""
    return np.array([x if math.isfinite(x) else 0.0 for x in v.tolist()])


STUCK_FRAMES = 3  # consecutive unchanged displacement frames, with the commanded motion, that mean a stuck sensor


class Approach:
    """A rest-to-rest quintic in HDU space from where the leg is to where the trajectory starts."""

    def __init__(self, start: Array, goal: Array, leg: Leg, fraction: float = 0.5) -> None:
        distance = float(np.max(np.abs(goal - start)))
        # quintic peaks: speed 1.875·D/T, acceleration 5.77·D/T²; use `fraction` of each limit
        v, a = fraction * leg.limits.v_max, fraction * leg.limits.a_max
        self.duration = max(0.1, 1.875 * distance / v, float(np.sqrt(5.77 * distance / a)))
        self.start, self.delta = start, goal - start

    def position(self, t: float) -> Array:
        tau = min(max(t / self.duration, 0.0), 1.0)
        return self.start + tau**3 * (10 - 15 * tau + 6 * tau**2) * self.delta

    def at(self, t: float, period: float) -> tuple[Array, Array]:
        """Setpoint at t and the mean velocity over the next period (what a zero-order-held command must give)."""
        x = self.position(t)
        return x, (self.position(t + period) - x) / period


class Controller:
    """The controller's pure core. ``step(now, frames)`` once per period; ``arm``/``disarm``/``rearm``/``stop``."""

    def __init__(self, config: Config, solver: EiknnSolver, trajectory: TrajectorySource,
                 leg: Leg | None = None) -> None:  # fmt: skip
        leg = config.leg if leg is None else leg  # the configured leg ([model] leg), unless told another
        self.config, self.solver, self.trajectory, self.leg = config, solver, trajectory, leg
        self.period = config.control.period
        self.receiver = FrameReceiver(CODEC, CONTROLLER)
        # the filter's quantisation is the CAN database's displacement resolution (one source)
        quantum = next(s.lsb for s in CODEC.layout(HduDisplacement).signals if s.name == "Displacement1")
        self.estimator = LegEstimator(replace(config.estimator, quantum=quantum))
        # each displacement frame's sampling time, from its counter and the rig's learnt schedule
        self.frame_clock = SenderClock() if config.estimator.timing == "counter" else None
        self.lifecycle = Lifecycle(config.lifecycle)
        # The inverted valve makes each HDU an integrator (command → velocity). Sampled with a zero-order hold and the
        # command applied within the period it was computed in, the PI loop e⁺ = (1 − kp·T)·e − T·∫ is deadbeat at
        # kp·T = 1 and stays well damped, with room for a ±20 % flow-model error, for kp·T ≤ 0.8 and ki·T² ≤ 0.05;
        # at low rates (the paper's 5 Hz) the configured gains are capped to keep it so. At ≥ 100 Hz the configured
        # gains (hydraulic limit, hil.cycle.servo) are far below these caps.
        gains = config.servo
        T = self.period
        # the adaptation learns over two periods (hil.cycle.servo): below ADAPT_MIN_RATE_HZ that window spans the
        # motion it should learn from, and at 10 Hz (the VM rig's rate) it took the foot from 1.7 to 3.8 % of the path
        # off it, its leakage term alone to 6 % at half speed (tests/test_rig_check.py): the nominal law drives there
        self.servo = LegServo(replace(gains, kp=min(gains.kp, 0.8 / T), ki=min(gains.ki, 0.05 / T**2)), leg,
                              adapt=config.control.rate_hz >= ADAPT_MIN_RATE_HZ)  # fmt: skip
        self.accounting = EnergyAccountant(leg)
        self.cmd_counter = RollingCounter(CODEC.layout(ValveCommand).counter_modulus)
        self.hb_counter = RollingCounter(CODEC.layout(ControllerHeartbeat).counter_modulus)
        self.feedback = Feedback()
        self._quantum = quantum
        self._v_cmd = np.zeros(3)  # m/s of motion the servo asked for (0 when the valves are at null)
        self._unchanged_motion = [0.0, 0.0, 0.0]  # m the pistons should have moved since each reading last changed
        self._unchanged_frames = [0, 0, 0]  # frames since each reading last changed
        self._dx_last: tuple[float, ...] | None = None
        self._dx_last_t = 0.0
        self._servo_at: float | None = None  # s, when the servo last commanded (its adaptation needs regular periods)
        self.cycle = 0
        self.t0: float | None = None
        self._next_heartbeat = -np.inf
        self._approach: Approach | None = None
        self._motion_t0: float | None = None  # trajectory time origin, once the approach is done
        self._x_ref_prev: Array | None = None
        self._k_ref = 0  # the trajectory sample that _x_ref_prev is the target of
        self.clamped_cycles = 0
        self.invalid_by_kind: dict[str, int] = {}
        self.can_ok, self.can_detail = True, ""
        self.logging_ok, self.log_dropped, self.telemetry_dropped = True, 0, 0
        self.following_error = 0.0  # m, this cycle's largest |s_ref − ŝ| while commanding
        self._firmware_restarts = 0  # the receiver's count of Booting rising edges already acted on
        self._firmware_restarted = False  # a restart seen; cleared once the firmware stops saying Booting
        self._accounted_to: float | None = None
        self._energy_ns = 0  # time spent in the accounting during this cycle's filter stage
        # the valve command the rig holds since this service's last cycle (null until it sends one): what the
        # accounting's drawn power takes for the interval up to each displacement frame of the next cycle
        self._u_held = np.zeros(3)
        self._energy_record: dict[str, Any] = self.accounting.update(np.zeros(3), np.zeros(3), np.zeros(3),
                                                                     self._u_held, 0.0, True)  # fmt: skip
        X0 = trajectory.start
        self.solver.step(X0[0], X0[1], X0[0], X0[1])  # loads the compiled kernels now, not in the first cycle
        self._cue = getattr(solver, "cue", None)  # a planner's (hil.dp.planner): the sample its next step is for
        warm_up()  # the cycle's own kernels (servo, energy, forward kinematics) likewise
        self._drive = np.array(drive_constants(leg))
        self._links = np.array(leg.geometry.links)
        self._L0 = leg.limits.L0
        self._foot = np.zeros(2)
        self._no_acceleration = np.zeros(3)  # the servo law takes no acceleration feed-forward
        self._pressures_ok = (np.zeros(3, dtype=bool), np.ones(3, dtype=bool))  # by pressures_ok: False, True
        # "hold" (not commanding), "approach" (moving to the start pose), "settle" (holding it until the leg is
        # there), "track"
        self.phase = "hold"
        self.unsettled = ""  # why the settle timed out (a following-error fault), empty while it has not
        self.state_before_stop: State | None = None
        self._notes: list[dict[str, Any]] = []  # /events records from the shell (commands), out with the next cycle
        # the methods' energy on the known path, computed beside the service (hil.service.path_energy); None: not
        self.path_energy: PathEnergyJob | None = None
        # the leg it runs and the one its model was trained on (hil.cycle.leg_check); None: not checked
        self.leg_check: LegCheck | None = None
        # the path or its timing changed since the last cycle's output: set where that happens (start, load, a
        # streamed target, the motion's start and end), so a cycle that changes nothing does no work for /path
        self.path_changed = True

    # ---- requests from the shell -----------------------------------------------------------------------------
    def arm(self) -> None:
        self.lifecycle.arm()

    def disarm(self) -> None:
        self.lifecycle.disarm()

    def rearm(self) -> None:
        self.lifecycle.rearm()

    def start_motion(self, trajectory: TrajectorySource) -> None:
        """Follow ``trajectory`` from now: while commanding, the leg approaches its start and then follows it (the
        shell decides when that is allowed: hil.service.control)."""
        self.trajectory = trajectory
        self._approach = self._motion_t0 = self._x_ref_prev = None
        self.solver.reset(trajectory.start_theta1)
        self.path_changed = True

    def start_pose(self) -> tuple[Array, bool]:
        """The joint angles the motion starts from (the approach's goal) and whether they are within the limits: the
        network's free start, chosen for this path when it is known (TrajectorySource.start_theta1), with the path
        ahead; the paper model's pose for X_0. Leaves the solver reset to start there."""
        traj = self.trajectory
        X0 = traj.start
        self.solver.reset(traj.start_theta1)
        theta0, ok, _ = self.solver.step(X0[0], X0[1], X0[0], X0[1], traj.preview(0, self.solver.offsets))
        return theta0, ok

    @property
    def holding(self) -> bool:
        """Commanding and holding at the end of a non-looping path (its last sample reached; a silent stream)."""
        return self.lifecycle.commands_allowed and self.phase == "track" and self.trajectory.holds(self._k_ref)

    def note(self, record: dict[str, Any]) -> None:
        """An /events record from the shell (a command and its outcome), logged and published with the next cycle."""
        self._notes.append(record)

    def stop(self, reason: str) -> CycleOutput:
        """Enter stopping and return the last frames: a null valve command and a heartbeat saying so."""
        if self.state_before_stop is None:
            self.state_before_stop = self.lifecycle.state
        self.lifecycle.stop(reason)
        self._u_held[:] = NULL_COMMAND
        return CycleOutput(self._frames(False, NULL_COMMAND, self._t(), force_heartbeat=True), State.STOPPING, {},
                           self._events(), {})  # fmt: skip

    def set_can_status(self, ok: bool, detail: str = "") -> None:
        """The shell reports bus errors / interface down (a fault while it lasts)."""
        self.can_ok, self.can_detail = ok, detail

    def set_output_status(self, logging_ok: bool, log_dropped: int, telemetry_dropped: int) -> None:
        """The shell reports its logger and publisher (health only: never a fault)."""
        self.logging_ok, self.log_dropped, self.telemetry_dropped = logging_ok, log_dropped, telemetry_dropped

    # ---- the cycle -----------------------------------------------------------------------------------------
    def step(self, now: float, frames: Iterable[tuple[int, bytes, float]],
             deadline: float | None = None) -> CycleOutput:  # fmt: skip
        """One cycle at time ``now`` (s, monotonic) with the frames received since the last one.

        ``deadline``: the time this cycle was scheduled for (the shell's period grid; None: ``now``). The trajectory
        is sampled at it, so a cycle that wakes late still takes its own sample, not the next one (which the
        on-time cycle after it would then take again: a period without feed-forward mid-move).
        """
        if self.t0 is None:
            self.t0 = now
        clock = time.perf_counter_ns
        t_start = clock()
        invalid = self._read(frames)
        t_read = clock()

        fb = self.feedback
        firmware = fb.firmware
        # FaultSensor without a displacement fault bit is a pressure transducer: degrade to nominal pressures (the
        # position loop does not need them); a displacement fault makes that HDU stale, which faults below
        sensor_failed = firmware is not None and firmware.fault_sensor
        pressures_ok = self._pressures_fresh(now) and not sensor_failed
        est = self._estimate(now, pressures_ok)
        t_est = clock()

        x_ref, v_ref, theta, X_des, output_ok = self._setpoint(now if deadline is None else deadline, est.positions)
        t_ik = clock()

        if self._servo_at is not None and abs(now - self._servo_at - self.period) > IRREGULAR_PERIOD * self.period:
            self.servo.forget_commands()  # a late cycle or skipped deadlines: its motion teaches the adaptation nothing
        self._servo_at = now
        out = self.servo.command(Setpoint(x_ref, v_ref, self._no_acceleration), est.positions, est.velocities,
                                 fb.p1, fb.p2, self._pressures_ok[pressures_ok], self.period)  # fmt: skip
        t_servo = clock()

        firmware_fault = firmware is not None and (
            firmware.state == FirmwareState.FAULT or firmware.fault_over_pressure
            or (firmware.fault_cmd_timeout and self.lifecycle.state is State.ACTIVE)
        )  # fmt: skip
        restarts = self.receiver.counters.sender_restarts
        if restarts != self._firmware_restarts:  # its valves went to null and its state is unknown: never resume
            self._firmware_restarts, self._firmware_restarted = restarts, True
        elif self._firmware_restarted and firmware is not None and not firmware.booting:
            self._firmware_restarted = False  # booted: a re-arm may now be granted
        self.following_error = _following_error(x_ref, est.positions) if self.lifecycle.commands_allowed else 0.0
        state = self.lifecycle.update(Observations(
            t=now - self.t0, sensors_ready=self.estimator.initialised, stale=bool(est.stale.any()),
            invalid_frames=invalid,
            firmware_fault=bool(firmware_fault), firmware_restarted=self._firmware_restarted,
            following_error=self.following_error, unsettled=bool(self.unsettled), motion_mismatch=self.motion_mismatch,
            output_ok=output_ok and out.finite,
            can_ok=self.can_ok, logging_ok=self.logging_ok, pressures_ok=not sensor_failed,
            detail=self.can_detail if not self.can_ok else self.unsettled,
        ))  # fmt: skip
        active = self.lifecycle.commands_allowed
        if not active:
            self.servo.reset()
            if self._motion_t0 is not None:
                self.path_changed = True  # no longer following it: /path's t_start goes back to null
            self._approach = self._motion_t0 = None
            self.unsettled = ""
        # the motion meant to happen: feed-forward and position error, not the integrator (it holds against leakage)
        self._v_cmd = _finite_or_zero(out.v_star - out.integral) if active else np.zeros(3)
        u = tuple(out.u.tolist()) if active else NULL_COMMAND
        sent = self._frames(active, u, now)
        self._u_held[:] = u
        t_write = clock()

        records = self._records(now, est, x_ref, v_ref, theta, X_des, u, active, self._energy_record)
        t_records = clock()
        energy_ns, self._energy_ns = self._energy_ns, 0
        stages = {"read": (t_read - t_start) / 1e3, "filter": (t_est - t_read - energy_ns) / 1e3,
                  "energy": energy_ns / 1e3, "ik": (t_ik - t_est) / 1e3, "servo": (t_servo - t_ik) / 1e3,
                  "write": (t_write - t_servo) / 1e3, "records": (t_records - t_write) / 1e3}  # fmt: skip
        path = self._path_change(now) if self.path_changed else None
        self.cycle += 1
        return CycleOutput(sent, state, records, self._events(), stages, path)

    # ---- pieces ----------------------------------------------------------------------------------------------
    def _t(self) -> float:
        return 0.0 if self.t0 is None else self.t0

    def _read(self, frames: Iterable[tuple[int, bytes, float]]) -> int:
        fb, invalid = self.feedback, 0
        for can_id, data, t in frames:
            frame = self.receiver.receive(can_id, data, t)
            if isinstance(frame, Rejection):
                kind = frame.kind
                self.invalid_by_kind[kind.value] = self.invalid_by_kind.get(kind.value, 0) + 1
                invalid += kind in INTEGRITY_REJECTIONS
            elif isinstance(frame, HduDisplacement):
                fb.dx, fb.dx_time = np.asarray(frame.dx, dtype=float), t
                self._check_frozen(frame.dx, t)
                fb.sensor_fault = np.asarray(frame.sensor_fault, dtype=bool)
                step = self.receiver.last_step(HduDisplacement)
                clock = self.frame_clock
                sampled = t if clock is None else clock.observe(t, step)
                arrival = t if clock is not None and clock.timed else None
                fb.dx_frames.append((sampled, fb.dx, ~fb.sensor_fault, step or 0, arrival))
            elif isinstance(frame, CapPressures):
                fb.p1, fb.p_time = np.asarray(frame.p1, dtype=float), t
            elif isinstance(frame, RodPressures):
                fb.p2, fb.p_time = np.asarray(frame.p2, dtype=float), t
            elif isinstance(frame, FirmwareStatus):
                fb.firmware = frame
        return invalid

    def _estimate(self, now: float, pressures_ok: bool) -> LegEstimate:
        """Fold in every displacement frame of the cycle at its sampling time and account the energy between
        consecutive frames; the estimate is extrapolated to now (the filter stays at the newest sample).

        Accounting per feedback frame (not per cycle) keeps it independent of the control rate: at 5 Hz the rig
        still reports at 1 kHz. With no frame this cycle the estimate is extrapolated and nothing is accounted.
        """
        fb = self.feedback
        if not fb.dx_frames:
            return self.estimator.step(now, None, None)
        est = None
        for t, dx, valid, periods, arrival in fb.dx_frames:
            est = self.estimator.step(now, t, dx, valid, periods, arrival)
            if self._accounted_to is not None and t > self._accounted_to:
                t_energy = time.perf_counter_ns()  # timed apart from the filter: two stages in the /timing record
                self._energy_record = self.accounting.update(est.velocities, fb.p1, fb.p2, self._u_held,
                                                             t - self._accounted_to, pressures_ok)  # fmt: skip
                self._energy_ns += time.perf_counter_ns() - t_energy
            self._accounted_to = t if self._accounted_to is None else max(t, self._accounted_to)
        fb.dx_frames.clear()
        assert est is not None
        return est

    def _check_frozen(self, dx: tuple[float, ...] | Array, t: float) -> None:
        """Accumulate the motion the valves commanded since each HDU's reading last changed (plain floats: three
        numbers, where numpy's dispatch cost more than the arithmetic)."""
        last = self._dx_last
        if last is not None:
            dt = max(t - self._dx_last_t, 0.0)
            v, motion, frames = self._v_cmd.tolist(), self._unchanged_motion, self._unchanged_frames
            for i in range(3):
                if dx[i] == last[i]:
                    motion[i] += abs(v[i]) * dt
                    frames[i] += 1
                else:
                    motion[i], frames[i] = 0.0, 0
        self._dx_last, self._dx_last_t = dx if type(dx) is tuple else tuple(float(x) for x in dx), t

    @property
    def motion_mismatch(self) -> bool:
        quanta = self.config.control.stuck_sensor_quanta
        # A moving piston's reading can repeat in one frame (the valve's lag, a pressure transient as the command
        # changes; at 500 Hz one repeat already spans 20 quanta of commanded motion), never in several in a row.
        limit = quanta * self._quantum
        return quanta > 0 and any(m > limit and n >= STUCK_FRAMES
                                  for m, n in zip(self._unchanged_motion, self._unchanged_frames, strict=True))

    def _preview(self) -> str:
        """/health.preview: what the IK network saw of the path ahead (schemas)."""
        if not self.solver.offsets:  # the paper's network and the DP planner take no preview
            return "not_used"
        return "path" if self.solver.preview_active else "posture_only"

    def _pressures_fresh(self, now: float) -> bool:
        fb = self.feedback
        max_age = max(self.config.estimator.max_age_s, 2 * self.period)
        # in plain floats: numpy's dispatch on two 3-vectors cost more than the check (25 µs of the 1 kHz cycle)
        return fb.p_time is not None and now - fb.p_time <= max_age and all(
            math.isfinite(a + b) for a, b in zip(fb.p1.tolist(), fb.p2.tolist(), strict=True))

    def _setpoint(self, now: float, x_hat: Array) -> tuple[Array, Array, Array, Array, bool]:
        """HDU position setpoint for now (the cycle's deadline), velocity feed-forward to the next one, joint angles,
        desired foot."""
        T, traj = self.period, self.trajectory
        if self.lifecycle.state is not State.ACTIVE:
            # not moving: hold where the leg is (nothing is commanded anyway)
            X0 = traj.start
            # a policy network integrates its posture: at rest it starts afresh every cycle, where this path starts
            self.solver.reset(traj.start_theta1)
            theta, ok, _ = self.solver.step(X0[0], X0[1], X0[0], X0[1])
            self._x_ref_prev = None
            self.phase = "hold"
            return x_hat.copy(), np.zeros(3), theta, X0, True
        if self._motion_t0 is None:
            if self._approach is None:
                theta0, ok = self.start_pose()
                if not ok:
                    return x_hat.copy(), np.zeros(3), theta0, X0, False
                self._approach = Approach(x_hat.copy(), hdu_displacement(theta0, self.leg), self.leg,
                                          self.config.control.approach_speed)  # fmt: skip
                self._approach_t0 = now
            t = now - self._approach_t0
            x_ref, v_ref = self._approach.at(t, T)
            theta = np.empty(3)
            angle_kernel(x_ref, self._L0, self._drive, theta)
            self.phase = "approach" if t < self._approach.duration else "settle"
            if self.phase == "settle":
                # the motion starts from the start pose, not from wherever a lagging leg is when the approach's
                # time is up: hold the goal until the estimate is within the tolerance (bounded: then a fault)
                control = self.config.control
                off = float(np.max(np.abs(x_ref - x_hat)))
                if off <= control.settle_tolerance:
                    self._motion_t0 = now
                    self._x_ref_prev, self._k_ref = x_ref, 0
                    self.path_changed = True  # its time 0 is now: /path's t_start
                elif t >= self._approach.duration + control.settle_timeout:
                    self.unsettled = (f"the leg did not settle at the trajectory's start within "
                                      f"{control.settle_timeout:g} s of the approach ({off * 1e3:.2f} mm from it, "
                                      f"tolerance {control.settle_tolerance * 1e3:g} mm)")  # fmt: skip
            foot_kernel(x_ref, self._L0, self._drive, self._links, self._foot)
            return x_ref, v_ref, theta, self._foot.copy(), True
        self.phase = "track"
        k = round((now - self._motion_t0) / T)
        X_k, X_next = traj.at(k), traj.at(k + 1)
        if self._cue is not None:
            self._cue(k + 1)
        preview = traj.preview(k + 1, self.solver.offsets)  # the path ahead, for a policy network
        theta, ok, clamped = self.solver.step(X_k[0], X_k[1], X_next[0], X_next[1], preview, traj.trim(k + 1))
        self.clamped_cycles += clamped
        x_next = np.empty(3)
        displacement_kernel(theta, self._L0, self._drive, x_next)
        # track the previous target now, and feed forward the velocity that reaches the next one in one period
        x_ref = self._x_ref_prev if self._x_ref_prev is not None else x_next
        behind = k - self._k_ref  # > 0 after skipped deadlines: the previous target is sample k - behind
        if behind > 0:
            # skip ahead to sample k (linear in HDU space between the two targets) instead of feeding forward the
            # whole gap in one period: that was a 2-4x velocity burst after each overrun (500 Hz bench)
            x_ref = x_ref + (x_next - x_ref) * (behind / (behind + 1))
        v_ref = (x_next - x_ref) / T
        self._x_ref_prev, self._k_ref = x_next, k + 1
        return x_ref, v_ref, theta, X_k, ok and all(math.isfinite(x) for x in x_next.tolist())

    def _frames(self, active: bool, u: tuple[float, float, float], now: float,
                force_heartbeat: bool = False) -> list[EncodedFrame]:  # fmt: skip
        frames = [CODEC.encode(ValveCommand(u=u, enable=active, counter=self.cmd_counter.next()))]
        if force_heartbeat or now >= self._next_heartbeat:
            self._next_heartbeat = now + HEARTBEAT_PERIOD
            booting = self.t0 is not None and now - self.t0 < BOOTING_FOR
            state = _HEARTBEAT_STATE[self.lifecycle.state]
            heartbeat = ControllerHeartbeat(state=state, booting=booting, counter=self.hb_counter.next())
            frames.append(CODEC.encode(heartbeat))
        return frames

    def _events(self) -> list[dict[str, Any]]:
        out = []
        for e in self.lifecycle.drain_events():
            kind = e.get("event", "info")
            if kind == "transition":
                text = f"{e['from']} -> {e['to']}: {e.get('reason', '')}"
                text += f" ({e['detail']})" if e.get("detail") else ""
                out.append({"cycle": self.cycle, "t": e["t"], "kind": "fault" if e["to"] == "fault" else "transition",
                            "text": text, "from_state": e["from"], "to_state": e["to"]})  # fmt: skip
            else:
                detail = ", ".join(f"{k}={v}" for k, v in e.items() if k not in ("t", "event"))
                out.append({"cycle": self.cycle, "t": e["t"], "kind": "info", "text": f"{kind}: {detail}"})
        notes, self._notes = self._notes, []
        out += [{"cycle": self.cycle, **note} for note in notes]  # a note carries its own t
        return out

    def _path_change(self, now: float) -> PathChange:
        """What /path needs to say the path changed at this cycle (the record is built off the cycle)."""
        self.path_changed = False
        t0 = self._t()
        target = getattr(self.trajectory, "target", None)  # a stream's: copied now, the stream moves on
        return PathChange(self.trajectory, None if self._motion_t0 is None else self._motion_t0 - t0, self.cycle,
                          now - t0, None if target is None else (float(target[0]), float(target[1])))

    @property
    def tracked_sample(self) -> int:
        """The trajectory sample the last tracking cycle took (counted from the start of the motion)."""
        return self._k_ref - 1

    def _path_energy(self) -> dict[str, Any]:
        """While tracking: each method's model-P energy on the path so far (a lookup, once the job has its result)."""
        job = self.path_energy
        if job is None or self.phase != "track":
            return {}
        table = job.get()
        if table is None:
            return {}
        k = self.tracked_sample
        return {"path_model_P": table.at(k), "path_t": k * self.period}

    def _adapted(self) -> dict[str, list[float]]:
        """/command's adapted servo values after this cycle (hil.cycle.servo; nominal while not commanding)."""
        servo = self.servo
        return {"flow_gain_extend": servo.flow_gain[0].tolist(), "flow_gain_retract": servo.flow_gain[1].tolist(),
                "velocity_offset": servo.offset.tolist(), "leakage_factor": servo.leakage.tolist()}  # fmt: skip

    def _records(self, now: float, est: Any, x_ref: Array, v_ref: Array, theta: Array, X_des: Array,
                 u: tuple[float, float, float], active: bool, energy: dict[str, Any]) -> dict[str, dict[str, Any]]:
        t = now - self._t()
        base = {"cycle": self.cycle, "t": t}
        fb = self.feedback
        dx = fb.dx if fb.dx is not None else np.full(3, np.nan)
        # the actual foot from forward kinematics of the measured displacements (not the filter's estimate)
        foot_kernel(dx, self._L0, self._drive, self._links, self._foot)
        actual = self._foot
        lc = self.lifecycle
        desired = X_des.tolist()
        return {
            "/state": {**base, "s_meas": dx.tolist(), "s_filt": est.positions.tolist(),
                       "v_filt": est.velocities.tolist(), "p1": fb.p1.tolist(), "p2": fb.p2.tolist()},
            "/setpoint": {**base, "theta": np.asarray(theta).tolist(), "s_ref": x_ref.tolist(),
                          "v_ref": v_ref.tolist(), "foot_desired": desired},
            "/command": {**base, "u": list(u), "enabled": active, **self._adapted()},
            "/foot": {**base, "desired": list(desired), "actual": actual.tolist(), "tracking": self.phase == "track",
                      "phase": self.phase},
            "/energy": {**base, **energy, **self._path_energy()},
            "/health": {**base, "state": lc.state.value, "fault": lc.fault.value if lc.fault else None,
                        "fault_detail": lc.fault_detail, "rejected": self.receiver.counters.as_dict(),
                        "degraded": lc.degraded, "degraded_causes": list(lc.degraded_causes),
                        "log_dropped": self.log_dropped, "telemetry_dropped": self.telemetry_dropped,
                        "spikes_rejected": self.estimator.spikes_rejected,
                        "frame_timing": "counter" if self.frame_clock is not None and self.frame_clock.timed
                                        else "arrival",
                        "following_error": self.following_error,
                        "clamped_cycles": self.clamped_cycles, "preview": self._preview()},
        }  # fmt: skip

