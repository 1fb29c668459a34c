"""Bit layouts read from the cantools Database at load time: the fast encode/decode path.

cantools' own encode costs 6-8 us per frame with range checks. The layouts here hold, for every signal, exactly what the
DBC says (start bit, length, sign, scale, offset, min, max) and pack all signals into one little-endian 64-bit integer.
Nothing is written by hand: a DBC change changes the layout, and tests/test_codec_fastpath.py proves agreement with
cantools on every frame.
"""

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from cantools.database.can import Message


class LayoutError(ValueError):
    """A DBC message uses a feature the fast path does not implement."""


class FrameEncodeError(ValueError):
    """A value cannot be encoded: it is outside the DBC range of its signal, or a signal is missing."""


# cantools accepts values this many LSBs beyond min/max at encode (float noise); the fast path does the same.
ENCODE_TOLERANCE_LSB = 1e-6
# A decoded value may differ from the DBC bound by float rounding of raw*scale+offset; half an LSB separates that from
# the next raw value, which is out of range.
DECODE_TOLERANCE_LSB = 0.5


@dataclass(frozen=True, slots=True)
class SignalLayout:
    name: str
    start: int  # bit position of the LSB in the frame read as one little-endian integer
    length: int
    is_signed: bool
    scale: float
    offset: float
    minimum: float
    maximum: float
    unit: str

    @property
    def lsb(self) -> float:
        return abs(self.scale)

    @property
    def encode_bounds(self) -> tuple[float, float]:
        slack = self.lsb * ENCODE_TOLERANCE_LSB
        return self.minimum - slack, self.maximum + slack

    @property
    def decode_bounds(self) -> tuple[float, float]:
        slack = self.lsb * DECODE_TOLERANCE_LSB
        return self.minimum - slack, self.maximum + slack


@dataclass(frozen=True)
class MessageLayout:
    name: str
    frame_id: int
    length: int
    cycle_time: float  # s, from GenMsgCycleTime
    senders: frozenset[str]
    receivers: frozenset[str]
    signals: tuple[SignalLayout, ...]
    crc_byte: int  # index of the data byte that carries the CRC
    counter_modulus: int
    _pack: Callable[[Mapping[str, float]], bytearray] = field(init=False, repr=False, compare=False)
    _unpack: Callable[[bytes], dict[str, float] | SignalLayout] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        pack, unpack = _compile(self)
        object.__setattr__(self, "_pack", pack)
        object.__setattr__(self, "_unpack", unpack)

    @classmethod
    def from_message(cls, message: Message) -> "MessageLayout":
        """Read one cantools message; refuse what the fast path cannot represent."""
        if message.is_extended_frame or message.is_fd or message.length != 8:
            raise LayoutError(f"{message.name}: only classic 8-byte frames with 11-bit ids are supported")
        if message.is_multiplexed() or message.is_container:
            raise LayoutError(f"{message.name}: multiplexed and container frames are not supported")
        if not message.cycle_time:
            raise LayoutError(f"{message.name}: GenMsgCycleTime is missing")
        signals = []
        for sig in message.signals:
            if sig.byte_order != "little_endian" or sig.is_float:
                raise LayoutError(f"{message.name}.{sig.name}: only Intel integer signals are supported")
            if sig.minimum is None or sig.maximum is None:
                raise LayoutError(f"{message.name}.{sig.name}: the DBC must give [min|max]")
            signals.append(
                SignalLayout(
                    name=sig.name,
                    start=sig.start,
                    length=sig.length,
                    is_signed=sig.is_signed,
                    scale=sig.scale,
                    offset=sig.offset,
                    minimum=sig.minimum,
                    maximum=sig.maximum,
                    unit=sig.unit or "",
                )
            )
        by_name = {s.name: s for s in signals}
        crc = by_name.get("Crc")
        counter = by_name.get("Counter")
        if crc is None or crc.length != 8 or crc.start % 8 or crc.is_signed:
            raise LayoutError(f"{message.name}: needs an unsigned byte-aligned 8-bit signal Crc")
        if counter is None or counter.is_signed or counter.scale != 1 or counter.offset != 0:
            raise LayoutError(f"{message.name}: needs an unsigned raw signal Counter")
        return cls(
            name=message.name,
            frame_id=message.frame_id,
            length=message.length,
            cycle_time=message.cycle_time / 1000.0,
            senders=frozenset(message.senders),
            receivers=frozenset(message.receivers),
            signals=tuple(signals),
            crc_byte=crc.start // 8,
            counter_modulus=1 << counter.length,
        )

    def signal(self, name: str) -> SignalLayout:
        for s in self.signals:
            if s.name == name:
                return s
        raise KeyError(f"{self.name} has no signal {name!r}")

    def pack(self, values: Mapping[str, float]) -> bytearray:
        """Physical values -> payload with the CRC byte 0. Raises FrameEncodeError beyond [min, max] or if missing."""
        try:
            return self._pack(values)
        except KeyError as exc:
            raise FrameEncodeError(f"{self.name}: signal {exc.args[0]} is missing") from None
        except _OutOfRangeError as exc:
            s, v = exc.args
            raise FrameEncodeError(
                f"{self.name}.{s.name} = {v!r} {s.unit} is outside [{s.minimum:g}, {s.maximum:g}] {s.unit}; "
                "limit the value before encoding"
            ) from None
        except TypeError as exc:
            raise FrameEncodeError(f"{self.name}: a signal value is not a number ({exc})") from None

    def unpack(self, data: bytes) -> dict[str, float] | SignalLayout:
        """Payload -> physical values (raw*scale+offset, as cantools computes it), or the first signal whose raw value
        lies outside its DBC [min, max]."""
        return self._unpack(data)

    def out_of_range(self, values: Mapping[str, float]) -> SignalLayout | None:
        """The first signal whose physical value lies outside its DBC [min, max] (allowing float noise), or None."""
        for s in self.signals:
            lo, hi = s.decode_bounds
            if not lo <= values[s.name] <= hi:
                return s
        return None


