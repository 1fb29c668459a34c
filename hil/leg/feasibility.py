"""Compiled feasibility of a hip angle at a foot position (IK case 1 + HDU limits), and its nearest feasible value.

These run inside the control loop (exact-closure EIKNN clamps θ1 every cycle it has to), so they are numba kernels
built from the same formulas as :mod:`hil.leg.kinematics` (its floor, :mod:`hil.leg.closure`) and
:mod:`hil.leg.drive`.
"""

from __future__ import annotations

import numba
import numpy as np

from hil.leg.closure import BOX_TOL, STROKE_TOL, ik_hip_kernel, joint_limits
from hil.leg.drive import drive_constants, drive_kernel
from hil.leg.params import LEG, Leg

_ik_hip = numba.njit(cache=True)(ik_hip_kernel)
_drive = numba.njit(cache=True)(drive_kernel)


def feasibility_args(margin: float = 0.0, leg: Leg = LEG) -> tuple:
    """The leg constants the kernels take, in order."""
    lo, hi = joint_limits(leg)
    a, b, kappa, sigma = drive_constants(leg)
    return (*leg.geometry.links, a, b, kappa, sigma, leg.limits.s_min + margin, leg.limits.s_max - margin, lo, hi)


@numba.njit(cache=True)
def pose_within_limits_kernel(theta, a, b, kappa, sigma, s_lo, s_hi, th_lo, th_hi):
    s, _, _ = _drive(theta, a, b, kappa, sigma)
    for i in range(3):
        # written as negated ranges so that NaN is rejected too
        if not (s_lo - STROKE_TOL <= s[i] <= s_hi + STROKE_TOL):
            return False
        if not (th_lo[i] - BOX_TOL <= theta[i] <= th_hi[i] + BOX_TOL):
            return False
    return True


# nogil: hil ctl load checks a path with this (hip_band: ~10^5 poses, 33 ms here, seconds on an emulated CPU) on a
# Zenoh thread, and the control cycle must not wait for it (the VM rig scenario faulted on a 1.6 s stall)
@numba.njit(cache=True, nogil=True)
def poses_within_limits_kernel(theta, a, b, kappa, sigma, s_lo, s_hi, th_lo, th_hi):
    out = np.empty(theta.shape[0], dtype=np.bool_)
    for n in range(theta.shape[0]):
        out[n] = pose_within_limits_kernel(theta[n], a, b, kappa, sigma, s_lo, s_hi, th_lo, th_hi)
    return out


@numba.njit(cache=True, nogil=True)  # nogil: off the cycle, as poses_within_limits_kernel
def hip_grid_within_limits_kernel(X, grid, l1, l2, l3, a, b, kappa, sigma, s_lo, s_hi, th_lo, th_hi):
    """(n, m): is the IK case 1 pose at foot position X[i] (n, 2) with hip angle grid[j] within the limits."""
    out = np.empty((X.shape[0], grid.shape[0]), dtype=np.bool_)
    theta = np.empty(3)
    for i in range(X.shape[0]):
        for j in range(grid.shape[0]):
            th2, th3 = _ik_hip(X[i, 0], X[i, 1], grid[j], l1, l2, l3, 1.0)
            theta[0], theta[1], theta[2] = grid[j], th2, th3
            out[i, j] = pose_within_limits_kernel(theta, a, b, kappa, sigma, s_lo, s_hi, th_lo, th_hi)
    return out


@numba.njit(cache=True)
def hip_pose_kernel(x, y, th1, l1, l2, l3, a, b, kappa, sigma, s_lo, s_hi, th_lo, th_hi):
    """(θ from IK case 1 branch +1, feasible) for one foot position and hip angle."""
    th2, th3 = _ik_hip(x, y, th1, l1, l2, l3, 1.0)
    theta = np.array([th1, th2, th3])
    return theta, pose_within_limits_kernel(theta, a, b, kappa, sigma, s_lo, s_hi, th_lo, th_hi)


@numba.njit(cache=True)
def nearest_feasible_hip_kernel(x, y, th1, resolution, l1, l2, l3, a, b, kappa, sigma, s_lo, s_hi, th_lo, th_hi):
    """θ1 if feasible, else the nearest feasible hip angle (outward grid walk, then bisection); NaN if none."""
    args = (l1, l2, l3, a, b, kappa, sigma, s_lo, s_hi, th_lo, th_hi)
    if np.isfinite(th1) and hip_pose_kernel(x, y, th1, *args)[1]:
        return th1
    lo, hi = th_lo[0], th_hi[0]
    step = (hi - lo) / (resolution - 1)
    start = min(max(th1, lo), hi) if np.isfinite(th1) else 0.5 * (lo + hi)
    # walk outward from the wanted angle; the first feasible angle found is the nearest one on the grid
    best, outside, d = np.nan, start, 0
    for d in range(resolution):
        for cand in (start - d * step, start + d * step):
            if lo - BOX_TOL <= cand <= hi + BOX_TOL and hip_pose_kernel(x, y, cand, *args)[1]:
                best, outside = cand, cand + (step if cand < start else -step)
                break
        if np.isfinite(best):
            break
    if not np.isfinite(best) or d == 0:
        return best
    return band_edge_kernel(x, y, best, outside, 45, 0.0, *args)


@numba.njit(cache=True)
def band_edge_kernel(x, y, inside, outside, steps, tol, l1, l2, l3, a, b, kappa, sigma, s_lo, s_hi, th_lo, th_hi):
    """The feasible band's edge between a feasible hip angle ``inside`` and an infeasible ``outside``, by bisection:
    at most ``steps`` halvings, fewer once the two are within ``tol`` rad. Returns the last feasible angle."""
    args = (l1, l2, l3, a, b, kappa, sigma, s_lo, s_hi, th_lo, th_hi)
    for _ in range(steps):
        if abs(outside - inside) <= tol:
            break
        mid = 0.5 * (inside + outside)
        if hip_pose_kernel(x, y, mid, *args)[1]:
            inside = mid
        else:
            outside = mid
    return inside
