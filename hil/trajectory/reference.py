"""A reference redundancy resolution: θ1 in the middle of the feasible hip band, IK case 1 for knee and ankle.

It is not energy-optimal; it is a witness that a foot trajectory can be followed within the HDU strokes, speeds and
accelerations, used to time random paths and to check gaits and user files. The DP finds its own θ1(t).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.interpolate import CubicSpline

from hil.leg import kinematics
from hil.leg.drive import moment_arm
from hil.leg.params import LEG, Leg
from hil.trajectory.foot import Array, FootTrajectory
from hil.trajectory.joint import JointTrajectory, feasibility

REFERENCE_MARGIN = 0.002  # m of stroke kept clear at both ends by the reference (docs/model.md §3.2 stroke margin)


def hip_band_midpoint(X: ArrayLike, margin: float = REFERENCE_MARGIN, resolution: int = 2048, leg: Leg = LEG) -> Array:
    """Middle of the feasible θ1 band (case 1, branch +1) at foot positions X (..., 2); NaN where there is none."""
    lo, hi = kinematics.hip_band(X, margin, resolution, leg=leg)
    return 0.5 * (lo + hi)


def band_reference(
    foot: FootTrajectory, margin: float = REFERENCE_MARGIN, n_fit: int = 101, leg: Leg = LEG
) -> JointTrajectory:
    """θ1(t) through the band midpoints at ``n_fit`` equally spaced times (a C² spline; periodic when cyclic),
    knee and ankle by IK case 1, on the trajectory's nodes."""
    t_fit = np.linspace(0.0, foot.duration, min(n_fit, len(foot)))
    mid = hip_band_midpoint(foot.position(t_fit), margin, leg=leg)
    if not np.all(np.isfinite(mid)):
        k = int(np.argmin(np.isfinite(mid)))
        theta = np.full((len(foot), 3), np.nan)
        reason = f"no feasible hip band (stroke margin {margin * 1e3:g} mm) at t = {t_fit[k]:.3f} s"
        return JointTrajectory(foot.t, theta, "band-reference", feasible=False, reason=reason, leg=leg)
    if foot.cyclic:
        mid[-1] = mid[0]
    theta1 = CubicSpline(t_fit, mid, bc_type="periodic" if foot.cyclic else "not-a-knot")(foot.t)
    theta = kinematics.ik_hip(foot.X, theta1, leg=leg)
    ok, reason = feasibility(foot.t, theta, foot.X, leg)
    return JointTrajectory(foot.t, theta, "band-reference", feasible=ok, reason=reason, leg=leg)


def foot_speed_bound(X: ArrayLike, direction: ArrayLike, n_hip: int = 16, leg: Leg = LEG) -> Array:
    """An upper bound on the foot speed (m/s) along ``direction`` (..., 2) that any in-limit pose at X (..., 2)
    allows with every |ṡ_i| ≤ v_max; NaN where X is unreachable.

    Ẋ = J·diag(1/J_s)·ṡ, so the speed along a unit vector u is at most v_max·‖(J diag(1/J_s))ᵀu‖₁ (the support
    function of the box of HDU speeds), maximised over ``n_hip`` hip angles across the feasible band. A foot faster
    than this cannot be followed by any IK.
    """
    X = np.asarray(X, dtype=float)
    u = np.asarray(direction, dtype=float)
    u = u / np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), 1e-300)
    lo, hi = kinematics.hip_band(X, leg=leg)
    frac = np.linspace(0.0, 1.0, n_hip)
    theta1 = lo[..., None] + (hi - lo)[..., None] * frac
    theta = kinematics.ik_hip(X[..., None, :], theta1, leg=leg)
    with np.errstate(invalid="ignore", divide="ignore"):
        gain = kinematics.jacobian(theta, leg) / moment_arm(theta, leg)[..., None, :]
        support = np.abs(np.einsum("...i,...ij->...j", u[..., None, :], gain)).sum(axis=-1)
    support = np.where(kinematics.within_limits(theta, leg=leg), support, 0.0).max(axis=-1)
    return np.where(np.isfinite(lo), leg.limits.v_max * support, np.nan)
