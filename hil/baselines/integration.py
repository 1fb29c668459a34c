"""Fixed-step RK4 of a resolved-rate IK law θ̇ = rate(θ, X_d(t), Ẋ_d(t)) along a foot trajectory (DLS, GPM)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hil.trajectory.foot import Array, FootTrajectory

# θ̇ = rate(θ, X_d, Ẋ_d), all at one instant
RateLaw = Callable[[Array, Array, Array], Array]


def integrate_rk4(rate: RateLaw, foot: FootTrajectory, theta0: Array, dt: float) -> tuple[Array, Array]:
    """RK4 of θ̇ = rate(θ, X_d(t), Ẋ_d(t)) on the trajectory resampled every ``dt``: (t (N,), θ (N, 3))."""
    t = foot.resample_dt(dt).t
    h = np.diff(t)
    # the desired foot at every stage time, evaluated in one vectorised call
    stages = np.concatenate([t[:-1, None], (t[:-1] + h / 2)[:, None], t[1:, None]], axis=1)
    X = foot.position(stages)
    V = foot.velocity(stages)
    theta = np.empty((len(t), 3))
    theta[0] = theta0
    th = np.asarray(theta0, dtype=float)
    for k in range(len(h)):
        hk = h[k]
        k1 = rate(th, X[k, 0], V[k, 0])
        k2 = rate(th + 0.5 * hk * k1, X[k, 1], V[k, 1])
        k3 = rate(th + 0.5 * hk * k2, X[k, 1], V[k, 1])
        k4 = rate(th + hk * k3, X[k, 2], V[k, 2])
        th = th + hk / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        theta[k + 1] = th
    return t, theta
