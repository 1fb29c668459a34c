"""The policy network (beyond the paper): the hip rate from the leg's posture and a preview of the path ahead.

The paper's network sees (X_{k−1}, X_k) and answers a pose; the minimum-energy hip angle depends on the posture the
leg is in and on the path ahead (docs/offline.md), so this one sees

    posture   θ1 of the previous step and its realised rate θ̇1,
    target    X_k and the foot velocity (X_k − X_{k−1})/T,
    preview   X(t_k + o_i) − X_k for the model's offsets o_i (s),

and answers the hip acceleration θ̈1 to take now (rad/s²): θ1_k = θ1_{k−1} + T·(θ̇1 + T·θ̈1), after which exact
closure does what it does for the paper's network (HDU speed projection, band clamp, IK case 1). An acceleration,
because that is the lattice DP's control (a* of hil.dp.policy, its labels): the DP's policy executed this way every
1 ms reaches its optimum within 1-3 %, while executing its rates instead chatters between lattice velocities
(+20 % on heldout-403-1); and one network serves every control period. Before the first step there is no posture:
a second, small network (the start network) picks θ1_0 from X_0 and the preview, as the DP's free start.

Without a preview (a streamed target) the preview is extrapolated from the foot velocity (X_k + o_i·Ẋ_k): the
posture-only form; :attr:`PolicyNet` users read ``EiknnSolver.preview_active`` to say so.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hil.leg.band_map import BandMap

Array = NDArray[np.float64]

POSTURE = ("theta1", "theta1_rate")
TARGET = ("x", "y", "vx", "vy")


def feature_names(offsets: tuple[float, ...], band: bool = False) -> list[str]:
    names = [*POSTURE, *TARGET] + [f"{axis}{o * 1e3:+.0f}ms" for o in offsets for axis in ("dx", "dy")]
    if band:
        names += [f"{edge}{o * 1e3:+.0f}ms" for o in (0.0, *offsets) for edge in ("above_lo", "below_hi")]
    return names


def start_feature_names(offsets: tuple[float, ...]) -> list[str]:
    return ["x", "y"] + [f"{axis}{o * 1e3:+.0f}ms" for o in offsets for axis in ("dx", "dy")]


@dataclass(frozen=True)
class Mlp:
    """tanh hidden layers, linear output; inputs scaled from [lo, hi] to [−1, 1], the output from [−1, 1] to
    [out_lo, out_hi]."""

    weights: tuple[Array, ...]  # W1 (h1, n), W2 (h2, h1), ..., W_out (1, h_last)
    biases: tuple[Array, ...]
    in_lo: Array
    in_hi: Array
    out_lo: float
    out_hi: float

    @property
    def n_in(self) -> int:
        return int(self.weights[0].shape[1])

    @property
    def hidden(self) -> list[int]:
        return [int(w.shape[0]) for w in self.weights[:-1]]

    def __call__(self, inputs: ArrayLike) -> Array:
        """(..., n) → (...,)."""
        a = 2.0 * (np.asarray(inputs, dtype=float) - self.in_lo) / (self.in_hi - self.in_lo) - 1.0
        for W, b in zip(self.weights[:-1], self.biases[:-1], strict=True):
            a = np.tanh(a @ W.T + b)
        y = (a @ self.weights[-1].T + self.biases[-1])[..., 0]
        return self.out_lo + 0.5 * (y + 1.0) * (self.out_hi - self.out_lo)


@dataclass(frozen=True)
class PolicyNet:
    """The policy network, its start network, the preview offsets (s) and where they came from."""

    policy: Mlp  # features (feature_names) → θ̈1 rad/s²
    start: Mlp  # start features (start_feature_names) → θ1_0 rad
    offsets: tuple[float, ...]
    band: bool = False  # the policy also sees θ1's distance to the feasible band's edges (band_distances)
    provenance: dict[str, Any] = field(default_factory=dict)
    trained_leg: str | None = None  # the leg digest its model file records (None: not from a file, or none there)

    kind = "policy"

    @property
    def preview_horizon(self) -> float:
        return max(self.offsets, default=0.0)

    @property
    def hidden(self) -> list[int]:
        return self.policy.hidden


def preview_displacements(X: Array, V: Array, preview: Array | None, offsets: tuple[float, ...]) -> Array:
    """X(t + o_i) − X(t) (n, m, 2) from a preview (n, m, 2), or extrapolated o_i·Ẋ when there is none."""
    o = np.asarray(offsets, dtype=float)
    if preview is None:
        return V[:, None, :] * o[None, :, None]
    return np.asarray(preview, dtype=float) - X[:, None, :]


def features(theta1: Array, rate: Array, X: Array, V: Array, ahead: Array, band: BandMap | None = None) -> Array:
    """Policy inputs (n, 6 + 2m [+ 2 + 2m]) from θ1 (n,), θ̇1 (n,), X (n, 2), Ẋ (n, 2) and preview displacements
    (n, m, 2), and with a band map the band distances."""
    n = len(theta1)
    parts = [np.stack([theta1, rate], axis=1), X, V, ahead.reshape(n, -1)]
    if band is not None:
        parts.append(band_distances(band, theta1, X, ahead))
    return np.concatenate(parts, axis=1)


def band_distances(band: BandMap, theta1: Array, X: Array, ahead: Array) -> Array:
    """θ1 − lo and hi − θ1 (n, 2 + 2m) of the feasible band at X_k and at each preview point X_k + ahead_i; 0 where
    the map has no band there (off the workspace), as the compiled step does."""
    points = np.concatenate([X[:, None, :], X[:, None, :] + ahead], axis=1)
    lo, hi = band.at(points)
    d = np.stack([theta1[:, None] - lo, hi - theta1[:, None]], axis=2).reshape(len(theta1), -1)
    return np.where(np.isfinite(d), d, 0.0)


def start_features(X: Array, ahead: Array) -> Array:
    return np.concatenate([X, ahead.reshape(len(X), -1)], axis=1)


def realised_rate(theta1: Array, period: float) -> Array:
    """The rate feature the solver has before each step n: the realised (θ1_{n−1} − θ1_{n−2})/T, 0 before the
    second step (the leg starts at rest)."""
    rate = np.zeros(len(theta1))
    rate[2:] = (theta1[1:-1] - theta1[:-2]) / period
    return rate


def path_preview(foot: Any, t: Array, offsets: tuple[float, ...]) -> Array:
    """The desired foot at t + o_i (n, m, 2), held at the path's end (the foot rests there)."""
    times = np.minimum(np.asarray(t, float)[:, None] + np.asarray(offsets, float)[None, :], foot.duration)
    return np.asarray(foot.position(times.reshape(-1)), dtype=float).reshape(len(t), len(offsets), 2)
