"""Gradient methods (docs/model.md §2.5 (d), §6 #28).

``gradient_descent``: what the paper calls "gradient projection" is, as described, plain gradient-descent IK on
f(θ) = ½|X_d − FK(θ)|²: at every sample, warm-started from the previous one, iterate θ ← θ + α·Jᵀ(X_d − FK(θ)) until
|e| < δ, with "step 0.001" and 0 < δ < amplitude/100. The paper's units are not stated. Read literally in SI (α in
rad²/m²), α = 0.001 contracts the error by only ~0.05% per iteration, so no sample would converge in any practical
number of iterations. We read the step in the units a lab script would use, millimetres and degrees: α = 0.001 °/mm²
applied to Jᵀe in mm²/°, which is α_SI = 0.001·(1000·π/180)² = 0.3046 rad²/m² on the SI quantities (e in m, J in
m/rad). The foot error then hovers just under δ wherever the foot moves faster than the iteration catches up.

``null_space_projection``: a true gradient-projection method (Liégeois), θ̇ = J⁺(Ẋ_d + K e) − k0 (I − J⁺J) ∇w(θ),
with the joint-limit distance w(θ) = Σ((θ_i − θ̄_i)/(θ_max,i − θ_min,i))² (θ̄ the mid-range). The null-space term
descends w (hence the minus: k0 > 0 pulls the joints towards mid-range without moving the foot). Integrated by RK4.
"""

from __future__ import annotations

import numpy as np

from hil.baselines.geometric import geometric_start
from hil.baselines.integration import integrate_rk4
from hil.leg import kinematics
from hil.leg.params import DEG, LEG, Leg
from hil.trajectory.foot import Array, FootTrajectory
from hil.trajectory.joint import JointTrajectory, feasibility

PAPER_STEP = 0.001  # the paper's step, read as °/mm² (see the module docstring)
STEP_SI = PAPER_STEP * (1000.0 * DEG) ** 2  # the same step for e in m and J in m/rad: 0.3046
TOLERANCE_FRACTION = 0.005  # δ = 0.5 % of the amplitude, inside the paper's 0 < δ < amplitude/100
NULL_SPACE_GAIN = 0.2  # k0, 1/s [A]: null-space joint rates of order 0.1 rad/s, well inside the HDU speed limit
CLIK_GAIN = 10.0  # K, 1/s


def amplitude(foot: FootTrajectory) -> float:
    """The trajectory amplitude of the paper's δ bound: the larger peak-to-peak travel of x and y, m."""
    return float(np.max(foot.travel))


def gradient_descent(
    foot: FootTrajectory,
    step: float = STEP_SI,
    tolerance: float | None = None,
    max_iterations: int = 10_000,
    theta0: Array | None = None,
    leg: Leg = LEG,
) -> JointTrajectory:
    """The paper's "gradient projection" (plain gradient-descent IK) on the trajectory's own nodes.

    ``tolerance`` δ (m) defaults to :data:`TOLERANCE_FRACTION` of the amplitude. A sample that does not reach δ in
    ``max_iterations`` keeps its last iterate and makes the result infeasible, with the reason.
    """
    delta = TOLERANCE_FRACTION * amplitude(foot) if tolerance is None else float(tolerance)
    if not delta > 0.0:
        raise ValueError(f"trajectory {foot.name!r}: gradient descent needs a tolerance δ > 0 m, got {delta}")
    theta = np.empty((len(foot), 3))
    th = geometric_start(foot, leg) if theta0 is None else np.asarray(theta0, dtype=float)
    stuck = -1
    for k, X_d in enumerate(foot.X):
        for _ in range(max_iterations):
            e = X_d - kinematics.foot_position(th, leg)
            if e @ e < delta * delta:
                break
            th = th + step * (kinematics.jacobian(th, leg).T @ e)
        else:
            stuck = k if stuck < 0 else stuck
        theta[k] = th
    ok, reason = feasibility(foot.t, theta, foot.X, leg)
    if stuck >= 0:
        ok = False
        reason = f"no convergence to δ = {delta * 1e3:.2f} mm at t = {foot.t[stuck]:.3f} s" + (
            f"; {reason}" if reason else ""
        )
    return JointTrajectory(t=foot.t, theta=theta, method="gradient-descent", feasible=ok, reason=reason,
                           leg=leg)


def joint_limit_gradient(theta: Array, leg: Leg = LEG) -> Array:
    """∇w of w(θ) = Σ((θ_i − θ̄_i)/(θ_max,i − θ_min,i))², rad⁻¹."""
    lo, hi = kinematics.joint_limits(leg)
    span = hi - lo
    return 2.0 * (theta - 0.5 * (lo + hi)) / (span * span)


def null_space_projection(
    foot: FootTrajectory,
    gain: float = CLIK_GAIN,
    null_gain: float = NULL_SPACE_GAIN,
    dt: float = 1e-3,
    theta0: Array | None = None,
    leg: Leg = LEG,
) -> JointTrajectory:
    """Null-space gradient projection, RK4 every ``dt`` from the geometric start (or ``theta0``)."""
    start = geometric_start(foot, leg) if theta0 is None else np.asarray(theta0, dtype=float)

    def rate(th: Array, X_d: Array, V_d: Array) -> Array:
        J = kinematics.jacobian(th, leg)
        J_pinv = J.T @ np.linalg.inv(J @ J.T)
        command = V_d + gain * (X_d - kinematics.foot_position(th, leg))
        null = np.eye(3) - J_pinv @ J
        return J_pinv @ command - null_gain * (null @ joint_limit_gradient(th, leg))

    t, theta = integrate_rk4(rate, foot, start, dt)
    ok, reason = feasibility(t, theta, foot.position(t), leg)
    return JointTrajectory(t=t, theta=theta, method="null-space-projection", feasible=ok, reason=reason,
                           leg=leg)
