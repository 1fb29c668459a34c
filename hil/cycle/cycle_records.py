"""The cycle's records as one row of numbers in a preallocated ring, turned into the channels' dictionaries by
whoever reads them: the MCAP writer and the Zenoh publisher on their own threads, not the cycle thread.

The compiled call (:func:`hil.cycle.cycle_call.command_kernel`) writes the numbers of a cycle into its row; the
controller adds the few that come after it (the command sent, the nominal servo values after a reset) and the
non-numeric facts (state, fault, phase, counters) as a tuple. :class:`CycleRecords` is the mapping channel → record
that :class:`~hil.cycle.controller.CycleOutput` carries: a channel's dictionary is built when it is first read, so
the telemetry (decimated) builds only the cycles it publishes and the lockstep tools only the channels they read.

A row is overwritten ``capacity`` cycles later (8 s at 1 kHz, the MCAP queue's own bound): a reader that comes later
than that gets :class:`RecordsLostError` (the logger counts them as dropped), never another cycle's numbers. The cycle
marks a row as being written (its tag −1) before it writes and tags it with its cycle number after; a reader copies
the row and keeps the copy only when the tag was the cycle's before and after (one writer, any readers).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

# the row's layout: (first column, size) of each field
FIELDS: dict[str, tuple[int, int]] = {}


def _field(name: str, size: int) -> slice:
    start = sum(n for _, n in FIELDS.values())
    FIELDS[name] = (start, size)
    return slice(start, start + size)


S_MEAS, S_FILT, V_FILT, P1, P2 = (_field(n, 3) for n in ("s_meas", "s_filt", "v_filt", "p1", "p2"))
THETA, S_REF, V_REF = (_field(n, 3) for n in ("theta", "s_ref", "v_ref"))
FOOT_DESIRED, FOOT_ACTUAL = _field("foot_desired", 2), _field("foot_actual", 2)
U = _field("u", 3)
FLOW_GAIN, OFFSET, LEAKAGE = _field("flow_gain", 6), _field("velocity_offset", 3), _field("leakage_factor", 3)
POWER, ENERGY = _field("power", 15), _field("energy", 15)  # rows valve, pipe, friction, piston, drawn; per HDU
SPIKES = _field("spikes_rejected", 3)
WIDTH = sum(n for _, n in FIELDS.values())
# each field's first column, in the order above, for the compiled writer (an argument, not a global: numba would
# freeze a global's value into its cache)
COLUMNS = np.array([start for start, _ in FIELDS.values()], dtype=np.int64)
CAPACITY = 1 << 13

CHANNELS = ("/state", "/setpoint", "/command", "/foot", "/energy", "/health")
_POWER_KEYS = ("p_valve", "p_pipe", "p_fric", "p_hyd_meas", "p_drawn")
_ENERGY_KEYS = ("e_valve", "e_pipe", "e_fric", "e_hyd_meas", "e_drawn")


class RecordsLostError(Exception):
    """The cycle's row was overwritten before it was read (the reader was more than the ring behind)."""


class RecordRing:
    """``capacity`` rows of WIDTH numbers, with each row's cycle tag (−1: being written)."""

    def __init__(self, capacity: int = CAPACITY) -> None:
        self.rows = np.zeros((capacity, WIDTH))
        self.tags = np.full(capacity, -1, dtype=np.int64)
        self.capacity = capacity

    def row(self, cycle: int) -> Array:
        """The row cycle ``cycle`` writes, marked as being written."""
        slot = cycle % self.capacity
        self.tags[slot] = -1
        return self.rows[slot]

    def written(self, cycle: int) -> None:
        self.tags[cycle % self.capacity] = cycle

    def read(self, cycle: int) -> Array:
        """A copy of cycle ``cycle``'s row; RecordsLostError when it is no longer (or not yet) that cycle's."""
        slot = cycle % self.capacity
        before = int(self.tags[slot])
        row = self.rows[slot].copy()
        if before != cycle or int(self.tags[slot]) != cycle:
            raise RecordsLostError(f"the records of cycle {cycle} were overwritten before they were read")
        return row


class CycleRecords(Mapping[str, dict[str, Any]]):
    """Channel → record of one cycle (the /events channel is apart: CycleOutput.events), built on first read.

    ``facts``: what the row does not hold, in this order: enabled, phase, state, fault, fault_detail, rejected
    (the receiver's counters), degraded, degraded_causes, log_dropped, telemetry_dropped, frame_timing,
    clamped_cycles, preview, pressures_valid, path_energy (dict), following_error."""

    def __init__(self, ring: RecordRing, cycle: int, t: float, facts: tuple[Any, ...]) -> None:
        self._ring, self.cycle, self.t, self._facts = ring, cycle, t, facts
        self._row: list[float] | None = None
        self._built: dict[str, dict[str, Any]] = {}

    def __getitem__(self, channel: str) -> dict[str, Any]:
        record = self._built.get(channel)
        if record is None:
            if channel not in CHANNELS:
                raise KeyError(channel)
            record = self._built[channel] = self._build(channel)
        return record

    def __iter__(self) -> Iterator[str]:
        return iter(CHANNELS)

    def __len__(self) -> int:
        return len(CHANNELS)

    def _numbers(self) -> list[float]:
        if self._row is None:
            self._row = self._ring.read(self.cycle).tolist()
        return self._row

    def _build(self, channel: str) -> dict[str, Any]:
        r = self._numbers()
        (enabled, phase, state, fault, fault_detail, rejected, degraded, causes, log_dropped, telemetry_dropped,
         frame_timing, clamped, preview, pressures_valid, path_energy, following) = self._facts  # fmt: skip
        base: dict[str, Any] = {"cycle": self.cycle, "t": self.t}
        if channel == "/state":
            return {**base, "s_meas": r[S_MEAS], "s_filt": r[S_FILT], "v_filt": r[V_FILT], "p1": r[P1], "p2": r[P2]}
        if channel == "/setpoint":
            return {**base, "theta": r[THETA], "s_ref": r[S_REF], "v_ref": r[V_REF], "foot_desired": r[FOOT_DESIRED]}
        if channel == "/command":
            gains = r[FLOW_GAIN]
            return {**base, "u": r[U], "enabled": enabled, "flow_gain_extend": gains[:3],
                    "flow_gain_retract": gains[3:], "velocity_offset": r[OFFSET],
                    "leakage_factor": r[LEAKAGE]}  # fmt: skip
        if channel == "/foot":
            return {**base, "desired": r[FOOT_DESIRED], "actual": r[FOOT_ACTUAL], "tracking": phase == "track",
                    "phase": phase}  # fmt: skip
        if channel == "/energy":
            power, energy = r[POWER], r[ENERGY]
            fields = {k: power[3 * i : 3 * i + 3] for i, k in enumerate(_POWER_KEYS)}
            fields.update({k: energy[3 * i : 3 * i + 3] for i, k in enumerate(_ENERGY_KEYS)})
            return {**base, **fields, "pressures_valid": pressures_valid, **path_energy}
        return {**base, "state": state, "fault": fault, "fault_detail": fault_detail, "rejected": rejected,
                "degraded": degraded, "degraded_causes": causes, "log_dropped": log_dropped,
                "telemetry_dropped": telemetry_dropped, "spikes_rejected": [int(n) for n in r[SPIKES]],
                "frame_timing": frame_timing, "following_error": following, "clamped_cycles": clamped,
                "preview": preview}  # fmt: skip
