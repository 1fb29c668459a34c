"""Encode frames to (arbitration id, 8 bytes) and check/decode received payloads, through the DBC. Pure: no I/O."""

from collections.abc import Mapping
from enum import StrEnum
from pathlib import Path
from typing import NamedTuple

from cantools.database.can import Database

from hil.codec.crc import frame_crc
from hil.codec.dbc import DBC_PATH, default_database, load_database
from hil.codec.frames import FRAME_TYPES, Frame
from hil.codec.layout import FrameEncodeError, LayoutError, MessageLayout, SignalLayout


class EncodedFrame(NamedTuple):
    arbitration_id: int
    data: bytes


class RejectKind(StrEnum):
    """Why a received frame was not accepted. Each kind has its own counter in ReceiverCounters."""

    NOT_DATA_FRAME = "not_data_frame"  # error or remote frame
    UNKNOWN_ID = "unknown_id"  # extended id, not in the DBC, or not a frame this node receives
    WRONG_LENGTH = "wrong_length"  # DLC != 8
    BAD_CHECKSUM = "bad_checksum"  # CRC mismatch
    OUT_OF_RANGE = "out_of_range"  # a decoded value outside its signal's DBC [min, max]
    REPEATED_COUNTER = "repeated_counter"  # same counter as the last accepted frame of that id (stale repeat)
    REORDERED = "reordered"  # an older frame arriving after a newer one (delay jitter): stale, not corrupt


class RejectedFrameError(ValueError):
    def __init__(self, kind: RejectKind, arbitration_id: int, detail: str) -> None:
        super().__init__(f"frame 0x{arbitration_id:03X} rejected ({kind.value}): {detail}")
        self.kind = kind
        self.arbitration_id = arbitration_id
        self.detail = detail


class FrameCodec:
    """All frames of one CAN database.

    fast=True packs bits with layouts read from the Database at load time (about 3x faster); fast=False calls
    cantools' Message.encode(strict=True)/decode for every frame. Both give identical bytes and values (tested).
    """

    def __init__(self, database: Database, *, fast: bool = True) -> None:
        self.database = database
        self.fast = fast
        self._layouts: dict[int, MessageLayout] = {}
        self._messages = {}
        self._types: dict[int, type[Frame]] = {}
        self._ids: dict[type[Frame], int] = {}
        for message in database.messages:
            layout = MessageLayout.from_message(message)
            self._layouts[layout.frame_id] = layout
            self._messages[layout.frame_id] = message
        by_name = {layout.name: layout for layout in self._layouts.values()}
        for frame_type in FRAME_TYPES:
            layout = by_name.get(frame_type.MESSAGE)
            if layout is None:
                raise LayoutError(f"the CAN database lacks {frame_type.MESSAGE}, needed by {frame_type.__name__}")
            expected = {s.name for s in layout.signals} - {"Crc"}
            if set(frame_type.SIGNALS) != expected:
                raise LayoutError(
                    f"{frame_type.__name__} maps signals {sorted(frame_type.SIGNALS)} but the DBC's {layout.name} "
                    f"has {sorted(expected)}; update hil/codec/frames.py with the DBC"
                )
            self._types[layout.frame_id] = frame_type
            self._ids[frame_type] = layout.frame_id

    @classmethod
    def load(cls, path: Path | str = DBC_PATH, *, fast: bool = True) -> "FrameCodec":
        database = default_database() if Path(path) == DBC_PATH else load_database(path)
        return cls(database, fast=fast)

    @property
    def layouts(self) -> Mapping[int, MessageLayout]:
        return self._layouts

    def layout(self, frame_type: type[Frame]) -> MessageLayout:
        return self._layouts[self._ids[frame_type]]

    def frame_type(self, arbitration_id: int) -> type[Frame]:
        return self._types[arbitration_id]

    def encode(self, frame: Frame) -> EncodedFrame:
        """A frame value -> (arbitration id, 8 bytes with the CRC). Raises FrameEncodeError for a value beyond the DBC
        range (saturate commands before encoding) or a counter outside 0..modulus-1."""
        frame_id = self._ids[type(frame)]
        return EncodedFrame(frame_id, self.encode_signals(frame_id, frame.to_signals()))

    def encode_signals(self, arbitration_id: int, signals: Mapping[str, float]) -> bytes:
        """Physical signal values (all but Crc) -> 8 bytes with the CRC."""
        layout = self._layouts[arbitration_id]
        if self.fast:
            data = layout.pack(signals)
        else:
            try:
                values = {**signals, "Crc": 0}
                data = bytearray(self._messages[arbitration_id].encode(values, strict=True))
            except Exception as exc:  # EncodeError, and TypeError/ValueError/OverflowError for odd values
                raise FrameEncodeError(f"{layout.name}: {exc}") from exc
        data[layout.crc_byte] = frame_crc(arbitration_id, data, layout.crc_byte)
        return bytes(data)

    def check(self, arbitration_id: int, data: bytes) -> tuple[MessageLayout, Mapping[str, float]]:
        """Length, CRC and range checks and decoding to physical signal values. Raises RejectedFrameError."""
        layout = self._layouts.get(arbitration_id)
        if layout is None:
            raise RejectedFrameError(RejectKind.UNKNOWN_ID, arbitration_id, "id not in the CAN database")
        if len(data) != layout.length:
            raise RejectedFrameError(
                RejectKind.WRONG_LENGTH, arbitration_id, f"{layout.name}: DLC {len(data)}, expected {layout.length}"
            )
        crc = frame_crc(arbitration_id, data, layout.crc_byte)
        if data[layout.crc_byte] != crc:
            raise RejectedFrameError(
                RejectKind.BAD_CHECKSUM,
                arbitration_id,
                f"{layout.name}: CRC 0x{data[layout.crc_byte]:02X}, computed 0x{crc:02X}",
            )
        if self.fast:
            values = layout.unpack(data)
            bad = values if isinstance(values, SignalLayout) else None
        else:
            values = self._messages[arbitration_id].decode(bytes(data), decode_choices=False)
            bad = layout.out_of_range(values)
        if bad is not None:
            raw = int.from_bytes(data, "little") >> bad.start & ((1 << bad.length) - 1)
            raise RejectedFrameError(
                RejectKind.OUT_OF_RANGE,
                arbitration_id,
                f"{layout.name}.{bad.name} raw {raw} outside [{bad.minimum:g}, {bad.maximum:g}] {bad.unit}",
            )
        return layout, values

    def decode(self, arbitration_id: int, data: bytes) -> Frame:
        """Checked decode of one payload into its frame dataclass (no counter tracking: see FrameReceiver)."""
        _, values = self.check(arbitration_id, data)
        return self._types[arbitration_id].from_signals(values)


def default_codec() -> FrameCodec:
    return FrameCodec(default_database())
