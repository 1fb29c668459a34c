"""The decoded frames: small frozen dataclasses in SI units, one per DBC message.

Field <-> signal names are the only thing written here; bit layout, scaling and ranges come from the DBC. Index i of a
3-tuple is HDU i+1 (hip, knee, ankle), as everywhere in the project. The state enums are built from the DBC's VAL_
tables, so their names and numbers are the DBC's.
"""

from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntEnum
from typing import ClassVar, Self

from hil.codec.dbc import default_database

Vec3 = tuple[float, float, float]


def _state_enum(enum_name: str, message: str) -> type[IntEnum]:
    choices = default_database().get_message_by_name(message).get_signal_by_name("State").choices or {}
    return IntEnum(enum_name, {str(label): int(value) for value, label in choices.items()})  # type: ignore[return-value]


FirmwareState = _state_enum("FirmwareState", "FW_STATUS")  # IDLE, ACTIVE, SAFE_STOP, FAULT
# UNCONFIGURED, INACTIVE, ACTIVE, FAULT, SHUTTING_DOWN
ControllerState = _state_enum("ControllerState", "CTRL_HEARTBEAT")


@dataclass(frozen=True, slots=True)
class ValveCommand:
    """Controller -> rig, every control cycle. u: valve commands (V); enable=False holds the null command."""

    MESSAGE: ClassVar[str] = "VALVE_CMD"
    SIGNALS: ClassVar[tuple[str, ...]] = ("Counter", "Enable", "ValveCmd1", "ValveCmd2", "ValveCmd3")
    u: Vec3
    enable: bool
    counter: int

    def to_signals(self) -> dict[str, float]:
        u = self.u
        return {
            "Counter": self.counter, "Enable": int(self.enable),
            "ValveCmd1": u[0], "ValveCmd2": u[1], "ValveCmd3": u[2],
        }  # fmt: skip

    @classmethod
    def from_signals(cls, s: Mapping[str, float]) -> Self:
        return cls(
            u=(float(s["ValveCmd1"]), float(s["ValveCmd2"]), float(s["ValveCmd3"])),
            enable=bool(s["Enable"]),
            counter=int(s["Counter"]),
        )


@dataclass(frozen=True, slots=True)
class HduDisplacement:
    """Rig -> controller, every control cycle. dx: piston displacements s - L0 (m); sensor_fault: value not valid."""

    MESSAGE: ClassVar[str] = "HDU_DISPLACEMENT"
    SIGNALS: ClassVar[tuple[str, ...]] = (
        "Counter", "SensorFault1", "SensorFault2", "SensorFault3", "ValvesActive",
        "Displacement1", "Displacement2", "Displacement3",
    )  # fmt: skip
    dx: Vec3
    sensor_fault: tuple[bool, bool, bool]
    valves_active: bool
    counter: int

    def to_signals(self) -> dict[str, float]:
        dx, f = self.dx, self.sensor_fault
        return {
            "Counter": self.counter,
            "SensorFault1": int(f[0]), "SensorFault2": int(f[1]), "SensorFault3": int(f[2]),
            "ValvesActive": int(self.valves_active),
            "Displacement1": dx[0], "Displacement2": dx[1], "Displacement3": dx[2],
        }  # fmt: skip

    @classmethod
    def from_signals(cls, s: Mapping[str, float]) -> Self:
        return cls(
            dx=(float(s["Displacement1"]), float(s["Displacement2"]), float(s["Displacement3"])),
            sensor_fault=(bool(s["SensorFault1"]), bool(s["SensorFault2"]), bool(s["SensorFault3"])),
            valves_active=bool(s["ValvesActive"]),
            counter=int(s["Counter"]),
        )


@dataclass(frozen=True, slots=True)
class CapPressures:
    """Rig -> controller, every control cycle. p1: cap-side chamber pressures (Pa)."""

    MESSAGE: ClassVar[str] = "HDU_PRESSURE_CAP"
    SIGNALS: ClassVar[tuple[str, ...]] = ("Counter", "PressureCap1", "PressureCap2", "PressureCap3")
    p1: Vec3
    counter: int

    def to_signals(self) -> dict[str, float]:
        p = self.p1
        return {"Counter": self.counter, "PressureCap1": p[0], "PressureCap2": p[1], "PressureCap3": p[2]}

    @classmethod
    def from_signals(cls, s: Mapping[str, float]) -> Self:
        p1 = (float(s["PressureCap1"]), float(s["PressureCap2"]), float(s["PressureCap3"]))
        return cls(p1=p1, counter=int(s["Counter"]))


