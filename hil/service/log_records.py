"""A service log's records as the tools read them: every file of a run per channel, fields as arrays, the phases.

Shared by `hil report` (its text and its plots), `hil view LOG.mcap` and `hil identify`: one reader, finished and
unfinished (crashed) files alike.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hil.cli import UsageError
from hil.service.mcap_log import MAGIC, read_log

Records = list[tuple[int, dict[str, Any]]]
Log = dict[str, Records]


def load(paths: list[Path]) -> Log:
    """The records of all files, per channel, in log-time order."""
    merged: Log = {}
    for path in paths:
        if not path.is_file():
            raise UsageError(f"{path}: no such file; give the .mcap files of a run (see the service's log folder)")
        with open(path, "rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                raise UsageError(f"{path}: not an MCAP file (no MCAP magic at the start)")
        for channel, records in read_log(path).items():
            merged.setdefault(channel, []).extend(records)
    for records in merged.values():
        records.sort(key=lambda r: r[0])
    return merged


def column(records: Records, field: str) -> np.ndarray:
    """A field of every record as a float array (None, the JSON form of NaN, becomes NaN)."""
    return np.array([[np.nan if v is None else v for v in np.atleast_1d(r.get(field, np.nan))]
                     for _, r in records], dtype=float)  # fmt: skip


def times(records: Records, t0: int) -> np.ndarray:
    """Log times of the records in s since ``t0`` (ns)."""
    return (np.array([t for t, _ in records], dtype=np.int64) - t0) / 1e9


def foot_phases(foot: Records) -> tuple[np.ndarray, np.ndarray]:
    """(approach, tracking) masks of the /foot records: the move to the path's start (approach, settle) and the
    following of it. The distance from the path's start while nothing is commanded (hold) is neither: that was a
    320 mm "peak" at t = 0 of a demo log. Logs without ``phase`` go by ``tracking``; without it either, every record
    counts as tracking."""
    phase = [r.get("phase") for _, r in foot]
    tracking = np.array([p == "track" if p is not None else bool(r.get("tracking", True))
                         for p, (_, r) in zip(phase, foot, strict=True)], dtype=bool)  # fmt: skip
    approach = np.array([p in ("approach", "settle") for p in phase], dtype=bool)
    return approach, tracking