class _OutOfRangeError(Exception):
    pass


def raw_bounds(s: SignalLayout) -> tuple[int, int]:
    """The raw values whose decoded value lies within [min, max] (by the decode formula and its float tolerance)."""
    lo, hi = s.decode_bounds
    top = (1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1
    bottom = -(1 << (s.length - 1)) if s.is_signed else 0

    def inside(raw: int) -> bool:
        return lo <= raw * s.scale + s.offset <= hi

    # Start from the real-valued bounds and correct by the formula itself, so float rounding cannot disagree.
    r_lo = max(bottom, min(top, math.ceil((s.minimum - s.offset) / s.scale)))
    while r_lo > bottom and inside(r_lo - 1):
        r_lo -= 1
    while r_lo < top and not inside(r_lo):
        r_lo += 1
    r_hi = max(bottom, min(top, math.floor((s.maximum - s.offset) / s.scale)))
    while r_hi < top and inside(r_hi + 1):
        r_hi += 1
    while r_hi > bottom and not inside(r_hi):
        r_hi -= 1
    return r_lo, r_hi


def _compile(layout: MessageLayout) -> tuple[Callable, Callable]:
    """Straight-line pack/unpack functions for one message, generated from its signal layouts.

    A loop over the signals costs about 0.3 us per signal in CPython; generated code with the constants inlined
    costs a fraction of that. Constants go in through the namespace, never through the text, so the DBC's strings
    cannot inject code (names are only used as dict keys via the namespace too).
    """
    ns: dict[str, object] = {"_OutOfRangeError": _OutOfRangeError, "_round": round}
    pack = ["def pack(values):"]
    terms = []
    unpack = ["def unpack(data):", "    n = int.from_bytes(data, 'little')"]
    out = []
    for i, s in enumerate(layout.signals):
        if s.name == "Crc":
            continue  # encoded as 0, filled in after packing
        mask = (1 << s.length) - 1
        ns[f"k{i}"], ns[f"s{i}"] = s.name, s
        ns[f"lo{i}"], ns[f"hi{i}"] = s.encode_bounds
        ns[f"sc{i}"], ns[f"of{i}"] = s.scale, s.offset
        pack.append(f"    v{i} = values[k{i}]")
        pack.append(f"    if not lo{i} <= v{i} <= hi{i}: raise _OutOfRangeError(s{i}, v{i})")
        terms.append(f"((_round((v{i} - of{i}) / sc{i}) & {mask}) << {s.start})")
        unpack.append(f"    r{i} = (n >> {s.start}) & {mask}")
        if s.is_signed:
            unpack.append(f"    if r{i} & {1 << (s.length - 1)}: r{i} -= {mask + 1}")
        r_lo, r_hi = raw_bounds(s)
        full_lo = -(1 << (s.length - 1)) if s.is_signed else 0
        full_hi = (1 << (s.length - 1)) - 1 if s.is_signed else mask
        if (r_lo, r_hi) != (full_lo, full_hi):  # only signals whose field can hold out-of-range values need a check
            unpack.append(f"    if not {r_lo} <= r{i} <= {r_hi}: return s{i}")
        out.append(f"k{i}: r{i} * sc{i} + of{i}")
    pack.append(f"    return bytearray(({' | '.join(terms)}).to_bytes(8, 'little'))")
    crc = layout.signal("Crc")
    unpack.append(f"    return {{k{layout.signals.index(crc)}: data[{layout.crc_byte}], {', '.join(out)}}}")
    ns[f"k{layout.signals.index(crc)}"] = "Crc"
    exec(compile("\n".join(pack), f"<pack {layout.name}>", "exec"), ns)
    exec(compile("\n".join(unpack), f"<unpack {layout.name}>", "exec"), ns)
    return ns["pack"], ns["unpack"]  # type: ignore[return-value]
