"""Where the desired foot position comes from, sampled once at the control rate so a cycle only indexes an array.

Looping: a cyclic trajectory (the gait) wraps around; a non-cyclic one (a Table-8 line, a file) is played forward and
then backward, so the foot never jumps from the end back to the start.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from hil.leg.params import LEG, Leg
from hil.trajectory import FootTrajectory, quintic_line, random_piecewise, read_trajectory_csv, swing_gait
from hil.trajectory.excite import excite_path

if TYPE_CHECKING:  # the service's settings type, named in a signature only
    from hil.eiknn.start_search import StartChoice
    from hil.eiknn.trim_search import AccelTrim
    from hil.service.config import TrajectorySettings

Array = NDArray[np.float64]
TABLE8_DURATION = 2.0  # s per pass of a Table-8 line when the configuration gives none


def build_trajectory(settings: TrajectorySettings, leg: Leg = LEG) -> FootTrajectory:
    """The foot trajectory the configuration names, checked on ``leg`` (raises TrajectoryError / ValueError with the
    reason)."""
    kind = settings.kind
    if kind == "table8":
        duration = TABLE8_DURATION if settings.duration is None else settings.duration
        return quintic_line(settings.start, settings.end, duration, name="table8", source="table8")
    if kind == "gait":  # its default period is the one within the HDU limits (a 2 s gait is not)
        return swing_gait(leg=leg) if settings.duration is None else swing_gait(period=settings.duration, leg=leg)
    if kind == "excite":  # for identification (hil identify); its default lasts EXCITE_DURATION
        return excite_path(leg=leg) if settings.duration is None else excite_path(settings.duration, leg=leg)
    if kind == "random":
        return random_piecewise(np.random.default_rng(settings.seed), name=f"random-{settings.seed}", leg=leg)
    if kind == "file":
        assert settings.path is not None  # the configuration requires it
        return read_trajectory_csv(settings.path, leg=leg)
    raise ValueError(f"trajectory.kind {kind!r}: expected table8, gait, excite, random or file")


@dataclass
class TrajectorySource:
    """Desired foot positions at the control rate: ``at(k)`` for cycle k counted from the start of the motion."""

    trajectory: FootTrajectory
    period: float
    loop: bool
    start_choice: StartChoice | None = None  # the policy network's start chosen for this path (hil.service.path_start)
    accel_trim: AccelTrim | None = None  # its acceleration trim along the pass (set_trim)

    def __post_init__(self) -> None:
        self._trims: list[float] | None = None
        n = max(2, int(np.floor(self.trajectory.duration / self.period)) + 1)
        self.samples: Array = self.trajectory.position(np.arange(n) * self.period)
        if self.loop and self.trajectory.cyclic:
            if np.allclose(self.samples[0], self.samples[-1]):
                self.samples = self.samples[:-1]  # the wrap-around supplies the repeated point
        elif self.loop:
            self.samples = np.concatenate([self.samples, self.samples[-2:0:-1]])  # forward, then back

    @property
    def start(self) -> Array:
        return self.samples[0]

    @property
    def start_theta1(self) -> float | None:
        """The hip angle the solver starts this path at (None: the start network's guess)."""
        return None if self.start_choice is None else self.start_choice.theta1

    def set_trim(self, trim: AccelTrim | None, per_sample: Array | None = None) -> None:
        """Trim the policy network along this path: ``per_sample`` (len(samples),) rad/s², the trim at each sample's
        time along the pass (hil.service.path_start); None: no trim."""
        if trim is not None and (per_sample is None or len(per_sample) != len(self.samples)):
            raise ValueError(f"a trim needs one value per sample ({len(self.samples)})")
        self.accel_trim = trim
        self._trims = None if trim is None else [float(v) for v in per_sample]  # type: ignore[union-attr]

    def trim(self, k: int) -> float:
        """The policy network's acceleration trim (rad/s²) at sample k, as ``at`` plays the path (0: none)."""
        trims = self._trims
        if trims is None:
            return 0.0
        n = len(trims)
        return trims[k % n] if self.loop else trims[min(max(k, 0), n - 1)]

    @property
    def travel(self) -> Array:
        """Peak-to-peak foot travel (m): the denominator of the % tracking error."""
        return self.trajectory.travel

    def holds(self, k: int) -> bool:
        """Sample k is past the end of a non-looping path: the leg holds its last point."""
        return not self.loop and k >= len(self.samples)

    def preview(self, k: int, offsets: tuple[float, ...]) -> Array | None:
        """The desired foot at ``offsets`` (s) after sample k, (m, 2), as ``at`` plays the path (looped, or held
        at its end); None when there are no offsets."""
        if not offsets:
            return None
        steps = getattr(self, "_preview_steps", None)
        if steps is None or steps[0] != offsets:
            steps = (offsets, np.rint(np.asarray(offsets) / self.period).astype(np.int64))
            self._preview_steps = steps
        index = k + steps[1]
        n = len(self.samples)
        return self.samples[index % n if self.loop else np.clip(index, 0, n - 1)]

    def at(self, k: int) -> Array:
        n = len(self.samples)
        if self.loop:
            return self.samples[k % n]
        return self.samples[min(max(k, 0), n - 1)]
