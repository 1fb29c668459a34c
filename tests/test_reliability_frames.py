"""Reliability: fuzzed CAN frames into the controller's receive path (the codec's receiver and Controller._read).

120,000 frames of six kinds, interleaved at random: random ids, lengths and payloads; single bit flips of valid
frames; wrong checksums; valid-CRC frames with a value outside its DBC range; repeated counters; skipped counters;
and valid frames. An independent oracle (the DBC rules written out here) says what each frame must do. Expected: no
exception, the receiver's counters equal the oracle's count of every kind, and the controller's feedback holds
exactly the last *valid* frame of each type, so no unvalidated value can reach the filter or the servo law. A
hypothesis property checks the codec on arbitrary bytes, and a burst through ``Controller.step`` checks that the
servo only ever sees finite, in-range inputs and the lifecycle faults on the burst.
"""

from __future__ import annotations

import collections
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.codec import (
    CODEC,
    CONTROLLER,
    CapPressures,
    FirmwareState,
    FirmwareStatus,
    FrameReceiver,
    HduDisplacement,
    Rejection,
    RodPressures,
    frame_crc,
)
from hil.service.closed_loop import build_controller
from hil.service.config import Config

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

N_FRAMES = 120_000
FEEDBACK = (HduDisplacement, CapPressures, RodPressures, FirmwareStatus)
IDS = {t: CODEC.layout(t).frame_id for t in FEEDBACK}
RECEIVED_IDS = set(IDS.values())
MODULUS = {fid: CODEC.layout(t).counter_modulus for t, fid in IDS.items()}
CYCLE = {fid: CODEC.layout(t).cycle_time for t, fid in IDS.items()}  # s, the DBC's GenMsgCycleTime
DT = 1e-4  # s between injected frames: every id's valid frames stay well inside the resync window


def _signal(frame_type: type, name: str):  # -> SignalLayout
    return next(s for s in CODEC.layout(frame_type).signals if s.name == name)


def random_valid(rng: np.random.Generator, frame_type: type, counter: int):  # -> Frame
    if frame_type is HduDisplacement:
        return HduDisplacement(tuple(rng.uniform(0.0, 0.07, 3).tolist()), (False, False, False), True, counter)
    if frame_type is CapPressures:
        return CapPressures(tuple(rng.uniform(0.0, 1.5e7, 3).tolist()), counter)
    if frame_type is RodPressures:
        return RodPressures(tuple(rng.uniform(0.0, 1.5e7, 3).tolist()), counter)
    return FirmwareStatus(state=FirmwareState.ACTIVE, booting=False, fault_cmd_timeout=False, fault_cmd_invalid=False,
                          fault_sensor=False, fault_over_pressure=False, rejected_unknown_id=0, rejected_length=0,
                          rejected_checksum=0, rejected_repeat=0, rejected_range=0, counter=counter)  # fmt: skip


def with_crc(fid: int, data: bytearray) -> bytes:
    layout = CODEC.layouts[fid]
    data[layout.crc_byte] = frame_crc(fid, bytes(data), layout.crc_byte)
    return bytes(data)


def out_of_range(fid: int, data: bytes) -> bytes:
    """A valid frame with one field's raw value beyond its DBC range, CRC recomputed (a sender bug, not noise)."""
    d = bytearray(data)
    if fid == IDS[FirmwareStatus]:
        sig = _signal(FirmwareStatus, "State")  # 4 bits, range 0..3: raw 15 is out of range
        byte, shift = sig.start // 8, sig.start % 8
        d[byte] = (d[byte] & ~(0xF << shift) & 0xFF) | (0xF << shift)
    else:
        d[2:4] = (65535).to_bytes(2, "little")  # first 16-bit value: raw 65535 is beyond every range here
    return with_crc(fid, d)


