"""CAN frame codec shared by the controller service and the simulated rig. dbc/eiknn_leg.dbc is the only definition.

Controller side (hil/service):
    rx, tx = FrameReceiver(CODEC, CONTROLLER), RollingCounter(CODEC.layout(ValveCommand).counter_modulus)
    can_id, data = CODEC.encode(ValveCommand(u=(u1, u2, u3), enable=True, counter=tx.next()))
    frame = rx.receive(msg.arbitration_id, msg.data, msg.timestamp, is_extended_id=msg.is_extended_id)  # or Rejection

Rig side (firmware_sim):
    rx, tx = FrameReceiver(CODEC, FIRMWARE), RollingCounter(CODEC.layout(HduDisplacement).counter_modulus)
    can_id, data = CODEC.encode(HduDisplacement(dx=(x1, x2, x3), sensor_fault=(False,) * 3, valves_active=True,
                                                counter=tx.next()))
    cmd = rx.receive(msg.arbitration_id, msg.data, msg.timestamp)  # ValveCommand | ControllerHeartbeat | Rejection

Values are SI (V, m, Pa); one RollingCounter per frame id; `rx.counters.as_dict()` for telemetry; encode raises
FrameEncodeError for a value outside the DBC range (saturate first).
"""

from hil.codec.counter import RollingCounter
from hil.codec.crc import crc8_sae_j1850, frame_crc
from hil.codec.dbc import CONTROLLER, DBC_PATH, FIRMWARE, DatabaseError
from hil.codec.frame_codec import EncodedFrame, FrameCodec, RejectedFrameError, RejectKind, default_codec
from hil.codec.frames import (
    FRAME_TYPES,
    CapPressures,
    ControllerHeartbeat,
    ControllerState,
    FirmwareState,
    FirmwareStatus,
    Frame,
    HduDisplacement,
    RodPressures,
    ValveCommand,
)
from hil.codec.layout import FrameEncodeError, LayoutError
from hil.codec.receiver import FrameReceiver, ReceiverCounters, Rejection

CODEC = default_codec()

__all__ = [
    "CODEC",
    "CONTROLLER",
    "DBC_PATH",
    "FIRMWARE",
    "FRAME_TYPES",
    "CapPressures",
    "ControllerHeartbeat",
    "ControllerState",
    "DatabaseError",
    "EncodedFrame",
    "FirmwareState",
    "FirmwareStatus",
    "Frame",
    "FrameCodec",
    "FrameEncodeError",
    "FrameReceiver",
    "HduDisplacement",
    "LayoutError",
    "ReceiverCounters",
    "RejectKind",
    "RejectedFrameError",
    "Rejection",
    "RodPressures",
    "RollingCounter",
    "ValveCommand",
    "crc8_sae_j1850",
    "frame_crc",
]
