"""Damped-least-squares IK (docs/model.md §2.5 (c)): θ̇ = Jᵀ(JJᵀ + λ²I)⁻¹(Ẋ_d + K(X_d − FK(θ))).

K = 0 is the open-loop rate law the paper prints: it integrates the foot velocity only, so the foot drifts (1.59 mm on
the S1T1 example). K = 10 s⁻¹ closes the loop on the foot error (CLIK). The rate law is integrated with classical RK4
on a uniform step (1 ms), from the geometric-method start pose, and the result is reported on that step's grid.
"""

from __future__ import annotations

import numpy as np

from hil.baselines.geometric import geometric_start
from hil.baselines.integration import integrate_rk4
from hil.leg import kinematics
from hil.leg.params import LEG, Leg
from hil.trajectory.foot import Array, FootTrajectory
from hil.trajectory.joint import JointTrajectory, feasibility

DAMPING = 0.02  # λ, m [A]
CLIK_GAIN = 10.0  # K, 1/s [A]


def dls_rate(theta: Array, X_d: Array, X_dot_d: Array, damping: float, gain: float, leg: Leg = LEG) -> Array:
    """θ̇ of the damped-least-squares law at one pose (3,), rad/s."""
    J = kinematics.jacobian(theta, leg)
    command = X_dot_d + gain * (X_d - kinematics.foot_position(theta, leg))
    return J.T @ np.linalg.solve(J @ J.T + damping * damping * np.eye(2), command)


def dls(
    foot: FootTrajectory,
    gain: float = 0.0,
    damping: float = DAMPING,
    dt: float = 1e-3,
    theta0: Array | None = None,
    leg: Leg = LEG,
) -> JointTrajectory:
    """DLS on ``foot``: open loop for ``gain`` = 0 (the paper), CLIK for ``gain`` > 0 (e.g. :data:`CLIK_GAIN`).

    ``theta0`` defaults to the geometric-method start pose.
    """
    start = geometric_start(foot, leg) if theta0 is None else np.asarray(theta0, dtype=float)

    def rate(th: Array, X_d: Array, V_d: Array) -> Array:
        return dls_rate(th, X_d, V_d, damping, gain, leg)

    t, theta = integrate_rk4(rate, foot, start, dt)
    ok, reason = feasibility(t, theta, foot.position(t), leg)
    method = "dls" if gain == 0.0 else f"clik(K={gain:g})"
    return JointTrajectory(t=t, theta=theta, method=method, feasible=ok, reason=reason, leg=leg)