class Oracle:
    """The DBC's receive rules, written out independently of hil.codec.receiver."""

    def __init__(self) -> None:
        self.counts: collections.Counter[str] = collections.Counter()
        self.last_counter: dict[int, int] = {}
        self.last_time: dict[int, float] = {}
        self.last_valid: dict[int, object] = {}
        self.accepted_dx: list[tuple[float, float, float]] = []

    def valid(self, fid: int, counter: int, frame: object, t: float) -> None:
        last = self.last_counter.get(fid)
        step = None if last is None else (counter - last) % MODULUS[fid]
        if step == 0:
            self.counts["repeated_counter"] += 1
            return
        # a jump that claims more lost frames than the time since the last frame allows (twice the DBC rate, plus
        # two) is an older frame arriving late: rejected as stale, like a repeat
        if step is not None and step - 1 > 2.0 * (t - self.last_time[fid]) / CYCLE[fid] + 2.0:
            self.counts["reordered"] += 1
            return
        if step is not None and step > 1:
            self.counts["counter_skips"] += 1
            self.counts["lost_frames"] += step - 1
        self.counts["accepted"] += 1
        self.last_counter[fid] = counter
        self.last_time[fid] = t
        self.last_valid[fid] = frame
        if isinstance(frame, HduDisplacement):
            self.accepted_dx.append(frame.dx)


