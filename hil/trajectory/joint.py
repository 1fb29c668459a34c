"""A joint trajectory θ(t): what every IK method (DP, EIKNN, baselines) returns for a foot trajectory."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.leg import kinematics
from hil.leg.drive import hdu_displacement, hdu_length
from hil.leg.params import DEG, LEG, Leg
from hil.trajectory.foot import Array, FootTrajectory

JOINT_NAMES = ("hip", "knee", "ankle")

# The commanded HDU path's acceleration, by second differences of the rate-limited solve at the control rate, may
# exceed a_max a little where the path itself is timed to it: the shipped random paths (timed to a_max by the band
# reference) read up to 1.13·a_max through the cycle's solver. Beyond this the servo would lag (a following-error
# fault); a path 10x too fast reads 30-40x.
ACCEL_TOLERANCE = 1.25


def setpoint_rates(theta: Array, period: float, leg: Leg = LEG) -> tuple[Array, Array]:
    """|ṡ| (n − 1, 3) and |s̈| (n − 2, 3) of HDU setpoints from poses ``theta`` (n, 3) commanded every ``period`` s:
    first and second differences, what the servo is asked to follow."""
    s = hdu_displacement(theta, leg)
    return np.abs(np.diff(s, axis=0)) / period, np.abs(np.diff(s, 2, axis=0)) / period**2


def setpoints_within_rates(theta: Array, period: float, leg: Leg = LEG) -> bool:
    """The setpoints keep the HDU speed limit and the acceleration limit (with ACCEL_TOLERANCE): what a path must
    meet to be followed (hil.service.control.paths.check_commanded)."""
    v, a = setpoint_rates(theta, period, leg)
    return bool(np.all(v <= leg.limits.v_max) and np.all(a <= ACCEL_TOLERANCE * leg.limits.a_max))


@dataclass(frozen=True, eq=False)
class JointTrajectory:
    """Joint angles ``theta`` (N, 3) rad at times ``t`` (N,) s, produced by ``method``.

    ``feasible`` is False when some sample has no solution (NaN) or leaves the HDU strokes; ``reason`` then says
    where first and why (empty when feasible). Rate limits are reported by :meth:`peak_hdu_rates`, not folded in.
    """

    t: Array
    theta: Array
    method: str
    feasible: bool = True
    reason: str = ""
    leg: Leg = LEG  # whose joint angles: its pin lengths and rates follow from this leg's drive geometry

    @property
    def hdu_lengths(self) -> Array:
        """Pin lengths s (N, 3), m."""
        return hdu_length(self.theta, self.leg)

    @property
    def hdu_travel(self) -> Array:
        """Distance each piston moves, ∫|ṡ|dt = Σ|Δs| (3,), m: docs/model.md §5.6's "HDU travel" (a hip that goes out
        and back counts both ways; that is what the flow and so the energy follow)."""
        return np.sum(np.abs(np.diff(self.hdu_lengths, axis=0)), axis=0)

    @property
    def hdu_range(self) -> Array:
        """Peak-to-peak pin length (3,), m: how much of each stroke is used."""
        return np.ptp(self.hdu_lengths, axis=0)

    def foot_positions(self, leg: Leg = LEG) -> Array:
        return kinematics.foot_position(self.theta, leg)

    def foot_error(self, foot: FootTrajectory, leg: Leg = LEG) -> Array:
        """|FK(θ(t)) − X_d(t)| (N,), m."""
        return np.linalg.norm(self.foot_positions(leg) - foot.position(self.t), axis=-1)

    def peak_hdu_rates(self) -> tuple[Array, Array]:
        """(max |ṡ|, max |s̈|) per HDU from central differences of s on the sample grid, m/s and m/s²."""
        s = self.hdu_lengths
        v = np.gradient(s, self.t, axis=0)
        a = np.gradient(v, self.t, axis=0)
        return np.max(np.abs(v), axis=0), np.max(np.abs(a), axis=0)


def peak_rates_within(t: Array, theta: Array, leg: Leg = LEG) -> bool:
    """The peak HDU speeds and accelerations of θ on ``t`` (:meth:`JointTrajectory.peak_hdu_rates`) are within
    the limits, as the searches of the policy network's start and trim rank their rollouts."""
    v_peak, a_peak = JointTrajectory(t=t, theta=theta, method="rate check", leg=leg).peak_hdu_rates()
    return bool(np.all(v_peak <= leg.limits.v_max) and np.all(a_peak <= leg.limits.a_max))


def limit_violation(t: Array, theta: Array, X: Array | None = None, leg: Leg = LEG) -> str:
    """Where the first sample without a solution or outside the HDU strokes is, and the worst excess, in words;
    "" when every sample is within limits."""
    ok = kinematics.within_limits(theta, leg=leg)
    if ok.all():
        return ""

    def where(k: int) -> str:
        return f"t = {t[k]:.3f} s" + ("" if X is None else f", foot ({X[k, 0]:.4f}, {X[k, 1]:.4f}) m")

    share = f"{np.mean(~ok):.1%} of samples out of limits"
    k = int(np.argmin(ok))
    if not np.all(np.isfinite(theta[k])):
        return f"no solution from {where(k)} ({share})"
    lo, hi = kinematics.joint_limits(leg)
    # the joint box is the image of the strokes (docs/model.md §1.3), so its excess names the joint and the side
    excess = np.maximum(theta - hi, lo - theta)
    i = int(np.argmax(excess[k]))
    worst = int(np.nanargmax(excess[:, i]))
    th = theta[worst, i]
    bound, op = (hi[i], ">") if th > hi[i] else (lo[i], "<")
    return (
        f"{JOINT_NAMES[i]} limit violated from {where(k)}; worst at {where(worst)}: "
        f"θ{i + 1} = {th / DEG:.2f}° {op} {bound / DEG:.3f}° ({share})"
    )


def feasibility(t: Array, theta: Array, X: Array | None = None, leg: Leg = LEG) -> tuple[bool, str]:
    """(feasible, reason) for a sampled joint trajectory."""
    reason = limit_violation(t, theta, X, leg)
    return reason == "", reason
