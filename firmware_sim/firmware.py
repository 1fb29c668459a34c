"""The HDU electronics of the rig, simulated: a pure object driven by time, frames in, frames out.

    rig.step_until(t)        integrate the plant to t (s, the rig's own clock), enforcing the command timeout
    rig.handle_frame(msg)    one received python-can Message: validated by the team's FrameReceiver, counted
    rig.frames_due(t)        the python-can Messages to put on the bus at t (feedback, status), faults applied

No I/O and no clock of its own, so the same object runs in real time (``firmware_sim.main``) or in lockstep with a
controller on a shared simulated clock (``firmware_sim.lockstep``).

Behaviour:
- valve commands are applied only while ``Enable`` = 1 and the state is ACTIVE; otherwise the valves are at null;
- no valid VALVE_CMD for ``command_timeout`` s → valves to null by themselves, FaultCmdTimeout, state SAFE_STOP;
  ``invalid_limit`` consecutive rejected VALVE_CMD → null, FaultCmdInvalid, SAFE_STOP; both clear on the next
  valid command (the controller decides when to re-enable by sending Enable = 1 again);
- displacement and pressure frames at ``rate`` Hz with Gaussian noise, optional quantisation and latency;
  FW_STATUS every 10 ms (its DBC cycle time), with Booting during the first 0.5 s after a (re)start and the
  rejected-command counts by kind, modulo 256.
"""

from __future__ import annotations

import heapq
import math
from collections import deque
from dataclasses import dataclass, field

import can
import numpy as np

from firmware_sim.faults import Fault, FaultSchedule
from firmware_sim.plant import DEFAULT_PLANT, Plant, PlantConfig, PlantState
from firmware_sim.truth import TruthRecorder
from hil.codec import (
    CODEC,
    FIRMWARE,
    CapPressures,
    FirmwareState,
    FirmwareStatus,
    FrameReceiver,
    HduDisplacement,
    Rejection,
    RodPressures,
    RollingCounter,
    ValveCommand,
)

BOOT_TIME = 0.5  # s with Booting = 1 after a (re)start (DBC comment of FW_STATUS.Booting)
TRUTH_PERIOD = 1e-3  # s, default: the rig never integrates longer than this between truth samples
# Feedback samples the firmware holds for sending by default (a CAN controller's transmit FIFO with the firmware's
# ring in front of it): a loop that stalls for fewer periods sends every slot's sample afterwards, in a burst, each
# with the next counter value; a longer stall loses the oldest, and the counter then says fewer periods than passed
# (a slip). FirmwareConfig.tx_fifo = 1 sends only the newest after a stall.
TX_FIFO_SAMPLES = 16
# The relief limit of a rig whose FirmwareConfig names none: this far above its own leg's supply pressure (11 MPa
# on the nominal 10 MPa leg), so that a rig with another pump setting is a valid rig and still reports over-pressure
RELIEF_OVER_SUPPLY = 1.1


@dataclass(frozen=True)
class FirmwareConfig:
    """How the simulated electronics behave. Defaults: a healthy rig at 1 kHz."""

    rate: float = 1000.0  # Hz, displacement and pressure frames
    command_timeout: float = 0.005  # s without a valid VALVE_CMD before the valves go to null (5 periods at 1 kHz)
    invalid_limit: int = 10  # consecutive rejected VALVE_CMD frames before FaultCmdInvalid
    noise_x: float = 2e-6  # m, standard deviation of the displacement sensor noise
    noise_p: float = 2e4  # Pa, standard deviation of the pressure sensor noise
    resolution_x: float = 0.0  # m, sensor quantisation step before the frame's own 1.25 µm (0: frame only)
    resolution_p: float = 0.0  # Pa, likewise before the frame's 250 Pa
    latency: float = 0.0  # s from sampling to the frame appearing on the bus
    # Pa, above it FaultOverPressure is raised (nothing is relieved); None: RELIEF_OVER_SUPPLY × the rig's p_s
    relief_pressure: float | None = None
    truth_period: float = TRUTH_PERIOD  # s between ground-truth samples (longer: cheaper, coarser energies)
    tx_fifo: int = TX_FIFO_SAMPLES  # feedback samples waiting to be sent, at most (the oldest go first when full)
    seed: int = 0

    def __post_init__(self) -> None:
        if not 5.0 <= self.rate <= 5000.0:
            raise ValueError(f"firmware frame rate must be within 5..5000 Hz, got {self.rate!r}")
        if not self.command_timeout > 0.0:
            raise ValueError(f"command timeout must be > 0 s, got {self.command_timeout!r}")
        if not 0.0 < self.truth_period <= 0.1:
            raise ValueError(f"truth period must be in (0, 0.1] s, got {self.truth_period!r}")
        if self.latency < 0.0 or self.noise_x < 0.0 or self.noise_p < 0.0:
            raise ValueError("latency and sensor noise must be >= 0")
        if self.tx_fifo < 1:
            raise ValueError(f"transmit FIFO must hold at least one sample, got {self.tx_fifo!r}")
        if self.relief_pressure is not None and not self.relief_pressure > 0.0:
            raise ValueError(f"relief pressure must be > 0 Pa, got {self.relief_pressure!r}")


