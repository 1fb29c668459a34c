"""FrameReceiver: each rejection kind counted separately, counter rules (wrap, skips, resync, restart), fuzzing."""

from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.codec import (
    CODEC,
    CONTROLLER,
    FIRMWARE,
    ControllerHeartbeat,
    ControllerState,
    FirmwareState,
    FirmwareStatus,
    FrameReceiver,
    HduDisplacement,
    Rejection,
    RejectKind,
    RollingCounter,
    ValveCommand,
)
from hil.codec.crc import frame_crc

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

DT = 0.001
DISPLACEMENT = HduDisplacement(dx=(0.0, 0.035, 0.07), sensor_fault=(False, False, False), valves_active=True, counter=0)
STATUS = FirmwareStatus(
    state=FirmwareState.ACTIVE, booting=False, fault_cmd_timeout=False, fault_cmd_invalid=False, fault_sensor=False,
    fault_over_pressure=False, rejected_unknown_id=0, rejected_length=0, rejected_checksum=0, rejected_repeat=0,
    rejected_range=0, counter=0,
)  # fmt: skip


def displacement(counter: int) -> tuple[int, bytes]:
    return CODEC.encode(replace(DISPLACEMENT, counter=counter))


def only_counter(rx: FrameReceiver, name: str) -> None:
    """Every rejection counter is 0 except `name` (which must be 1)."""
    counts = rx.counters.as_dict()
    for kind in RejectKind:
        assert counts[kind.value] == (1 if kind.value == name else 0), kind


def test_accepts_and_decodes() -> None:
    rx = FrameReceiver(CODEC, CONTROLLER)
    frame = rx.receive(*displacement(0), 1.0)
    assert frame == DISPLACEMENT
    assert rx.counters.accepted == 1 and rx.counters.rejected == 0
    assert rx.last_accepted(HduDisplacement) == 1.0
    assert rx.last_accepted(FirmwareStatus) is None


def test_wrong_length() -> None:
    rx = FrameReceiver(CODEC, CONTROLLER)
    frame_id, data = displacement(0)
    result = rx.receive(frame_id, data[:7], 0.0)
    assert isinstance(result, Rejection) and result.kind is RejectKind.WRONG_LENGTH
    assert isinstance(rx.receive(frame_id, data + b"\x00", 0.0), Rejection)
    assert rx.counters.wrong_length == 2 and rx.counters.accepted == 0


def test_wrong_checksum_every_single_bit_flip() -> None:
    rx = FrameReceiver(CODEC, CONTROLLER)
    frame_id, data = displacement(0)
    for bit in range(64):
        corrupted = (int.from_bytes(data, "little") ^ (1 << bit)).to_bytes(8, "little")
        result = rx.receive(frame_id, corrupted, 0.0)
        assert isinstance(result, Rejection) and result.kind is RejectKind.BAD_CHECKSUM, bit
    assert rx.counters.bad_checksum == 64 and rx.counters.accepted == 0


def test_payload_under_another_id_fails_the_checksum() -> None:
    # Cap and rod pressure frames have the same layout; the id in the CRC tells them apart.
    rx = FrameReceiver(CODEC, CONTROLLER)
    cap_id = CODEC.database.get_message_by_name("HDU_PRESSURE_CAP").frame_id
    rod_id = CODEC.database.get_message_by_name("HDU_PRESSURE_ROD").frame_id
    data = CODEC.encode_signals(cap_id, {"Counter": 0, "PressureCap1": 1e6, "PressureCap2": 2e6, "PressureCap3": 3e6})
    assert isinstance(rx.receive(rod_id, data, 0.0), Rejection)
    only_counter(rx, "bad_checksum")


def test_repeated_counter_is_rejected() -> None:
    rx = FrameReceiver(CODEC, CONTROLLER)
    rx.receive(*displacement(5), 0.0)
    result = rx.receive(*displacement(5), DT)
    assert isinstance(result, Rejection) and result.kind is RejectKind.REPEATED_COUNTER
    only_counter(rx, "repeated_counter")
    assert rx.last_accepted(HduDisplacement) == 0.0


