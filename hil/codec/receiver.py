"""Receiver-side validation: every received frame is accepted (decoded) or rejected, and every outcome is counted.

Rules (docs/can-frames.md, "Counter rules"):
- Per frame id, the Counter must advance: the same value as the last accepted frame is a stale repeat (rejected); an
  advance by k > 1 is accepted and counted as one skip with k-1 lost frames.
- Resync after silence: when more than `modulus` cycle times (DBC GenMsgCycleTime) have passed since the last accepted
  frame of that id, the counter cannot tell how many frames were lost, so any counter value starts a new sequence
  (counted in `resyncs`, no skip, no repeat check).
- Sender restart: heartbeat frames carry a Booting flag that the sender sets during its first 0.5 s. A rising edge
  (Booting=1 after an accepted Booting=0 from that id) counts one `sender_restarts` and forgets the counter history of
  every frame that sender transmits, so its fresh sequences are accepted as new.
Staleness by time is the caller's job: `last_accepted(frame_type)` gives the receive time of the last accepted frame.
"""

from dataclasses import dataclass, fields

from hil.codec.frame_codec import FrameCodec, RejectedFrameError, RejectKind
from hil.codec.frames import Frame


@dataclass(frozen=True, slots=True)
class Rejection:
    kind: RejectKind
    arbitration_id: int
    detail: str


@dataclass(slots=True)
class ReceiverCounters:
    """Monotonic counts since the receiver was created."""

    accepted: int = 0
    not_data_frame: int = 0
    unknown_id: int = 0
    wrong_length: int = 0
    bad_checksum: int = 0
    out_of_range: int = 0
    repeated_counter: int = 0
    reordered: int = 0
    counter_skips: int = 0  # accepted frames that came after one or more lost frames
    lost_frames: int = 0  # sum over skips of the frames missing in the counter sequence
    resyncs: int = 0  # counter sequences restarted after silence
    sender_restarts: int = 0  # rising edges of a heartbeat's Booting flag

    @property
    def rejected(self) -> int:
        return sum(getattr(self, kind.value) for kind in RejectKind)

    def as_dict(self) -> dict[str, int]:
        # read every cycle for the /health record: dataclasses.asdict (deep copies) costs ~8x more
        return {name: getattr(self, name) for name in _COUNTER_NAMES}


_COUNTER_NAMES = tuple(f.name for f in fields(ReceiverCounters))


@dataclass(slots=True)
class _Stream:
    counter: int | None = None
    time: float | None = None
    booting: bool | None = None


class FrameReceiver:
    """Validates the frames addressed to one node (`CONTROLLER` or `FIRMWARE` from hil.codec.dbc). Pure: no I/O."""

    def __init__(self, codec: FrameCodec, node: str) -> None:
        self.codec = codec
        self.node = node
        self.counters = ReceiverCounters()
        ids = [fid for fid, layout in codec.layouts.items() if node in layout.receivers]
        if not ids:
            raise ValueError(f"node {node!r} receives no frame in the CAN database")
        self._streams = {fid: _Stream() for fid in ids}
        # When a sender restarts, the histories of all frames it sends are forgotten.
        self._by_sender = {
            sender: [fid for fid in ids if sender in codec.layouts[fid].senders]
            for fid in ids
            for sender in codec.layouts[fid].senders
        }
        self._last_accepted: dict[type, float] = {}
        self._last_step: dict[type, int | None] = {}

    def receive(
        self,
        arbitration_id: int,
        data: bytes,
        time: float,
        *,
        is_extended_id: bool = False,
        is_remote_frame: bool = False,
        is_error_frame: bool = False,
    ) -> Frame | Rejection:
        """One received frame (python-can Message fields; time in s on any monotonic clock) -> frame or Rejection."""
        if is_error_frame or is_remote_frame:
            return self._reject(RejectKind.NOT_DATA_FRAME, arbitration_id, "error or remote frame")
        stream = None if is_extended_id else self._streams.get(arbitration_id)
        if stream is None:
            return self._reject(RejectKind.UNKNOWN_ID, arbitration_id, f"not a frame that {self.node} receives")
        try:
            layout, values = self.codec.check(arbitration_id, data)
        except RejectedFrameError as exc:
            return self._reject(exc.kind, arbitration_id, exc.detail)

        booting = values.get("Booting")
        if booting is not None:
            booting = bool(booting)
            if booting and stream.booting is False:
                self.counters.sender_restarts += 1
                for sender in layout.senders:
                    for fid in self._by_sender[sender]:
                        other = self._streams[fid]
                        other.counter = None
                        other.time = None

        counter = int(values["Counter"])
        last = stream.counter
        step = None if last is None else (counter - last) % layout.counter_modulus
        if step is not None and stream.time is not None:
            if time - stream.time > layout.counter_modulus * layout.cycle_time:
                self.counters.resyncs += 1
            else:
                if step == 0:
                    return self._reject(
                        RejectKind.REPEATED_COUNTER, arbitration_id, f"{layout.name}: counter {counter} repeated"
                    )
                if step > 1 and step - 1 > 2.0 * (time - stream.time) / layout.cycle_time + 2.0:
                    # more frames "lost" than the time since the last one allows: an older frame arriving late
                    # (reordered by delay jitter), which must not overwrite the newer value
                    return self._reject(
                        RejectKind.REORDERED, arbitration_id,
                        f"{layout.name}: counter {counter} after {last} is older (reordered frame)",
                    )
                if step > 1:
                    self.counters.counter_skips += 1
                    self.counters.lost_frames += step - 1

        frame = self.codec.frame_type(arbitration_id).from_signals(values)
        stream.counter = counter
        stream.time = time
        if booting is not None:
            stream.booting = booting
        self.counters.accepted += 1
        self._last_accepted[type(frame)] = time
        self._last_step[type(frame)] = step
        return frame

    def last_accepted(self, frame_type: type[Frame]) -> float | None:
        """Receive time of the last accepted frame of this type, None before the first."""
        return self._last_accepted.get(frame_type)

    def last_step(self, frame_type: type[Frame]) -> int | None:
        """Counter step from the previous accepted frame of this type to the last one (modulo the counter, also
        across a resync); None for the first frame and after a sender restart."""
        return self._last_step.get(frame_type)

    def _reject(self, kind: RejectKind, arbitration_id: int, detail: str) -> Rejection:
        setattr(self.counters, kind.value, getattr(self.counters, kind.value) + 1)
        return Rejection(kind, arbitration_id, detail)
