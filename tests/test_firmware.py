"""The simulated HDU electronics (firmware_sim.firmware) on a real python-can virtual bus, in lockstep."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import can
import numpy as np
import pytest

from firmware_sim.faults import FaultSchedule, make_fault
from firmware_sim.firmware import TX_FIFO_SAMPLES, FirmwareConfig, Rig
from firmware_sim.lockstep import LockstepRig
from firmware_sim.main import HOME
from hil.codec import (
    CODEC,
    CONTROLLER,
    CapPressures,
    FirmwareState,
    FirmwareStatus,
    FrameReceiver,
    HduDisplacement,
    RodPressures,
    RollingCounter,
    ValveCommand,
)
from hil.leg.drive import joint_angle

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

PERIOD = 1e-3
CMD_ID = CODEC.layout(ValveCommand).frame_id


@dataclass
class Controller:
    """A minimal controller on the other end of the bus: P law on the received displacements."""

    bus: can.BusABC
    rx: FrameReceiver = field(default_factory=lambda: FrameReceiver(CODEC, CONTROLLER))
    tx: RollingCounter = field(default_factory=lambda: RollingCounter(CODEC.layout(ValveCommand).counter_modulus))
    x: np.ndarray | None = None
    status: FirmwareStatus | None = None
    frames: list[object] = field(default_factory=list)

    def read(self, t: float) -> None:
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            frame = self.rx.receive(msg.arbitration_id, bytes(msg.data), min(msg.timestamp, t))
            self.frames.append(frame)
            if isinstance(frame, HduDisplacement):
                self.x = np.array(frame.dx)
            elif isinstance(frame, FirmwareStatus):
                self.status = frame

    def send(self, u: np.ndarray, enable: bool = True) -> None:
        can_id, data = CODEC.encode(ValveCommand(tuple(float(v) for v in u), enable, self.tx.next()))
        self.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    def send_raw(self, data: bytes, can_id: int = CMD_ID) -> None:
        self.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))


@pytest.fixture
def buses(request: pytest.FixtureRequest) -> Iterator[tuple[can.BusABC, can.BusABC]]:
    channel = f"fw-{request.node.name}"
    # lockstep: frames keep the rig's release time (its clock), as the receiver's counter rules need real spacing
    rig_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    ctl_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    yield rig_bus, ctl_bus
    rig_bus.shutdown()
    ctl_bus.shutdown()


def _rig(faults: list[dict] | None = None, **config: object) -> Rig:
    schedule = FaultSchedule([make_fault(f) for f in faults or []])
    return Rig(joint_angle(HOME), FirmwareConfig(**config), faults=schedule)  # type: ignore[arg-type]


def _closed_loop(rig: Rig, bus: can.BusABC, ctl: Controller, target: np.ndarray, n: int, kp: float = 400.0) -> None:
    stepper = LockstepRig(rig, bus)
    for k in range(1, n + 1):
        t = k * PERIOD
        stepper.advance(t)
        ctl.read(t)
        if ctl.x is not None:
            ctl.send(np.clip(kp * (target - ctl.x), -10.0, 10.0))


def test_closed_loop_in_lockstep_is_deterministic() -> None:
    target = np.array([0.040, 0.030, 0.038])
    runs = []
    for run in range(2):
        rig_bus = can.Bus(interface="virtual", channel=f"fw-determinism-{run}")
        ctl_bus = can.Bus(interface="virtual", channel=f"fw-determinism-{run}")
        try:
            rig, ctl = _rig(seed=7), Controller(ctl_bus)
            _closed_loop(rig, rig_bus, ctl, target, 400)
        finally:
            rig_bus.shutdown()
            ctl_bus.shutdown()
        runs.append((rig.plant.y.copy(), ctl.x.copy()))
        assert ctl.rx.counters.rejected == 0 and ctl.rx.counters.lost_frames == 0
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_allclose(runs[0][1], target, atol=3e-4)  # tracked through the real bus and codec
    assert rig.valves_active and ctl.status is not None and ctl.status.state == FirmwareState.ACTIVE


def test_feedback_carries_noise_and_quantisation(buses: tuple[can.BusABC, can.BusABC]) -> None:
    rig_bus, ctl_bus = buses
    rig, ctl = _rig(noise_x=0.0, noise_p=0.0, resolution_x=1e-4), Controller(ctl_bus)
    stepper = LockstepRig(rig, rig_bus)
    stepper.advance(PERIOD)
    ctl.read(PERIOD)
    true = rig.plant.state()
    assert np.all(np.abs(np.array(ctl.x) - true.x) <= 5e-5 + 1e-9)  # 0.1 mm quantisation
    p1 = [f for f in ctl.frames if isinstance(f, CapPressures)][-1].p1  # the sample at PERIOD (the boot's came first)
    np.testing.assert_allclose(p1, true.p1, atol=125.0 + 1e-6)  # the frame's own 250 Pa resolution
    noisy, ctl2 = _rig(noise_x=1e-4, seed=3), Controller(ctl_bus)
    LockstepRig(noisy, rig_bus).advance(PERIOD)
    ctl2.read(PERIOD)
    assert np.max(np.abs(np.array(ctl2.x) - true.x)) > 1e-5


def test_a_stalled_loop_sends_every_slot_afterwards_with_consecutive_counters() -> None:
    """The sensor timer runs on while the loop that sends is stalled: afterwards every slot's sample goes out, oldest
    first, each with the next counter, so the receiver's clock sees a burst of old samples (as from a relay's hold),
    not a slip; a stall longer than the transmit FIFO loses the oldest samples."""
    def displacements(rig: Rig, t: float) -> list[tuple[int, tuple[float, ...]]]:
        rx = [CODEC.decode(m.arbitration_id, bytes(m.data)) for m in rig.frames_due(t)]
        return [(f.counter, f.dx) for f in rx if isinstance(f, HduDisplacement)]

    rig = _rig(noise_x=0.0, resolution_x=0.0)
    rig.step_until(0.0)
    first = displacements(rig, 0.0)
    rig.step_until(5 * PERIOD + 1e-9)  # the loop stalls for five periods: five samples wait
    newest = rig.plant.state()  # the plant at the 5 ms slot
    burst = displacements(rig, 5 * PERIOD + 1e-9)
    assert len(first) == 1 and len(burst) == 5
    modulus = CODEC.layout(HduDisplacement).counter_modulus
    assert [c for c, _ in burst] == [(first[0][0] + k) % modulus for k in range(1, 6)]
    quantum = next(s.lsb for s in CODEC.layout(HduDisplacement).signals if s.name == "Displacement1")  # the DBC's
    assert burst[-1][1] == pytest.approx(tuple(newest.x), abs=0.5 * quantum + 1e-12)
    long_stall = 5 * PERIOD + (TX_FIFO_SAMPLES + 4) * PERIOD + 1e-9
    rig.step_until(long_stall)
    assert len(displacements(rig, long_stall)) == TX_FIFO_SAMPLES  # the 4 oldest are lost
    # a one-sample FIFO (the in-process demo's rig, hil.service.closed_loop) sends the newest only
    newest_only = _rig(noise_x=0.0, resolution_x=0.0, tx_fifo=1)
    newest_only.step_until(5 * PERIOD + 1e-9)
    assert len(displacements(newest_only, 5 * PERIOD + 1e-9)) == 1
    with pytest.raises(ValueError, match="at least one sample"):
        FirmwareConfig(tx_fifo=0)


def test_frame_rate_is_configurable_down_to_5_hz(buses: tuple[can.BusABC, can.BusABC]) -> None:
    rig_bus, ctl_bus = buses
    rig, ctl = _rig(rate=5.0), Controller(ctl_bus)
    stepper = LockstepRig(rig, rig_bus)
    for k in range(1, 1001):
        stepper.advance(k * PERIOD)
    ctl.read(1.0)
    assert sum(isinstance(f, HduDisplacement) for f in ctl.frames) == 6  # t = 0, 0.2, ..., 1.0
    assert sum(isinstance(f, FirmwareStatus) for f in ctl.frames) == 101  # every 10 ms, its DBC cycle time
    with pytest.raises(ValueError, match=r"5\.\.5000 Hz"):
        FirmwareConfig(rate=1.0)


def test_command_timeout_nulls_the_valves_within_the_timeout(buses: tuple[can.BusABC, can.BusABC]) -> None:
    rig_bus, ctl_bus = buses
    rig, ctl = _rig(command_timeout=0.004), Controller(ctl_bus)
    stepper = LockstepRig(rig, rig_bus)
    for k in range(1, 51):
        stepper.advance(k * PERIOD)
        ctl.send(np.array([2.0, -2.0, 1.0]))
    stepper.advance(51 * PERIOD)  # handles the last command at t = 50 ms
    last = rig.last_command_time
    assert last == pytest.approx(0.050) and np.any(rig.applied != 0.0)
    timed_out_at = None
    for k in range(52, 80):
        stepper.advance(k * PERIOD)
        if timed_out_at is None and not np.any(rig.applied):
            timed_out_at = rig.t
    assert timed_out_at is not None and timed_out_at - last <= 0.004 + 1e-9
    assert rig.fault_cmd_timeout and rig.state == FirmwareState.SAFE_STOP
    ctl.read(rig.t)
    assert ctl.status is not None and ctl.status.fault_cmd_timeout and ctl.status.state == FirmwareState.SAFE_STOP
    # a valid command clears the flag
    ctl.send(np.array([1.0, 1.0, 1.0]))
    stepper.advance(81 * PERIOD)
    assert not rig.fault_cmd_timeout and rig.valves_active


def test_disabled_commands_hold_null(buses: tuple[can.BusABC, can.BusABC]) -> None:
    rig_bus, ctl_bus = buses
    rig, ctl = _rig(), Controller(ctl_bus)
    stepper = LockstepRig(rig, rig_bus)
    for k in range(1, 20):
        ctl.send(np.array([5.0, 5.0, 5.0]), enable=False)
        stepper.advance(k * PERIOD)
    assert not np.any(rig.applied) and rig.state == FirmwareState.IDLE and not rig.fault_cmd_timeout


def test_bad_command_frames_are_rejected_and_counted(buses: tuple[can.BusABC, can.BusABC]) -> None:
    rig_bus, ctl_bus = buses
    rig, ctl = _rig(invalid_limit=4), Controller(ctl_bus)
    stepper = LockstepRig(rig, rig_bus)
    ctl.send(np.array([1.0, 0.0, 0.0]))
    stepper.advance(PERIOD)
    good = CODEC.encode(ValveCommand((1.0, 0.0, 0.0), True, 1)).data
    ctl.send_raw(good)  # accepted (counter 1)
    ctl.send_raw(good)  # stale repeat
    ctl.send_raw(bytes([good[0] ^ 0xFF]) + good[1:])  # checksum
    ctl.send_raw(good[:7])  # wrong length
    ctl.send_raw(good, can_id=0x123)  # unknown id
    stepper.advance(2 * PERIOD)
    assert rig.valves_active  # 3 consecutive rejected command frames < limit 4
    for _ in range(4):
        ctl.send_raw(bytes([good[0] ^ 0x01]) + good[1:])
    stepper.advance(3 * PERIOD)
    assert rig.fault_cmd_invalid and not np.any(rig.applied)
    for k in range(4, 12):
        stepper.advance(k * PERIOD)
    ctl.read(rig.t)
    s = ctl.status
    assert s is not None and s.fault_cmd_invalid and s.state == FirmwareState.SAFE_STOP
    assert (s.rejected_repeat, s.rejected_checksum, s.rejected_length, s.rejected_unknown_id) == (1, 5, 1, 1)


def test_drop_and_bus_silence_faults(buses: tuple[can.BusABC, can.BusABC]) -> None:
    rig_bus, ctl_bus = buses
    rig = _rig([{"kind": "drop", "at_s": 0.0, "until_s": 0.1, "params": {"rate": 0.5}}], seed=1)
    ctl = Controller(ctl_bus)
    stepper = LockstepRig(rig, rig_bus)
    for k in range(0, 100):
        stepper.advance(k * PERIOD)
    ctl.read(0.1)
    n = sum(isinstance(f, HduDisplacement) for f in ctl.frames)
    assert 30 < n < 70 and ctl.rx.counters.lost_frames > 0
    silent = _rig([{"kind": "bus_silence", "at_s": 0.0, "until_s": 0.05}])
    ctl2 = Controller(ctl_bus)
    stepper = LockstepRig(silent, rig_bus)
    for k in range(0, 60):
        ctl2.send(np.ones(3))
        stepper.advance(k * PERIOD)
    ctl2.read(0.06)
    # nothing was received during the silence: the first command handled is one sent after it
    assert silent.last_command_time is not None and silent.last_command_time >= 0.05
    assert sum(isinstance(f, HduDisplacement) for f in ctl2.frames) == 10  # only after 50 ms


def test_corruption_faults_are_caught_by_the_controller_receiver(buses: tuple[can.BusABC, can.BusABC]) -> None:
    rig_bus, ctl_bus = buses
    rig = _rig([{"kind": "corrupt_checksum", "until_s": 0.02}, {"kind": "bit_flip", "at_s": 0.02, "until_s": 0.04}])
    ctl = Controller(ctl_bus)
    stepper = LockstepRig(rig, rig_bus)
    for k in range(0, 40):
        stepper.advance(k * PERIOD)
    ctl.read(0.04)
    assert ctl.rx.counters.accepted == 0
    assert ctl.rx.counters.bad_checksum >= 100  # a flipped bit always breaks a CRC-8 (Hamming distance ≥ 2)


def test_sensor_faults(buses: tuple[can.BusABC, can.BusABC]) -> None:
    rig_bus, ctl_bus = buses
    faults = [
        {"kind": "stuck_sensor", "at_s": 0.01, "params": {"hdu": 1}},
        {"kind": "pressure_sensor_failure", "at_s": 0.01, "params": {"hdu": 2, "chamber": 2}},
        {"kind": "sensor_spike", "at_s": 0.01, "params": {"hdu": 3, "magnitude": 0.01, "rate": 1.0}},
    ]
    rig, ctl = _rig(faults), Controller(ctl_bus)
    stepper = LockstepRig(rig, rig_bus)
    hip = []
    for k in range(0, 60):
        stepper.advance(k * PERIOD)
        ctl.read(k * PERIOD)
        ctl.send(np.array([5.0, 0.0, 0.0]))
        hip.append(ctl.x[0])
    true = rig.plant.state()
    assert true.x[0] - hip[11] > 1e-3 and len(set(hip[11:])) == 1  # moved, but the sensor did not
    assert ctl.x[2] - true.x[2] == pytest.approx(0.01, abs=2e-5)
    rod = [f for f in ctl.frames if isinstance(f, RodPressures)][-1]
    assert rod.p2[1] == 0.0 and ctl.status.fault_sensor


def test_counter_restart_is_a_firmware_reset(buses: tuple[can.BusABC, can.BusABC]) -> None:
    rig_bus, ctl_bus = buses
    rig, ctl = _rig([{"kind": "counter_restart", "at_s": 0.8}]), Controller(ctl_bus)
    stepper = LockstepRig(rig, rig_bus)
    for k in range(0, 900):
        stepper.advance(k * PERIOD)
        ctl.read(k * PERIOD)
        ctl.send(np.zeros(3))
    assert rig.resets == 1 and ctl.rx.counters.sender_restarts == 1
    assert ctl.status is not None and ctl.status.booting


def test_valve_saturation_and_delay_faults(buses: tuple[can.BusABC, can.BusABC]) -> None:
    rig_bus, ctl_bus = buses
    rig = _rig(
        [{"kind": "valve_saturation", "params": {"limit_V": 2.0}}, {"kind": "delay", "params": {"delay_s": 0.003}}]
    )
    ctl = Controller(ctl_bus)
    stepper = LockstepRig(rig, rig_bus)
    ctl.send(np.array([9.0, -9.0, 1.0]))
    sent = stepper.advance(0.0)
    assert sent == []  # held back by the delay
    np.testing.assert_allclose(rig.applied, [2.0, -2.0, 1.0])
    stepper.advance(0.002)
    assert stepper.advance(0.003)  # released 3 ms late