@dataclass(frozen=True, slots=True)
class RodPressures:
    """Rig -> controller, every control cycle. p2: rod-side chamber pressures (Pa)."""

    MESSAGE: ClassVar[str] = "HDU_PRESSURE_ROD"
    SIGNALS: ClassVar[tuple[str, ...]] = ("Counter", "PressureRod1", "PressureRod2", "PressureRod3")
    p2: Vec3
    counter: int

    def to_signals(self) -> dict[str, float]:
        p = self.p2
        return {"Counter": self.counter, "PressureRod1": p[0], "PressureRod2": p[1], "PressureRod3": p[2]}

    @classmethod
    def from_signals(cls, s: Mapping[str, float]) -> Self:
        p2 = (float(s["PressureRod1"]), float(s["PressureRod2"]), float(s["PressureRod3"]))
        return cls(p2=p2, counter=int(s["Counter"]))


@dataclass(frozen=True, slots=True)
class FirmwareStatus:
    """Rig -> controller, heartbeat. rejected_*: the firmware's rejected command frames by kind, modulo 256."""

    MESSAGE: ClassVar[str] = "FW_STATUS"
    SIGNALS: ClassVar[tuple[str, ...]] = (
        "Counter", "State", "Booting", "FaultCmdTimeout", "FaultCmdInvalid", "FaultSensor", "FaultOverPressure",
        "RejectedUnknownId", "RejectedLength", "RejectedChecksum", "RejectedRepeat", "RejectedRange",
    )  # fmt: skip
    state: IntEnum  # a FirmwareState
    booting: bool
    fault_cmd_timeout: bool
    fault_cmd_invalid: bool
    fault_sensor: bool
    fault_over_pressure: bool
    rejected_unknown_id: int
    rejected_length: int
    rejected_checksum: int
    rejected_repeat: int
    rejected_range: int
    counter: int

    def to_signals(self) -> dict[str, float]:
        return {
            "Counter": self.counter, "State": int(self.state), "Booting": int(self.booting),
            "FaultCmdTimeout": int(self.fault_cmd_timeout), "FaultCmdInvalid": int(self.fault_cmd_invalid),
            "FaultSensor": int(self.fault_sensor), "FaultOverPressure": int(self.fault_over_pressure),
            "RejectedUnknownId": self.rejected_unknown_id, "RejectedLength": self.rejected_length,
            "RejectedChecksum": self.rejected_checksum, "RejectedRepeat": self.rejected_repeat,
            "RejectedRange": self.rejected_range,
        }  # fmt: skip

    @classmethod
    def from_signals(cls, s: Mapping[str, float]) -> Self:
        return cls(
            state=FirmwareState(int(s["State"])),
            booting=bool(s["Booting"]),
            fault_cmd_timeout=bool(s["FaultCmdTimeout"]),
            fault_cmd_invalid=bool(s["FaultCmdInvalid"]),
            fault_sensor=bool(s["FaultSensor"]),
            fault_over_pressure=bool(s["FaultOverPressure"]),
            rejected_unknown_id=int(s["RejectedUnknownId"]),
            rejected_length=int(s["RejectedLength"]),
            rejected_checksum=int(s["RejectedChecksum"]),
            rejected_repeat=int(s["RejectedRepeat"]),
            rejected_range=int(s["RejectedRange"]),
            counter=int(s["Counter"]),
        )


@dataclass(frozen=True, slots=True)
class ControllerHeartbeat:
    """Controller -> rig, heartbeat. state: a ControllerState (lifecycle)."""

    MESSAGE: ClassVar[str] = "CTRL_HEARTBEAT"
    SIGNALS: ClassVar[tuple[str, ...]] = ("Counter", "State", "Booting")
    state: IntEnum  # a ControllerState
    booting: bool
    counter: int

    def to_signals(self) -> dict[str, float]:
        return {"Counter": self.counter, "State": int(self.state), "Booting": int(self.booting)}

    @classmethod
    def from_signals(cls, s: Mapping[str, float]) -> Self:
        return cls(state=ControllerState(int(s["State"])), booting=bool(s["Booting"]), counter=int(s["Counter"]))


Frame = ValveCommand | HduDisplacement | CapPressures | RodPressures | FirmwareStatus | ControllerHeartbeat
FRAME_TYPES: tuple[type[Frame], ...] = (
    ValveCommand, HduDisplacement, CapPressures, RodPressures, FirmwareStatus, ControllerHeartbeat,
)  # fmt: skip