def fuzz_stream(seed: int = 7) -> tuple[list[tuple[int, bytes, float]], Oracle]:
    rng = np.random.default_rng(seed)
    oracle = Oracle()
    next_counter = {fid: 0 for fid in RECEIVED_IDS}
    frames: list[tuple[int, bytes, float]] = []
    kinds = ("random", "bit_flip", "checksum", "range", "repeat", "skip", "valid")
    for k in range(N_FRAMES):
        t = k * DT
        kind = kinds[int(rng.integers(len(kinds)))]
        if kind == "random":
            fid = int(rng.integers(0, 0x800)) if rng.random() < 0.5 else int(rng.choice(sorted(RECEIVED_IDS)))
            data = rng.bytes(int(rng.integers(0, 9)))
            if fid not in RECEIVED_IDS:
                oracle.counts["unknown_id"] += 1
            elif len(data) != 8:
                oracle.counts["wrong_length"] += 1
            else:  # make sure it fails the CRC (1 in 256 would pass and decode: not noise any more)
                d = bytearray(data)
                if d[0] == frame_crc(fid, data, 0):
                    d[0] ^= 0xFF
                data = bytes(d)
                oracle.counts["bad_checksum"] += 1
            frames.append((fid, data, t))
            continue
        frame_type = FEEDBACK[int(rng.integers(len(FEEDBACK)))]
        fid = IDS[frame_type]
        counter = next_counter[fid]
        if kind == "repeat" and fid in oracle.last_counter:
            counter = oracle.last_counter[fid]
        elif kind == "skip":
            counter = (counter + int(rng.integers(1, MODULUS[fid] - 1))) % MODULUS[fid]
        frame = random_valid(rng, frame_type, counter)
        fid, data = CODEC.encode(frame)
        if kind == "bit_flip":
            bit = int(rng.integers(64))
            d = bytearray(data)
            d[bit // 8] ^= 1 << (bit % 8)
            frames.append((fid, bytes(d), t))
            oracle.counts["bad_checksum"] += 1  # CRC-8 detects every single-bit error
        elif kind == "checksum":
            d = bytearray(data)
            d[0] ^= int(rng.integers(1, 256))
            frames.append((fid, bytes(d), t))
            oracle.counts["bad_checksum"] += 1
        elif kind == "range":
            frames.append((fid, out_of_range(fid, data), t))
            oracle.counts["out_of_range"] += 1
        else:
            frames.append((fid, data, t))
            oracle.valid(fid, counter, CODEC.decode(fid, data), t)  # the value as quantised on the wire
            next_counter[fid] = (oracle.last_counter[fid] + 1) % MODULUS[fid]
    return frames, oracle


def test_fuzzed_frames_are_counted_exactly_and_only_valid_values_reach_the_controller() -> None:
    frames, oracle = fuzz_stream()
    assert len(frames) >= 100_000
    controller = build_controller(Config())
    invalid = controller._read(frames)  # the controller's whole receive path, without a bus
    counters = controller.receiver.counters.as_dict()
    for kind in ("accepted", "unknown_id", "wrong_length", "bad_checksum", "out_of_range", "repeated_counter",
                 "reordered", "counter_skips", "lost_frames"):  # fmt: skip
        assert counters[kind] == oracle.counts[kind], (kind, counters[kind], oracle.counts[kind])
    assert counters["not_data_frame"] == counters["resyncs"] == counters["sender_restarts"] == 0
    for kind in ("wrong_length", "bad_checksum", "out_of_range", "repeated_counter", "reordered"):
        assert oracle.counts[kind] > 5000, kind  # each kind was really exercised
    # integrity rejections (not frames of other nodes, not late ones) are what the invalid-frame burst counts
    assert invalid == sum(oracle.counts[k] for k in ("wrong_length", "bad_checksum", "out_of_range",
                                                      "repeated_counter"))  # fmt: skip
    fb = controller.feedback
    assert np.array_equal(fb.dx, np.asarray(oracle.last_valid[IDS[HduDisplacement]].dx))
    assert np.array_equal(fb.p1, np.asarray(oracle.last_valid[IDS[CapPressures]].p1))
    assert np.array_equal(fb.p2, np.asarray(oracle.last_valid[IDS[RodPressures]].p2))
    assert fb.firmware == oracle.last_valid[IDS[FirmwareStatus]]
    # what the filter gets next is exactly the accepted displacements, in order: nothing else
    assert [tuple(d) for d in fb.dx_frames.z[: fb.dx_frames.n].tolist()] == oracle.accepted_dx


def test_a_fuzzed_burst_through_the_cycle_faults_and_never_commands() -> None:
    """The same stream in 1 ms cycles through Controller.step: every command finite, the lifecycle faults on the
    invalid-frame burst and no enabled command goes out after it."""
    frames, _ = fuzz_stream(seed=11)
    frames = frames[:20_000]
    controller = build_controller(replace(Config()))
    controller.arm()
    states, enabled_after_fault = [], 0
    per_cycle = 10  # 10 frames per 1 ms cycle: the fuzz is ten times denser than the rig's own traffic
    for k in range(len(frames) // per_cycle):
        out = controller.step(k * 1e-3, frames[k * per_cycle:(k + 1) * per_cycle])
        u = out.records["/command"]["u"]
        assert all(math.isfinite(v) for v in u)
        states.append(out.state.value)
        if "fault" in states and out.records["/command"]["enabled"]:
            enabled_after_fault += 1
    assert "fault" in states and enabled_after_fault == 0
    assert controller.lifecycle.fault is not None and controller.lifecycle.fault.value == "invalid_frames"


@settings(max_examples=3000, deadline=None)
@given(fid=st.sampled_from([*sorted(RECEIVED_IDS), 0x000, 0x100, 0x1F1, 0x7FF]), data=st.binary(max_size=9),
       t=st.floats(0.0, 1e6, allow_nan=False))  # fmt: skip
def test_codec_never_raises_and_accepts_only_in_range_values(fid: int, data: bytes, t: float) -> None:
    receiver = FrameReceiver(CODEC, CONTROLLER)
    result = receiver.receive(fid, data, t)
    if isinstance(result, Rejection):
        assert receiver.counters.rejected == 1 and receiver.counters.accepted == 0
        return
    assert receiver.counters.accepted == 1
    values = result.to_signals()
    for sig in CODEC.layouts[fid].signals:
        if sig.name in values:
            v = float(values[sig.name])
            assert math.isfinite(v) and sig.minimum <= v <= sig.maximum, (sig.name, v)


@settings(max_examples=1000, deadline=None)
@given(bit=st.integers(0, 63), frame_type=st.sampled_from(FEEDBACK), counter=st.integers(0, 15))
def test_every_single_bit_flip_of_a_valid_frame_is_rejected(bit: int, frame_type: type, counter: int) -> None:
    rng = np.random.default_rng(counter)
    fid, data = CODEC.encode(random_valid(rng, frame_type, counter))
    d = bytearray(data)
    d[bit // 8] ^= 1 << (bit % 8)
    receiver = FrameReceiver(CODEC, CONTROLLER)
    result = receiver.receive(fid, bytes(d), 0.0)
    assert isinstance(result, Rejection) and result.kind.value == "bad_checksum"
