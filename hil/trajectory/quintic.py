"""Rest-to-rest quintic (minimum-jerk) timing, s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ (docs/model.md §6 #31), and trajectories made
of such segments: straight lines between via points, the foot at rest at every via point.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from hil.trajectory.foot import Array, FootTrajectory, Source, TrajectoryError

# peak |ds/dτ| and |d²s/dτ²| of the quintic law: 15/8 at τ = 1/2, 10/√3 at τ = (3 ∓ √3)/6
QUINTIC_PEAK_RATE = 15.0 / 8.0
QUINTIC_PEAK_CURVATURE = 10.0 / np.sqrt(3.0)


def quintic_scaling(tau: ArrayLike) -> tuple[Array, Array, Array]:
    """(s, ds/dτ, d²s/dτ²) of the rest-to-rest quintic at τ ∈ [0, 1] (clipped outside)."""
    tau = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    s = tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))
    ds = 30.0 * tau**2 * (1.0 - tau) ** 2
    dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau)
    return s, ds, dds


def segment_times(durations: Sequence[float], dt: float) -> tuple[Array, Array]:
    """Node times of consecutive segments, each split into equal steps ≤ dt; and each node's segment index.

    Every segment boundary is a node, so no node interval straddles two quintic pieces (exact evaluation).
    """
    times = [np.zeros(1)]
    owner = [np.zeros(1, dtype=np.intp)]
    start = 0.0
    for k, d in enumerate(durations):
        n = max(1, int(np.ceil(d / dt - 1e-9)))
        times.append(start + d * np.arange(1, n + 1) / n)
        owner.append(np.full(n, k, dtype=np.intp))
        start += d
    return np.concatenate(times), np.concatenate(owner)


def quintic_path(
    points: ArrayLike,
    durations: Sequence[float],
    dt: float = 1e-3,
    name: str = "path",
    source: Source = "random",
    cyclic: bool = False,
) -> FootTrajectory:
    """Straight segments through ``points`` (M, 2), segment k taking ``durations[k]`` s with quintic timing."""
    P = np.asarray(points, dtype=float)
    D = np.asarray(durations, dtype=float)
    if P.ndim != 2 or P.shape[1] != 2 or len(P) < 2:
        raise TrajectoryError(f"trajectory {name!r}: need at least two (x, y) points, got shape {P.shape}")
    if D.shape != (len(P) - 1,) or not np.all(D > 0.0):
        raise TrajectoryError(f"trajectory {name!r}: need {len(P) - 1} positive segment durations, got {D}")
    if not dt > 0.0:
        raise TrajectoryError(f"trajectory {name!r}: dt must be > 0, got {dt}")
    t, k = segment_times(list(D), dt)
    starts = np.concatenate(([0.0], np.cumsum(D)[:-1]))
    # the first node belongs to segment 0 at τ = 0; the others to their segment at τ ∈ (0, 1]
    tau = np.clip((t - starts[k]) / D[k], 0.0, 1.0)
    s, ds, dds = quintic_scaling(tau)
    delta = (P[1:] - P[:-1])[k]
    X = P[k] + s[:, None] * delta
    X_dot = (ds / D[k])[:, None] * delta
    X_ddot = (dds / D[k] ** 2)[:, None] * delta
    X[-1] = P[-1]  # exact end point (no rounding), so a closed path closes exactly
    return FootTrajectory(name=name, source=source, t=t, X=X, X_dot=X_dot, X_ddot=X_ddot, cyclic=cyclic)


def quintic_line(
    start: ArrayLike,
    end: ArrayLike,
    duration: float,
    dt: float = 1e-3,
    name: str = "line",
    source: Source = "table8",
) -> FootTrajectory:
    """A straight rest-to-rest line from ``start`` to ``end`` (m) in ``duration`` s, nodes every ``dt``."""
    return quintic_path(np.stack([np.asarray(start, float), np.asarray(end, float)]), [duration], dt, name, source)
