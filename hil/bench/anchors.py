"""Reference figures the measured ones are put beside: the paper's rate, ros2_control's default, the CAN bus limit.

The CAN limit is worked out from the CAN database (frame cycle times, one place) and the bit count of a classic
8-byte standard frame (docs/can-frames.md, "Bus load").
"""

from __future__ import annotations

from typing import Any

from hil.codec import CODEC

PAPER_RATE_HZ = 5.0  # the EIKNN paper's online control rate
ROS2_CONTROL_DEFAULT_HZ = 100.0  # controller_manager's default update_rate
CAN_BITRATE = 1_000_000  # bit/s, classic CAN
CAN_FRAME_BITS = 115  # an 8-byte standard data frame with interframe space and typical bit stuffing


def can_frames_per_s() -> float:
    """Classic CAN at 1 Mbit/s: about 8,700 8-byte frames per second."""
    return CAN_BITRATE / CAN_FRAME_BITS


def can_budget() -> dict[str, Any]:
    """Frames per control cycle and the highest control rate the bus carries.

    Frames whose DBC cycle time is the control period go once per cycle (the valve command and the three feedback
    frames, at the firmware rate = the control rate); the others (heartbeat, firmware status) at their own fixed
    rate, which takes a fixed share of the bus.
    """
    shortest = min(layout.cycle_time for layout in CODEC.layouts.values())
    per_cycle = [layout.name for layout in CODEC.layouts.values() if layout.cycle_time == shortest]
    fixed_per_s = sum(1.0 / layout.cycle_time for layout in CODEC.layouts.values() if layout.cycle_time != shortest)
    capacity = can_frames_per_s()
    return {"frames_per_cycle": len(per_cycle), "per_cycle_frames": per_cycle, "fixed_frames_per_s": fixed_per_s,
            "bus_frames_per_s": round(capacity), "max_rate_hz": round((capacity - fixed_per_s) / len(per_cycle)),
            "load_at_1khz_pct": round(100.0 * (len(per_cycle) * 1000.0 + fixed_per_s) / capacity, 1)}  # fmt: skip
