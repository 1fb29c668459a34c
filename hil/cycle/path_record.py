"""The foot path the cycle follows, as the `/path` record: sent when it changes, never per cycle (pure).

The controller says *that* the path changed, as a value in its cycle output (:class:`PathChange`: the source it now
follows, when that source's time 0 was taken, a stream's latest target), on the few cycles where it does: the
configuration's trajectory at start, a load, a stream's new target, the motion's start after the approach, the end
of commanding. The record itself (:func:`path_record`: a few hundred points) is built from it off the cycle's
thread (hil.service.path_publisher).

The points are the cycle's own samples (``TrajectorySource.samples``, what ``at(k)`` indexes), every
``round(PATH_DT / period)``-th, so a point at time i·dt along the path is exactly the foot position the cycle asks
for at that sample: a looping open path is there and back (its samples are), a cyclic one wraps, an unlooped one
holds its last sample. A viewer takes the part ahead of a record's time ``t`` from ``t − t_start`` on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

PATH_DT = 0.02  # s between published points: the telemetry's period (20 Hz); a 4.75 s line there and back is 476
MAX_POINTS = 5000  # a longer path is published sparser (dt grows): a record stays under about 200 kB of JSON


@dataclass(frozen=True)
class PathChange:
    """The cycle's word that its path changed; ``source`` is the TrajectorySource or StreamSource it now follows."""

    source: Any
    t_start: float | None  # service time [s] of the path's sample 0 (the motion's start); None: not following it
    cycle: int
    t: float  # service time [s] of the cycle that changed it
    target: tuple[float, float] | None = None  # a stream's latest target


def path_record(change: PathChange) -> dict[str, Any]:
    """The `/path` record of ``change`` (hil.service.schemas)."""
    source = change.source
    foot = source.trajectory
    record: dict[str, Any] = {"cycle": change.cycle, "t": change.t, "name": foot.name, "source": foot.source,
                              "t_start": change.t_start}  # fmt: skip
    period = float(source.period)
    if getattr(source, "streamed", False):  # no path ahead is known: the target the foot is heading for
        return {**record, "mode": "stream", "loop": False, "dt": period, "duration": 0.0, "points": [],
                "target": None if change.target is None else list(change.target)}  # fmt: skip
    samples = source.samples
    n = len(samples)
    step = max(1, round(PATH_DT / period), math.ceil(n / MAX_POINTS))
    loop = bool(source.loop)
    return {**record, "mode": "path", "loop": loop, "dt": step * period,
            "duration": (n if loop else n - 1) * period, "points": samples[::step].tolist()}  # fmt: skip