@dataclass
class _Outgoing:
    """Frames waiting for their release time (latency, delay faults), ordered by (time, sequence)."""

    heap: list[tuple[float, int, can.Message]] = field(default_factory=list)
    sequence: int = 0

    def push(self, t: float, msg: can.Message) -> None:
        heapq.heappush(self.heap, (t, self.sequence, msg))
        self.sequence += 1

    def pop_due(self, t: float) -> list[can.Message]:
        out = []
        while self.heap and self.heap[0][0] <= t + 1e-12:
            release, _, msg = heapq.heappop(self.heap)
            msg.timestamp = release
            out.append(msg)
        return out


class Rig:
    """Plant + firmware. Times are seconds on the rig's clock, starting at 0."""

    def __init__(
        self,
        theta0: np.ndarray,
        config: FirmwareConfig = FirmwareConfig(),
        plant_config: PlantConfig = DEFAULT_PLANT,
        faults: FaultSchedule | None = None,
    ) -> None:
        self.config = config
        self.plant = Plant(theta0, plant_config)
        self.faults = faults or FaultSchedule()
        self.rng = np.random.default_rng(config.seed)
        self.truth = TruthRecorder(plant_config.leg, detached=plant_config.detached)
        relief = config.relief_pressure
        self.relief_pressure = RELIEF_OVER_SUPPLY * plant_config.leg.hdu.p_s if relief is None else relief
        self.truth.record(self.plant.state(), np.zeros(3))
        self.frame_period = 1.0 / config.rate
        self._status_period = CODEC.layout(FirmwareStatus).cycle_time
        self._out = _Outgoing()
        self._stuck: dict[tuple[int, str], float] = {}
        self.applied = np.zeros(3)  # V, what the valves get now
        self.resets = 0
        self._boot(0.0)

    # -- lifecycle ---------------------------------------------------------------------------------------------
    def _boot(self, t: float) -> None:
        """(Re)start of the electronics: fresh counters and receiver, valves at null, Booting for 0.5 s."""
        self.boot_time = t
        self.receiver = FrameReceiver(CODEC, FIRMWARE)
        self._counters = {
            kind: RollingCounter(CODEC.layout(kind).counter_modulus)
            for kind in (HduDisplacement, CapPressures, RodPressures, FirmwareStatus)
        }
        self.command = np.zeros(3)
        self.enabled = False
        self.last_command_time: float | None = None
        self.consecutive_rejected = 0
        self.fault_cmd_timeout = False
        self.fault_cmd_invalid = False
        self.timed_out_at: float | None = None  # rig time of the last command timeout
        self._next_feedback = t  # the sensor timer's next sampling slot: boot time + slot index · frame period
        self._slot = 0
        # samples taken at their slots and not yet sent, oldest first
        self._sampled: deque[tuple[PlantState, float]] = deque(maxlen=self.config.tx_fifo)
        self._next_status = t
        self._set_valves(t)

    @property
    def t(self) -> float:
        return self.plant.t

    @property
    def state(self) -> FirmwareState:
        if self.fault_cmd_timeout or self.fault_cmd_invalid:
            return FirmwareState.SAFE_STOP
        return FirmwareState.ACTIVE if self.enabled else FirmwareState.IDLE

    @property
    def valves_active(self) -> bool:
        return self.state == FirmwareState.ACTIVE

    def _set_valves(self, t: float) -> None:
        u = self.command if self.valves_active else np.zeros(3)
        for fault in self.faults.active(t, "valve_saturation"):
            u = np.clip(u, -fault["limit_V"], fault["limit_V"])
        self.applied = np.array(u, dtype=float)
        self.plant.set_command(self.applied)

    # -- time --------------------------------------------------------------------------------------------------
    def step_until(self, t: float) -> None:
        """Integrate to t, in pieces no longer than the truth period, nulling the valves exactly at a timeout."""
        while self.t < t - 1e-12:
            for _ in self.faults.fire(self.t, "counter_restart"):
                self.resets += 1
                self._boot(self.t)
            self._sample_due()
            # pieces end at the next feedback slot too: the middle of its plant step, so that whole-step integration
            # lands on that step whatever the rounding of the slot's time
            slot = (self._slot_steps() + 0.5) * self.plant.config.step
            target = min(t, self.t + self.config.truth_period, slot)
            deadline = self._timeout_deadline()
            if deadline is not None and self.t < deadline < target:
                target = deadline
            self._set_valves(self.t)  # scheduled valve faults take effect at the piece boundaries
            before = self.plant.steps
            self.plant.advance_to(target)
            if self.plant.steps == before:  # less than one plant step left: the remainder waits for the next call
                break
            deadline = self._timeout_deadline()
            if deadline is not None and self.t >= deadline - 1e-12 and not self.fault_cmd_timeout:
                self.fault_cmd_timeout = True
                self.timed_out_at = self.t
                self._set_valves(self.t)
            self.truth.record(self.plant.state(), self.applied)
            self._sample_due()

    def _sample_due(self) -> None:
        """The sensor timer: sample the plant at each feedback slot it reaches (to within a plant step), whether or
        not the loop sending the frames keeps up, so a frame's values are those of its slot. Samples wait in the
        transmit FIFO until the loop sends them (a stall of the loop is a burst of old samples afterwards, as from a
        firmware whose sensor timer runs on while its CAN transmit waits); the counter counts frames sent (the DBC's
        rule), so only a stall longer than the FIFO makes the counter say fewer periods than passed (a slip)."""
        if self.plant.steps < self._slot_steps():
            return
        self._sampled.append((self.plant.state(), self._next_feedback))
        self._slot += 1
        self._next_feedback = self.boot_time + self._slot * self.frame_period

    def _slot_steps(self) -> int:
        """The plant step the next feedback slot falls on (the nearest)."""
        return round(self._next_feedback / self.plant.config.step)

    def _timeout_deadline(self) -> float | None:
        """When the valves go to null unless a valid command comes first: rounded up to the plant's step grid, so
        the null takes effect at most one plant step (20 µs) after the exact timeout and always at a step."""
        if not self.enabled or self.fault_cmd_timeout:
            return None
        since = self.last_command_time if self.last_command_time is not None else self.boot_time
        step = self.plant.config.step
        return math.ceil((since + self.config.command_timeout) / step - 1e-9) * step

    # -- frames in ---------------------------------------------------------------------------------------------
    def handle_frame(self, msg: can.Message, t: float | None = None) -> ValveCommand | Rejection | object:
        """Validate and act on one received frame (t: receive time on the rig's clock; default its current time)."""
        t = self.t if t is None else t
        if self.faults.any_active(t, "bus_silence"):
            return None
        result = self.receiver.receive(
            msg.arbitration_id,
            bytes(msg.data),
            t,
            is_extended_id=msg.is_extended_id,
            is_remote_frame=msg.is_remote_frame,
            is_error_frame=msg.is_error_frame,
        )
        if isinstance(result, ValveCommand):
            self.consecutive_rejected = 0
            self.fault_cmd_invalid = False
            self.fault_cmd_timeout = False
            self.last_command_time = t
            self.enabled = result.enable
            self.command = np.asarray(result.u, dtype=float)
            self._set_valves(t)
        elif isinstance(result, Rejection) and msg.arbitration_id == CODEC.layout(ValveCommand).frame_id:
            self.consecutive_rejected += 1
            if self.consecutive_rejected >= self.config.invalid_limit and not self.fault_cmd_invalid:
                self.fault_cmd_invalid = True
                self._set_valves(t)
        return result

    # -- frames out --------------------------------------------------------------------------------------------
    def frames_due(self, t: float) -> list[can.Message]:
        """The feedback samples taken at their slots by :meth:`step_until` and not yet sent, oldest first, and the
        status due by t (the plant must have been stepped to t)."""
        self._sample_due()  # a slot at the current time (the boot's first)
        while self._sampled:
            self._queue_feedback(*self._sampled.popleft())
        if t >= self._next_status - 1e-12:
            self._queue(self._status_frame(t), t)
            self._next_status = _next_tick(self._next_status, t, self._status_period)
        return self._out.pop_due(t)

    def _queue(self, encoded: tuple[int, bytes], t: float) -> None:
        if not self.faults.faults:
            self._out.push(
                t + self.config.latency, can.Message(arbitration_id=encoded[0], data=encoded[1], is_extended_id=False)
            )
            return
        if self.faults.any_active(t, "bus_silence"):
            return
        if any(self.rng.random() < f["rate"] for f in self.faults.active(t, "drop")):
            return
        can_id, data = encoded
        data = bytearray(data)
        for f in self.faults.active(t, "corrupt_checksum"):
            if self.rng.random() < f["rate"]:
                data[0] ^= 0x5A
        for f in self.faults.active(t, "bit_flip"):
            if self.rng.random() < f["rate"]:
                bit = int(self.rng.integers(8, 64))
                data[bit // 8] ^= 1 << (bit % 8)
        release = t + self.config.latency
        for f in self.faults.active(t, "delay"):
            release += f["delay_s"] + f["jitter_s"] * float(self.rng.random())
        for f in self.faults.active(t, "hold"):
            phase = (t - f.at_s) % f["every_s"]
            if phase >= f["every_s"] - f["hold_s"] - 1e-12:
                release = max(release, t - phase + f["every_s"])
        self._out.push(release, can.Message(arbitration_id=can_id, data=bytes(data), is_extended_id=False))

    def _measure(self, t: float, signal: str, true: np.ndarray, noise: float, resolution: float) -> np.ndarray:
        """Sensor readings of the three HDUs: noise, quantisation, then the sensor faults active at t."""
        value = true + noise * self.rng.standard_normal(3) if noise > 0.0 else true.copy()
        if resolution > 0.0:
            value = np.round(value / resolution) * resolution
        if not self.faults.faults:
            return value
        for f in self.faults.active(t, "sensor_spike"):
            if f["signal"] == signal and self.rng.random() < f["rate"]:
                value[f["hdu"] - 1] += f["magnitude"]
        stuck = {f["hdu"] - 1 for f in self.faults.active(t, "stuck_sensor") if f["signal"] == signal}
        for i in range(3):
            if i in stuck:
                value[i] = self._stuck.setdefault((i, signal), float(value[i]))
            else:
                self._stuck.pop((i, signal), None)
        return value

    def _queue_feedback(self, s: PlantState, t: float) -> None:
        c = self.config
        dx = np.clip(self._measure(t, "displacement", s.x, c.noise_x, c.resolution_x), *_X_RANGE)
        p1 = self._measure(t, "p1", s.p1, c.noise_p, c.resolution_p)
        p2 = self._measure(t, "p2", s.p2, c.noise_p, c.resolution_p)
        for f in self.faults.active(t, "pressure_sensor_failure"):
            (p1 if f["chamber"] == 1 else p2)[f["hdu"] - 1] = 0.0  # an open-circuit transducer reads 0
        p1 = np.clip(p1, *_P_RANGE)
        p2 = np.clip(p2, *_P_RANGE)
        fault = (False, False, False)
        n = self._counters
        dx_t = (float(dx[0]), float(dx[1]), float(dx[2]))
        self._queue(CODEC.encode(HduDisplacement(dx_t, fault, self.valves_active, n[HduDisplacement].next())), t)
        self._queue(CODEC.encode(CapPressures((float(p1[0]), float(p1[1]), float(p1[2])), n[CapPressures].next())), t)
        self._queue(CODEC.encode(RodPressures((float(p2[0]), float(p2[1]), float(p2[2])), n[RodPressures].next())), t)

    def _status_frame(self, t: float) -> tuple[int, bytes]:
        r = self.receiver.counters
        s = self.plant.state()
        return CODEC.encode(
            FirmwareStatus(
                state=self.state,
                booting=t - self.boot_time < BOOT_TIME,
                fault_cmd_timeout=self.fault_cmd_timeout,
                fault_cmd_invalid=self.fault_cmd_invalid,
                fault_sensor=self.faults.any_active(t, "pressure_sensor_failure"),
                fault_over_pressure=bool(max(s.p1.max(), s.p2.max()) > self.relief_pressure),
                rejected_unknown_id=r.unknown_id % 256,
                rejected_length=r.wrong_length % 256,
                rejected_checksum=r.bad_checksum % 256,
                rejected_repeat=r.repeated_counter % 256,
                rejected_range=r.out_of_range % 256,
                counter=self._counters[FirmwareStatus].next(),
            )
        )

    def truth_summary(self) -> dict[str, object]:
        return {**self.truth.summary(), "firmware": self.counters()}

    def counters(self) -> dict[str, object]:
        return {"receiver": self.receiver.counters.as_dict(), "resets": self.resets, "state": self.state.name}


def _next_tick(scheduled: float, t: float, period: float) -> float:
    """The first tick after t on the grid scheduled + k·period (after a stall: skip ahead, do not burst)."""
    return scheduled + period * max(1, math.floor((t - scheduled) / period + 1e-9) + 1)


def _signal_range(frame_type: type, signal: str) -> tuple[float, float]:
    sig = CODEC.layout(frame_type)
    for s in getattr(sig, "signals", ()):
        if getattr(s, "name", None) == signal:
            return float(s.minimum), float(s.maximum)
    raise KeyError(f"{signal} not in {frame_type.__name__}")


_X_RANGE = _signal_range(HduDisplacement, "Displacement1")
_P_RANGE = _signal_range(CapPressures, "PressureCap1")


def describe(fault: Fault) -> str:
    until = "end" if math.isinf(fault.until_s) else f"{fault.until_s:g} s"
    return f"{fault.kind} {dict(fault.params)} from {fault.at_s:g} s to {until}"
