"""The feasible hip band as a map over the workspace: (lo, hi) of θ1 at any foot position by bilinear interpolation.

The policy network steers clear of the band's edges only if it can see them (docs/offline.md: on heldout-403-1 it
drifted 6° towards the knee's limit, which the DP's lattice knows and preview positions alone do not show). The band
at the preview points is wanted every control cycle; bisecting it there would cost ~100 µs, a lookup in this map
costs nanoseconds. The map is a fact of the leg: :func:`hil.leg.kinematics.hip_band` on a grid over the workspace's
bounding box, computed once per process (about 1.5 s).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from hil.leg.kinematics import foot_position, hip_band, joint_limits
from hil.leg.params import LEG, Leg

Array = NDArray[np.float64]

MAP_STEP = 0.01  # m between grid points: read within 0.004° of hip_band at the median, 4° where an edge kinks
MAP_SCAN = 64  # hip_band's scan per grid point (0.8° apart: the narrowest band of the workspace is ~2°)


@numba.njit(cache=True)
def band_at_kernel(lo, hi, x0, y0, step, x, y):
    """Bilinear (lo, hi) at (x, y) from the grid values whose band exists (weights renormalised over them, so a
    point at the workspace's edge still reads its neighbours inside); (NaN, NaN) off the grid or with none there."""
    u, v = (x - x0) / step, (y - y0) / step
    i, j = math.floor(u), math.floor(v)
    if not (0 <= i < lo.shape[0] - 1 and 0 <= j < lo.shape[1] - 1):
        return np.nan, np.nan
    fu, fv = u - i, v - j
    total, acc_lo, acc_hi = 0.0, 0.0, 0.0
    for di in range(2):
        for dj in range(2):
            w = (fu if di else 1.0 - fu) * (fv if dj else 1.0 - fv)
            if w > 0.0 and np.isfinite(lo[i + di, j + dj]):
                total += w
                acc_lo += w * lo[i + di, j + dj]
                acc_hi += w * hi[i + di, j + dj]
    if total <= 0.0:
        return np.nan, np.nan
    return acc_lo / total, acc_hi / total


@dataclass(frozen=True, eq=False)
class BandMap:
    lo: Array  # (nx, ny) rad, NaN where no hip angle reaches the point within limits
    hi: Array
    x0: float  # m, the grid's first point
    y0: float
    step: float  # m

    def at(self, X: ArrayLike) -> tuple[Array, Array]:
        """(lo, hi) at foot positions (..., 2)."""
        X = np.asarray(X, dtype=float)
        flat = X.reshape(-1, 2)
        lo, hi = np.empty(len(flat)), np.empty(len(flat))
        for n, (x, y) in enumerate(flat):
            lo[n], hi[n] = band_at_kernel(self.lo, self.hi, self.x0, self.y0, self.step, x, y)
        return lo.reshape(X.shape[:-1]), hi.reshape(X.shape[:-1])


def _workspace_box(leg: Leg) -> tuple[Array, Array]:
    """The bounding box of the foot over a 24³ grid of the joint box, one grid step wider on every side."""
    lo, hi = joint_limits(leg)
    axes = [np.linspace(lo[i], hi[i], 24) for i in range(3)]
    pts = foot_position(np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3), leg)
    return pts.min(axis=0) - MAP_STEP, pts.max(axis=0) + MAP_STEP


@functools.lru_cache(maxsize=4)
def band_map(leg: Leg = LEG) -> BandMap:
    """The leg's band map (computed on first use, then shared)."""
    box_lo, box_hi = _workspace_box(leg)
    xs = box_lo[0] + MAP_STEP * np.arange(math.ceil((box_hi[0] - box_lo[0]) / MAP_STEP) + 1)
    ys = box_lo[1] + MAP_STEP * np.arange(math.ceil((box_hi[1] - box_lo[1]) / MAP_STEP) + 1)
    lo, hi = hip_band(np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1), resolution=MAP_SCAN, leg=leg)
    return BandMap(lo=lo, hi=hi, x0=float(xs[0]), y0=float(ys[0]), step=MAP_STEP)
