"""A desired foot trajectory X_d(t) in the hip frame: the input of every IK method (DP, EIKNN, baselines).

The trajectory is stored as nodes (t_k, X_k, Ẋ_k, Ẍ_k) and evaluated between nodes by quintic Hermite
interpolation, which matches position, velocity and acceleration at both ends of every interval. A quintic Hermite
interval reproduces any polynomial of degree ≤ 5 exactly, so:
- trajectories built from quintic segments (Table-8 lines, random piecewise paths, the swing gait) are evaluated
  *analytically*: their nodes carry the exact derivatives and every node interval lies inside one quintic piece;
- trajectories from measured or file data get their node derivatives from a C² cubic spline (not-a-knot, or
  periodic when ``cyclic``), and then the interpolant *is* that spline (a cubic is a quintic).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline

Array = NDArray[np.float64]
Source = Literal["table8", "random", "heldout", "gait", "excite", "file"]
SOURCES: tuple[str, ...] = ("table8", "random", "heldout", "gait", "excite", "file")


class TrajectoryError(ValueError):
    """A foot trajectory that cannot be used; the message says where and what to do."""


def _spline_derivatives(t: Array, X: Array, cyclic: bool) -> tuple[Array, Array]:
    if len(t) == 2:
        # two nodes: a straight line at constant speed is the only honest reading
        v = np.repeat((X[1:] - X[:1]) / (t[1] - t[0]), 2, axis=0)
        return v, np.zeros_like(X)
    bc = "periodic" if cyclic else "not-a-knot"
    if cyclic:
        X = np.concatenate([X[:-1], X[:1]])  # the spline wants the end bit-equal to the start
    if len(t) == 3 and not cyclic:
        bc = "natural"
    spline = CubicSpline(t, X, axis=0, bc_type=bc)
    return spline(t, 1), spline(t, 2)


@dataclass(frozen=True, eq=False)
class FootTrajectory:
    """Desired foot positions ``X`` (N, 2) m at times ``t`` (N,) s, strictly increasing from 0.

    ``X_dot`` and ``X_ddot`` are the node velocities and accelerations; leave them None for sampled data (they are
    then taken from a cubic spline, see the module docstring). ``cyclic`` trajectories repeat with period
    ``duration`` (their last node equals the first); others hold their end points outside [0, duration].
    """

    name: str
    source: Source
    t: Array
    X: Array
    X_dot: Array | None = None
    X_ddot: Array | None = None
    cyclic: bool = False
    _v: Array = field(init=False, repr=False)
    _a: Array = field(init=False, repr=False)

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=float)
        X = np.asarray(self.X, dtype=float)
        if self.source not in SOURCES:
            raise TrajectoryError(f"trajectory {self.name!r}: source must be one of {SOURCES}, got {self.source!r}")
        if t.ndim != 1 or X.shape != (len(t), 2):
            raise TrajectoryError(f"trajectory {self.name!r}: need t (N,) and X (N, 2), got {t.shape} and {X.shape}")
        if len(t) < 2:
            raise TrajectoryError(f"trajectory {self.name!r}: need at least 2 samples, got {len(t)}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(X))):
            raise TrajectoryError(f"trajectory {self.name!r}: t and X must be finite numbers")
        if t[0] != 0.0 or np.any(np.diff(t) <= 0.0):
            raise TrajectoryError(f"trajectory {self.name!r}: t must start at 0 and increase strictly")
        if self.cyclic and not np.allclose(X[0], X[-1], atol=1e-9):
            raise TrajectoryError(f"trajectory {self.name!r}: a cyclic trajectory must end where it starts")
        if self.X_dot is None or self.X_ddot is None:
            v, a = _spline_derivatives(t, X, self.cyclic)
        else:
            v, a = np.asarray(self.X_dot, dtype=float), np.asarray(self.X_ddot, dtype=float)
            if v.shape != X.shape or a.shape != X.shape:
                raise TrajectoryError(f"trajectory {self.name!r}: X_dot and X_ddot must have the shape of X")
        for name, value in (("t", t), ("X", X), ("_v", v), ("_a", a)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "X_dot", v)
        object.__setattr__(self, "X_ddot", a)

    # ---- size -------------------------------------------------------------------------------------------------
    @property
    def duration(self) -> float:
        return float(self.t[-1])

    @property
    def travel(self) -> Array:
        """Peak-to-peak foot travel in x and y (m): the denominator of the paper's % error (Table 7)."""
        return np.ptp(self.X, axis=0)

    def __len__(self) -> int:
        return len(self.t)

    # ---- evaluation -------------------------------------------------------------------------------------------
    def _local(self, t: ArrayLike) -> tuple[Array, Array, Array, NDArray[np.bool_]]:
        """Interval index, local time and interval length for query times; mask of times held at an end."""
        tq = np.asarray(t, dtype=float)
        T = self.duration
        if self.cyclic:
            tq = np.mod(tq, T)
            held = np.zeros(tq.shape, dtype=bool)
        else:
            held = (tq < 0.0) | (tq > T)
            tq = np.clip(tq, 0.0, T)
        i = np.clip(np.searchsorted(self.t, tq, side="right") - 1, 0, len(self.t) - 2)
        h = self.t[i + 1] - self.t[i]
        return i, tq - self.t[i], h, held

    def _coefficients(self, i: Array, h: Array) -> tuple[Array, ...]:
        """Quintic Hermite coefficients c0..c5 (in local time u = t − t_i) of the intervals i, each (..., 2)."""
        h = h[..., None]
        p0, p1 = self.X[i], self.X[i + 1]
        v0, v1 = self._v[i], self._v[i + 1]
        a0, a1 = self._a[i], self._a[i + 1]
        dp = p1 - p0
        c3 = (20 * dp - (8 * v1 + 12 * v0) * h - (3 * a0 - a1) * h * h) / (2 * h**3)
        c4 = (-30 * dp + (14 * v1 + 16 * v0) * h + (3 * a0 - 2 * a1) * h * h) / (2 * h**4)
        c5 = (12 * dp - 6 * (v1 + v0) * h - (a0 - a1) * h * h) / (2 * h**5)
        return p0, v0, a0 / 2, c3, c4, c5

    def position(self, t: ArrayLike) -> Array:
        """X_d(t), m, shape (..., 2) for t of shape (...)."""
        i, u, h, _ = self._local(t)
        c0, c1, c2, c3, c4, c5 = self._coefficients(i, h)
        u = u[..., None]
        return c0 + u * (c1 + u * (c2 + u * (c3 + u * (c4 + u * c5))))

    def velocity(self, t: ArrayLike) -> Array:
        """Ẋ_d(t), m/s; zero where a non-cyclic trajectory holds its end point."""
        i, u, h, held = self._local(t)
        _, c1, c2, c3, c4, c5 = self._coefficients(i, h)
        u = u[..., None]
        v = c1 + u * (2 * c2 + u * (3 * c3 + u * (4 * c4 + u * 5 * c5)))
        return np.where(held[..., None], 0.0, v)

    def acceleration(self, t: ArrayLike) -> Array:
        """Ẍ_d(t), m/s²; zero where a non-cyclic trajectory holds its end point."""
        i, u, h, held = self._local(t)
        _, _, c2, c3, c4, c5 = self._coefficients(i, h)
        u = u[..., None]
        a = 2 * c2 + u * (6 * c3 + u * (12 * c4 + u * 20 * c5))
        return np.where(held[..., None], 0.0, a)

    # ---- resampling -------------------------------------------------------------------------------------------
    def at_times(self, t: ArrayLike, name: str | None = None) -> FootTrajectory:
        """The same motion on new node times (must start at 0 and end at ``duration``)."""
        t = np.asarray(t, dtype=float)
        return FootTrajectory(
            name=self.name if name is None else name,
            source=self.source,
            t=t,
            X=self.position(t),
            X_dot=self.velocity(t),
            X_ddot=self.acceleration(t),
            cyclic=self.cyclic,
        )

    def resample(self, n_nodes: int) -> FootTrajectory:
        """``n_nodes`` equally spaced nodes over [0, duration] (the DP's node grid, e.g. N = 125)."""
        if n_nodes < 2:
            raise TrajectoryError(f"trajectory {self.name!r}: resample needs n_nodes ≥ 2, got {n_nodes}")
        return self.at_times(np.linspace(0.0, self.duration, n_nodes))

    def resample_dt(self, dt: float) -> FootTrajectory:
        """Nodes every ``dt`` seconds from 0; the last node is ``duration`` (a shorter last step if dt ∤ duration)."""
        if not dt > 0.0:
            raise TrajectoryError(f"trajectory {self.name!r}: resample_dt needs dt > 0, got {dt}")
        n = int(np.floor(self.duration / dt + 1e-9))
        t = np.arange(n + 1) * dt
        if self.duration - t[-1] > 1e-9 * dt:
            t = np.append(t, self.duration)
        else:
            t[-1] = self.duration
        return self.at_times(t)
