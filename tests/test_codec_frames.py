"""Round trip of every frame through the DBC at every signal's boundaries, on both the fast and the cantools path."""

import subprocess
import sys

import pytest

from hil.codec import CODEC, DBC_PATH, FRAME_TYPES, FrameCodec, FrameEncodeError, ValveCommand
from hil.codec.layout import MessageLayout, SignalLayout

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

CODECS = {"fast": CODEC, "cantools": FrameCodec(CODEC.database, fast=False)}


def is_integer_signal(s: SignalLayout) -> bool:
    return s.scale == 1 and s.offset == 0


def mid(s: SignalLayout) -> float:
    return (s.minimum + s.maximum) // 2 if is_integer_signal(s) else (s.minimum + s.maximum) / 2


def mids(layout: MessageLayout) -> dict[str, float]:
    return {s.name: mid(s) for s in layout.signals if s.name != "Crc"}


def boundary_cases() -> list[tuple[str, int, str, float]]:
    cases = []
    for frame_id, layout in CODEC.layouts.items():
        for s in layout.signals:
            if s.name != "Crc":
                cases += [(layout.name, frame_id, s.name, v) for v in (s.minimum, s.maximum, mid(s))]
    return cases


@pytest.mark.parametrize("path", CODECS)
@pytest.mark.parametrize(("message", "frame_id", "signal", "value"), boundary_cases())
def test_signal_round_trip_at_boundaries(path: str, message: str, frame_id: int, signal: str, value: float) -> None:
    codec = CODECS[path]
    layout = codec.layouts[frame_id]
    values = mids(layout)
    values[signal] = value
    data = codec.encode_signals(frame_id, values)
    assert len(data) == 8
    _, decoded = codec.check(frame_id, data)
    for s in layout.signals:
        if s.name != "Crc":
            assert decoded[s.name] == pytest.approx(values[s.name], abs=s.lsb / 2 + 1e-12), s.name
    # The dataclass level gives the same values back.
    frame = codec.decode(frame_id, data)
    assert codec.encode(frame) == (frame_id, data)


def range_ends() -> list[tuple[str, int, str, str]]:
    return [
        (layout.name, frame_id, s.name, end)
        for frame_id, layout in CODEC.layouts.items()
        for s in layout.signals
        if s.name != "Crc"
        for end in ("min", "max")
    ]


@pytest.mark.parametrize("path", CODECS)
@pytest.mark.parametrize(("message", "frame_id", "signal", "end"), range_ends())
def test_beyond_range_raises_at_encode(path: str, message: str, frame_id: int, signal: str, end: str) -> None:
    codec = CODECS[path]
    layout = codec.layouts[frame_id]
    s = layout.signal(signal)
    values = mids(layout)
    values[signal] = s.maximum + s.lsb if end == "max" else s.minimum - s.lsb
    with pytest.raises(FrameEncodeError, match=signal):
        codec.encode_signals(frame_id, values)


@pytest.mark.parametrize("path", CODECS)
def test_encode_rejects_nan_and_missing_signal(path: str) -> None:
    codec = CODECS[path]
    with pytest.raises(FrameEncodeError):
        codec.encode(ValveCommand(u=(float("nan"), 0.0, 0.0), enable=True, counter=0))
    with pytest.raises(FrameEncodeError):
        codec.encode_signals(0x100, {"Counter": 0, "Enable": 1, "ValveCmd1": 0.0})


def test_every_dbc_message_has_a_frame_type() -> None:
    assert {t.MESSAGE for t in FRAME_TYPES} == {m.name for m in CODEC.database.messages}
    for frame_id, layout in CODEC.layouts.items():
        frame = CODEC.frame_type(frame_id).from_signals({**mids(layout), "Crc": 0})
        assert set(frame.to_signals()) == {s.name for s in layout.signals} - {"Crc"}


def test_dbc_is_classic_can_standard_ids() -> None:
    for message in CODEC.database.messages:
        assert not message.is_extended_frame and message.frame_id <= 0x7FF and message.length == 8
        assert message.cycle_time in (1, 10)


def test_valve_command_values() -> None:
    frame_id, data = CODEC.encode(ValveCommand(u=(10.0, -10.0, 1.25), enable=True, counter=15))
    assert frame_id == CODEC.layout(ValveCommand).frame_id
    assert CODEC.decode(frame_id, data) == ValveCommand(u=(10.0, -10.0, 1.25), enable=True, counter=15)


def test_cantools_dump_exits_zero() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "cantools", "dump", str(DBC_PATH)], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    assert "VALVE_CMD" in result.stdout and "HDU_DISPLACEMENT" in result.stdout
