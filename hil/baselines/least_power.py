"""The least-power rate law (a comparison method of this project, not the paper's): at every step the hip rate of
least model-P power at that instant, through exact closure.

With the foot's position and velocity given, the leg's one free rate is the hip's, and the piston speeds are affine
in it: ṡ_i = a_i + b_i·θ̇1 (:func:`hil.eiknn.solver.piston_rate_terms`). Model P's steady power P(ṡ) is convex in
ṡ with a kink at 0 (Coulomb friction), so Σ_i P(a_i + b_i·θ̇1) is convex in θ̇1 and a golden-section search finds
its minimum, kinks included (one piston standing still is often where it lies). The law follows that rate with
the change of rate limited to the lattice DP's largest control (``ACCEL_MAX``), then exact closure as the networks
and the DP planner have it (:func:`hil.dp.planner.close_prescribed`: HDU speed projection, band clamp, IK case 1),
from the rate laws' common start (geometric pose, else the band's midpoint).

What it measures: how much of the DP's saving needs foresight. It sees only the present, so where the feasible band
narrows ahead it runs into the band's edge and the clamp then drives the hip (docs/offline.md has the figures).
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

from hil.dp.planner import close_prescribed
from hil.dp.recursion import _power
from hil.eiknn.solver import RATE_MARGIN, piston_rate_terms
from hil.energy.losses import StagePower
from hil.leg.feasibility import feasibility_args
from hil.leg.params import LEG, Leg
from hil.trajectory.foot import FootTrajectory

Array = NDArray[np.float64]

ACCEL_MAX = 6.5  # rad/s²: the lattice DP's largest control (a* = ±2 units of Δ/T² = 3.25 rad/s²)
RATE_SPAN = 3.0  # rad/s: the search's interval ±RATE_SPAN (the speed projection bounds the rate after it)
_GOLDEN_STEPS = 60  # 0.618^60·6 rad/s ≈ 2e-12 rad/s


@numba.njit(cache=True)
def _power_sum(a, b, r, table, v_lo, dv):
    p = 0.0
    for i in range(3):
        p += _power(a[i] + b[i] * r, table, v_lo, dv)
    return p


@numba.njit(cache=True)
def least_power_rate_kernel(pose, foot_velocity, limits, table, v_lo, dv):
    """θ̇1 (rad/s) of least Σ P(ṡ_i) at ``pose`` with the foot at ``foot_velocity``; NaN where it is not defined."""
    a, b, defined = piston_rate_terms(pose, foot_velocity, limits)
    if not defined:
        return np.nan
    left, right = -RATE_SPAN, RATE_SPAN
    for _ in range(_GOLDEN_STEPS):  # convex, so unimodal: golden section needs no derivative and passes kinks
        m1, m2 = left + 0.382 * (right - left), left + 0.618 * (right - left)
        if _power_sum(a, b, m1, table, v_lo, dv) <= _power_sum(a, b, m2, table, v_lo, dv):
            right = m2
        else:
            left = m1
    return 0.5 * (left + right)


@numba.njit(cache=True)
def _follow(t, X, V, theta0, accel_max, limits, v_lim, table, v_lo, dv):
    out = np.full((t.shape[0], 3), np.nan)
    out[0] = theta0
    prev = theta0.copy()
    rate = 0.0
    for k in range(1, t.shape[0]):
        h = t[k] - t[k - 1]
        wanted = least_power_rate_kernel(prev, V[k - 1], limits, table, v_lo, dv)
        if not np.isfinite(wanted):
            wanted = rate
        step = accel_max * h
        r = min(max(wanted, rate - step), rate + step)
        pose, ok, _ = close_prescribed(X[k, 0], X[k, 1], prev[0] + h * r, V[k - 1], limits, prev, h, v_lim)
        if not ok:
            break
        rate = (pose[0] - prev[0]) / h
        out[k] = pose
        prev = pose
    return out


def least_power_rates(theta: Array, foot_velocity: Array, leg: Leg = LEG) -> Array:
    """:func:`least_power_rate_kernel` at n poses (n, 3) with foot velocities (n, 2) → (n,) rad/s."""
    limits, table = feasibility_args(0.0, leg), StagePower("P", leg).kernel_args()
    theta, foot_velocity = np.asarray(theta, dtype=float), np.asarray(foot_velocity, dtype=float)
    return np.array([least_power_rate_kernel(p, v, limits, *table) for p, v in zip(theta, foot_velocity, strict=True)])


def least_power(foot: FootTrajectory, theta0: Array, accel_max: float = ACCEL_MAX, leg: Leg = LEG) -> Array:
    """θ (N, 3) on the trajectory's samples, from the start pose ``theta0``; NaN from where the band is lost."""
    t = np.ascontiguousarray(foot.t, dtype=float)
    X = np.ascontiguousarray(foot.X, dtype=float)
    V = np.ascontiguousarray(foot.velocity(t), dtype=float)
    return _follow(t, X, V, np.asarray(theta0, dtype=float), float(accel_max), feasibility_args(0.0, leg),
                   RATE_MARGIN * leg.limits.v_max, *StagePower("P", leg).kernel_args())  # fmt: skip
