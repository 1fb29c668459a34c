"""The fast path (layouts compiled from the DBC) agrees with cantools on every frame: bytes, values and verdicts."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.codec import CODEC, FrameCodec, FrameEncodeError, RejectedFrameError, RejectKind
from hil.codec.crc import frame_crc
from hil.codec.layout import SignalLayout

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

SLOW = FrameCodec(CODEC.database, fast=False)
FRAME_IDS = sorted(CODEC.layouts)


def signal_value(s: SignalLayout) -> st.SearchStrategy[float]:
    if s.scale == 1 and s.offset == 0:
        return st.integers(int(s.minimum), int(s.maximum))
    return st.floats(s.minimum, s.maximum, allow_nan=False)


@st.composite
def in_range_signals(draw: st.DrawFn) -> tuple[int, dict[str, float]]:
    frame_id = draw(st.sampled_from(FRAME_IDS))
    layout = CODEC.layouts[frame_id]
    return frame_id, {s.name: draw(signal_value(s)) for s in layout.signals if s.name != "Crc"}


@settings(max_examples=400, deadline=None)
@given(in_range_signals())
def test_encode_agrees_with_cantools(case: tuple[int, dict[str, float]]) -> None:
    frame_id, values = case
    assert CODEC.encode_signals(frame_id, values) == SLOW.encode_signals(frame_id, values)


@settings(max_examples=300, deadline=None)
@given(in_range_signals(), st.data())
def test_out_of_range_encode_raises_on_both_paths(case: tuple[int, dict[str, float]], data: st.DataObject) -> None:
    frame_id, values = case
    layout = CODEC.layouts[frame_id]
    s = data.draw(st.sampled_from([s for s in layout.signals if s.name != "Crc"]))
    excess = data.draw(st.floats(1.0, 1e6)) * s.lsb
    values[s.name] = s.maximum + excess if data.draw(st.booleans()) else s.minimum - excess
    for codec in (CODEC, SLOW):
        with pytest.raises(FrameEncodeError):
            codec.encode_signals(frame_id, values)


@st.composite
def payloads(draw: st.DrawFn) -> tuple[int, bytes]:
    """Any 8 bytes under a DBC id, with a correct CRC so that the decode and range checks are reached."""
    frame_id = draw(st.sampled_from(FRAME_IDS))
    data = bytearray(draw(st.binary(min_size=8, max_size=8)))
    data[0] = frame_crc(frame_id, data)
    return frame_id, bytes(data)


def verdict(codec: FrameCodec, frame_id: int, data: bytes) -> object:
    try:
        return dict(codec.check(frame_id, data)[1])
    except RejectedFrameError as exc:
        return exc.kind


@settings(max_examples=1000, deadline=None)
@given(payloads())
def test_decode_and_range_check_agree_with_cantools(case: tuple[int, bytes]) -> None:
    frame_id, data = case
    fast, slow = verdict(CODEC, frame_id, data), verdict(SLOW, frame_id, data)
    assert fast == slow
    if isinstance(fast, dict):
        assert fast == CODEC.database.get_message_by_frame_id(frame_id).decode(data, decode_choices=False)


def test_every_raw_edge_agrees() -> None:
    # The raw values on both sides of each signal's range ends, where float rounding could make the paths differ.
    verdicts = []
    for frame_id, layout in CODEC.layouts.items():
        background = SLOW.encode_signals(frame_id, {x.name: x.minimum for x in layout.signals if x.name != "Crc"})
        for s in layout.signals:
            if s.name == "Crc":
                continue
            half = 1 << (s.length - 1)
            lowest, highest = (-half, half - 1) if s.is_signed else (0, 2 * half - 1)
            for bound in (s.minimum, s.maximum):
                r = round((bound - s.offset) / s.scale)
                for raw in {r - 1, r, r + 1} & set(range(lowest, highest + 1)):
                    clear = ((1 << s.length) - 1) << s.start
                    field = (raw & ((1 << s.length) - 1)) << s.start
                    data = bytearray(((int.from_bytes(background, "little") & ~clear) | field).to_bytes(8, "little"))
                    data[0] = frame_crc(frame_id, data)
                    fast = verdict(CODEC, frame_id, bytes(data))
                    assert fast == verdict(SLOW, frame_id, bytes(data)), (layout.name, s.name, raw)
                    verdicts.append(fast)
    assert RejectKind.OUT_OF_RANGE in verdicts  # the edges include values beyond max (displacement, pressure, state)
    assert any(isinstance(v, dict) for v in verdicts)