def test_out_of_range_value_is_rejected() -> None:
    rx = FrameReceiver(CODEC, CONTROLLER)
    frame_id, data = displacement(0)
    layout = CODEC.layouts[frame_id]
    s = layout.signal("Displacement2")
    raw = int.from_bytes(data, "little") | (0xFFFF << s.start)  # raw 65535: 0.0769 m > 0.075 m
    bad = bytearray(raw.to_bytes(8, "little"))
    bad[0] = frame_crc(frame_id, bad)
    result = rx.receive(frame_id, bytes(bad), 0.0)
    assert isinstance(result, Rejection) and result.kind is RejectKind.OUT_OF_RANGE and "Displacement2" in result.detail
    only_counter(rx, "out_of_range")


def test_unknown_and_not_addressed_and_non_data_frames() -> None:
    rx = FrameReceiver(CODEC, CONTROLLER)
    frame_id, data = displacement(0)
    assert rx.receive(0x7FF, data, 0.0).kind is RejectKind.UNKNOWN_ID  # type: ignore[union-attr]
    assert rx.receive(frame_id, data, 0.0, is_extended_id=True).kind is RejectKind.UNKNOWN_ID  # type: ignore[union-attr]
    own = CODEC.encode(ValveCommand(u=(0.0, 0.0, 0.0), enable=False, counter=0))  # sent by the controller itself
    assert rx.receive(*own, 0.0).kind is RejectKind.UNKNOWN_ID  # type: ignore[union-attr]
    assert rx.counters.unknown_id == 3
    assert rx.receive(frame_id, b"", 0.0, is_remote_frame=True).kind is RejectKind.NOT_DATA_FRAME  # type: ignore[union-attr]
    assert rx.receive(0, b"", 0.0, is_error_frame=True).kind is RejectKind.NOT_DATA_FRAME  # type: ignore[union-attr]
    assert rx.counters.not_data_frame == 2 and rx.counters.accepted == 0


def test_counter_wraps_around_without_loss() -> None:
    rx = FrameReceiver(CODEC, CONTROLLER)
    tx = RollingCounter(CODEC.layout(HduDisplacement).counter_modulus, start=10)
    for k in range(40):
        assert isinstance(rx.receive(*displacement(tx.next()), k * DT), HduDisplacement)
    assert rx.counters.accepted == 40 and rx.counters.counter_skips == 0 and rx.counters.lost_frames == 0


def test_skips_are_counted_with_the_lost_frames() -> None:
    rx = FrameReceiver(CODEC, CONTROLLER)
    rx.receive(*displacement(14), 0.0)
    assert isinstance(rx.receive(*displacement(1), 3 * DT), HduDisplacement)  # 15, 0 lost
    assert isinstance(rx.receive(*displacement(2), 4 * DT), HduDisplacement)
    assert isinstance(rx.receive(*displacement(6), 8 * DT), HduDisplacement)  # 3, 4, 5 lost
    assert rx.counters.counter_skips == 2 and rx.counters.lost_frames == 5 and rx.counters.rejected == 0


def test_resync_after_silence() -> None:
    rx = FrameReceiver(CODEC, CONTROLLER)
    rx.receive(*displacement(7), 0.0)
    # 0.1 s of silence (100 cycles): the same counter value is a new sequence, not a stale repeat.
    assert isinstance(rx.receive(*displacement(7), 0.1), HduDisplacement)
    assert isinstance(rx.receive(*displacement(8), 0.1 + DT), HduDisplacement)
    assert rx.counters.resyncs == 1 and rx.counters.counter_skips == 0 and rx.counters.rejected == 0
    # the counter's step is still known across the resync (the filter divides the interval by it)
    assert rx.last_step(HduDisplacement) == 1


def test_last_step_is_the_counter_step_and_unknown_after_a_restart() -> None:
    rx = FrameReceiver(CODEC, CONTROLLER)
    rx.receive(*CODEC.encode(STATUS), 0.0)
    rx.receive(*displacement(14), 0.0)
    assert rx.last_step(HduDisplacement) is None  # the first frame: no step
    rx.receive(*displacement(15), DT)
    assert rx.last_step(HduDisplacement) == 1
    rx.receive(*displacement(2), 4 * DT)  # wraps at 16, two frames lost
    assert rx.last_step(HduDisplacement) == 3
    rx.receive(*CODEC.encode(replace(STATUS, booting=True, state=FirmwareState.IDLE, counter=0)), 5 * DT)
    rx.receive(*displacement(0), 5 * DT)
    assert rx.last_step(HduDisplacement) is None  # the sender restarted: the counter says nothing about the gap


