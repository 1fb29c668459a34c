"""The records' ring: a cycle's row read back as its channels, and a reader that comes later than the ring holds
gets RecordsLostError, never another cycle's numbers."""

from __future__ import annotations

import pytest

from hil.cycle import cycle_records
from hil.cycle.cycle_records import CycleRecords, RecordRing, RecordsLostError

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

FACTS = (True, "track", "active", None, "", {"accepted": 3}, False, [], 0, 0, "counter", 0, "path", True, {}, 1e-4)


def test_a_row_is_read_back_as_the_cycles_channels_and_an_overwritten_one_is_lost() -> None:
    ring = RecordRing(capacity=4)
    records = []
    for cycle in range(6):
        row = ring.row(cycle)
        row[:] = cycle
        row[cycle_records.U] = (0.1 * cycle, 0.2, 0.3)
        ring.written(cycle)
        records.append(CycleRecords(ring, cycle, cycle * 1e-3, FACTS))
    latest = records[5]
    assert latest["/command"]["u"] == [0.5, 0.2, 0.3] and latest["/command"]["enabled"] is True
    assert latest["/state"] == {"cycle": 5, "t": 5e-3, "s_meas": [5.0] * 3, "s_filt": [5.0] * 3,
                                "v_filt": [5.0] * 3, "p1": [5.0] * 3, "p2": [5.0] * 3}  # fmt: skip
    assert latest["/health"]["spikes_rejected"] == [5, 5, 5] and latest["/health"]["following_error"] == 1e-4
    assert list(latest) == list(cycle_records.CHANNELS) and len(latest) == 6
    with pytest.raises(RecordsLostError):
        records[1]["/state"]  # its row now holds cycle 5's numbers
    ring.row(6)  # being written: not yet cycle 6's, and no longer cycle 2's
    with pytest.raises(RecordsLostError):
        records[2]["/foot"]
    with pytest.raises(KeyError):
        latest["/nonsense"]