def test_firmware_restart_detected_by_booting_flag() -> None:
    rx = FrameReceiver(CODEC, CONTROLLER)
    rx.receive(*CODEC.encode(STATUS), 0.0)
    rx.receive(*displacement(3), 0.0)
    # The firmware restarts at once: its counters start at 0 again, and its status frame says Booting.
    restarted = replace(STATUS, booting=True, state=FirmwareState.IDLE, counter=0)
    assert isinstance(rx.receive(*CODEC.encode(restarted), 0.002), FirmwareStatus)
    assert isinstance(rx.receive(*displacement(3), 0.002), HduDisplacement)  # same counter, accepted after restart
    assert isinstance(rx.receive(*CODEC.encode(replace(restarted, counter=1)), 0.012), FirmwareStatus)  # no new edge
    assert rx.counters.sender_restarts == 1 and rx.counters.rejected == 0 and rx.counters.counter_skips == 0


def test_firmware_side_receives_commands_and_heartbeat() -> None:
    rx = FrameReceiver(CODEC, FIRMWARE)
    cmd = ValveCommand(u=(-10.0, 0.0, 10.0), enable=True, counter=0)
    assert rx.receive(*CODEC.encode(cmd), 0.0) == cmd
    hb = ControllerHeartbeat(state=ControllerState.ACTIVE, booting=False, counter=0)
    assert rx.receive(*CODEC.encode(hb), 0.0) == hb
    assert rx.receive(*displacement(0), 0.0).kind is RejectKind.UNKNOWN_ID  # type: ignore[union-attr]


def test_counters_as_dict_is_plain_ints() -> None:
    rx = FrameReceiver(CODEC, CONTROLLER)
    rx.receive(*displacement(0), 0.0)
    counts = rx.counters.as_dict()
    assert counts["accepted"] == 1 and all(type(v) is int for v in counts.values())
    assert {k.value for k in RejectKind} <= set(counts)


RECEIVED_IDS = sorted(fid for fid, layout in CODEC.layouts.items() if CONTROLLER in layout.receivers)


@st.composite
def received_frames(draw: st.DrawFn) -> tuple[int, bytes, bool]:
    frame_id = draw(st.one_of(st.sampled_from(RECEIVED_IDS), st.integers(0, 0x7FF)))
    data = bytearray(draw(st.binary(min_size=0, max_size=10)))
    if len(data) == 8 and draw(st.booleans()):
        data[0] = frame_crc(frame_id, data)  # reach the decode, range and counter checks too
    return frame_id, bytes(data), draw(st.booleans())


@settings(max_examples=300, deadline=None)
@given(st.lists(received_frames(), min_size=1, max_size=40))
def test_random_frames_never_crash_and_are_counted_exactly_once(frames: list[tuple[int, bytes, bool]]) -> None:
    rx = FrameReceiver(CODEC, CONTROLLER)
    t = 0.0
    for frame_id, data, advance in frames:
        t += DT if advance else 0.0
        before = rx.counters.as_dict()
        result = rx.receive(frame_id, data, t)
        after = rx.counters.as_dict()
        changed = {k for k in RejectKind if after[k.value] != before[k.value]}
        if isinstance(result, Rejection):
            assert changed == {result.kind} and after[result.kind.value] == before[result.kind.value] + 1
            assert after["accepted"] == before["accepted"]
        else:
            assert not changed and after["accepted"] == before["accepted"] + 1
            layout = CODEC.layouts[frame_id]
            values = layout.unpack(data)
            assert isinstance(values, dict)
            for s in layout.signals:
                assert s.minimum - s.lsb / 2 <= values[s.name] <= s.maximum + s.lsb / 2
            assert result == CODEC.frame_type(frame_id).from_signals(values)


def test_a_late_older_frame_is_rejected_as_reordered_and_a_real_gap_is_counted() -> None:
    rx = FrameReceiver(CODEC, CONTROLLER)
    for k in (0, 1, 2):
        assert not isinstance(rx.receive(*displacement(k), k * DT), Rejection)
    # delay jitter: the older frame with counter 1 arrives again, 1 ms after frame 2
    late = rx.receive(*displacement(1), 3 * DT)
    assert isinstance(late, Rejection) and late.kind is RejectKind.REORDERED
    assert rx.counters.lost_frames == 0 and rx.counters.reordered == 1
    # a genuine gap: 10 frames lost over 11 ms is plausible, accepted and counted
    assert not isinstance(rx.receive(*displacement(13), 14 * DT), Rejection)
    assert rx.counters.counter_skips == 1 and rx.counters.lost_frames == 10
