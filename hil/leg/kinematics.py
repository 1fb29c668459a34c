"""Planar kinematics of the 3-link leg (docs/model.md §2.3-2.4): FK, Jacobian, J̇θ̇ and the parameterised IK cases.

Hip frame: x forward, y up, angles counter-clockwise. θ1 is the thigh's absolute angle, θ2 and θ3 are relative.
Everything is vectorised: ``theta`` (..., 3), foot positions ``X`` (..., 2). IK returns NaN where no solution exists.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

# the exact closure and the joint box live a floor below, with the limit tolerances: the compiled feasibility
# (hil.leg.feasibility) is built from them, and this module's limit checks call it
from hil.leg.closure import ik_hip_kernel, joint_limits
from hil.leg.params import LEG, Leg

Array = NDArray[np.float64]

def _wrap(angle: Array) -> Array:
    """Wrap to (−π, π]."""
    return np.pi - np.mod(np.pi - angle, 2.0 * np.pi)


def _arccos_or_nan(c: Array) -> Array:
    with np.errstate(invalid="ignore"):
        return np.arccos(np.where(np.abs(c) <= 1.0, c, np.nan))


def _broadcast(X: ArrayLike, angle: ArrayLike) -> tuple[Array, Array]:
    """Broadcast foot positions (..., 2) against a given joint angle (...)."""
    X = np.asarray(X, dtype=float)
    angle = np.asarray(angle, dtype=float)
    shape = np.broadcast_shapes(X.shape[:-1], angle.shape)
    return np.broadcast_to(X, (*shape, 2)), np.broadcast_to(angle, shape)


def _cumulative(theta: ArrayLike) -> tuple[Array, Array, Array]:
    th = np.asarray(theta, dtype=float)
    t1 = th[..., 0]
    t12 = t1 + th[..., 1]
    return t1, t12, t12 + th[..., 2]


def foot_position(theta: ArrayLike, leg: Leg = LEG) -> Array:
    """Foot tip I in the hip frame, m."""
    l1, l2, l3 = leg.geometry.links
    t1, t12, t123 = _cumulative(theta)
    x = l1 * np.cos(t1) + l2 * np.cos(t12) + l3 * np.cos(t123)
    y = l1 * np.sin(t1) + l2 * np.sin(t12) + l3 * np.sin(t123)
    return np.stack([x, y], axis=-1)


def jacobian(theta: ArrayLike, leg: Leg = LEG) -> Array:
    """J = ∂X/∂θ, shape (..., 2, 3)."""
    th = np.asarray(theta, dtype=float)
    s1, s2, s3, c1, c2, c3 = jacobian_kernel(th[..., 0], th[..., 1], th[..., 2], *leg.geometry.links)
    return np.stack([np.stack([-s1, -s2, -s3], axis=-1), np.stack([c1, c2, c3], axis=-1)], axis=-2)


def jacobian_kernel(
    theta1: Array, theta2: Array, theta3: Array, l1: float, l2: float, l3: float
) -> tuple[Array, Array, Array, Array, Array, Array]:
    """The Jacobian's entries as (s1, s2, s3, c1, c2, c3) with J = [[−s1, −s2, −s3], [c1, c2, c3]].

    Plain numpy arithmetic on arrays or floats, so numba compiles it for the online solver.
    """
    t12 = theta1 + theta2
    t123 = t12 + theta3
    s3, c3 = l3 * np.sin(t123), l3 * np.cos(t123)
    s2, c2 = l2 * np.sin(t12) + s3, l2 * np.cos(t12) + c3
    return l1 * np.sin(theta1) + s2, s2, s3, l1 * np.cos(theta1) + c2, c2, c3


def jacobian_dot_qdot(theta: ArrayLike, theta_dot: ArrayLike, leg: Leg = LEG) -> Array:
    """J̇θ̇, the velocity-product part of the foot acceleration Ẍ = Jθ̈ + J̇θ̇, shape (..., 2)."""
    l1, l2, l3 = leg.geometry.links
    t1, t12, t123 = _cumulative(theta)
    w1, w12, w123 = _cumulative(theta_dot)
    x = -(l1 * np.cos(t1) * w1**2 + l2 * np.cos(t12) * w12**2 + l3 * np.cos(t123) * w123**2)
    y = -(l1 * np.sin(t1) * w1**2 + l2 * np.sin(t12) * w12**2 + l3 * np.sin(t123) * w123**2)
    return np.stack([x, y], axis=-1)


def ik_hip(X: ArrayLike, theta1: ArrayLike, branch: int = 1, leg: Leg = LEG) -> Array:
    """IK case 1: θ1 given, knee and ankle from the two-link law of cosines. Branch +1 has θ3 ≥ 0 (the physical one)."""
    X, th1 = _broadcast(X, theta1)
    with np.errstate(invalid="ignore"):
        th2, th3 = ik_hip_kernel(X[..., 0], X[..., 1], th1, *leg.geometry.links, float(branch))
    return np.stack([th1, th2, th3], axis=-1)


def ik_knee(X: ArrayLike, theta2: ArrayLike, branch: int = 1, leg: Leg = LEG) -> Array:
    """IK case 2: θ2 given. Both branches are physical; they meet at the O-H-I collinear pose."""
    l1, l2, l3 = leg.geometry.links
    X, th2 = _broadcast(X, theta2)
    hx, hy = l1 + l2 * np.cos(th2), l2 * np.sin(th2)
    R = np.hypot(hx, hy)
    delta = np.arctan2(hy, hx)
    r2 = X[..., 0] ** 2 + X[..., 1] ** 2
    gamma = branch * _arccos_or_nan((r2 - R * R - l3 * l3) / (2.0 * R * l3))
    psi = np.arctan2(X[..., 1], X[..., 0])
    th1 = _wrap(psi - np.arctan2(l3 * np.sin(gamma), R + l3 * np.cos(gamma)) - delta)
    th3 = _wrap(gamma + delta - th2)
    return np.stack([th1, th2, th3], axis=-1)


def ik_ankle(X: ArrayLike, theta3: ArrayLike, branch: int = -1, leg: Leg = LEG) -> Array:
    """IK case 3: θ3 given. Branch −1 (knee folded backward) is the physical one."""
    l1, l2, l3 = leg.geometry.links
    X, th3 = _broadcast(X, theta3)
    ix, iy = l2 + l3 * np.cos(th3), l3 * np.sin(th3)
    R = np.hypot(ix, iy)
    eps = np.arctan2(iy, ix)
    r2 = X[..., 0] ** 2 + X[..., 1] ** 2
    th2p = branch * _arccos_or_nan((r2 - l1 * l1 - R * R) / (2.0 * l1 * R))
    psi = np.arctan2(X[..., 1], X[..., 0])
    th1 = _wrap(psi - np.arctan2(R * np.sin(th2p), l1 + R * np.cos(th2p)))
    th2 = _wrap(th2p - eps)
    return np.stack([th1, th2, th3], axis=-1)


def within_limits(theta: ArrayLike, margin: float = 0.0, leg: Leg = LEG) -> NDArray[np.bool_]:
    """True where the pose exists and every HDU lies in [s_min + margin, s_max − margin].

    Checked in HDU space (docs/model.md §1.3 [R]); the joint box is checked too, so a pose on the far side of a drive
    triangle (same length, mirrored angle) is not accepted. One compiled check serves offline and online code, so
    both agree to the last bit at the limits.
    """
    from hil.leg.feasibility import feasibility_args, poses_within_limits_kernel

    th = np.asarray(theta, dtype=float)
    flat = np.ascontiguousarray(th.reshape(-1, 3))
    return poses_within_limits_kernel(flat, *feasibility_args(margin, leg)[3:]).reshape(th.shape[:-1])


def _grid_within_limits(X: Array, grid: Array, margin: float, leg: Leg) -> NDArray[np.bool_]:
    """within_limits(ik_hip(X[:, None], grid[None, :])) in one compiled pass that lets other threads run (the scan
    of hip_band, ~10^5 poses for a loaded path, is checked on a Zenoh thread beside the control cycle)."""
    from hil.leg.feasibility import feasibility_args, hip_grid_within_limits_kernel

    return hip_grid_within_limits_kernel(np.ascontiguousarray(X, dtype=float), np.ascontiguousarray(grid, dtype=float),
                                         *feasibility_args(margin, leg))  # fmt: skip


def _hip_grid(leg: Leg, resolution: int) -> Array:
    lo, hi = joint_limits(leg)
    return np.linspace(lo[0], hi[0], resolution)


def _bisect_edge(X: Array, inside: Array, outside: Array, margin: float, leg: Leg) -> Array:
    """Move ``inside`` (feasible θ1) as close as 1e-12 rad to the edge towards ``outside`` (infeasible)."""
    for _ in range(40):
        mid = 0.5 * (inside + outside)
        good = within_limits(ik_hip(X, mid, leg=leg), margin, leg)
        inside, outside = np.where(good, mid, inside), np.where(good, outside, mid)
    return inside


def hip_band(X: ArrayLike, margin: float = 0.0, resolution: int = 2048, leg: Leg = LEG) -> tuple[Array, Array]:
    """Feasible θ1 interval (case 1, branch +1) at each foot position: (lo, hi), NaN where none.

    The feasible set is one interval almost everywhere; near the ankle's upper limit it can split in two, and then
    the widest interval is returned. Scanned on ``resolution`` hip angles, edges refined by bisection.
    """
    X = np.asarray(X, dtype=float)
    flat = X.reshape(-1, 2)
    grid = _hip_grid(leg, resolution)
    ok = _grid_within_limits(flat, grid, margin, leg)
    first = np.zeros(len(flat), dtype=int)
    last = np.zeros(len(flat), dtype=int)
    for row, mask in enumerate(ok):
        # runs of feasible grid points: starts where mask rises, ends where it falls
        edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
        starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
        if len(starts):
            widest = np.argmax(stops - starts)
            first[row], last[row] = starts[widest], stops[widest]
    any_ok = ok.any(axis=1)
    step = grid[1] - grid[0]
    lo = _bisect_edge(flat, grid[first], np.maximum(grid[first] - step, grid[0] - 1e-3), margin, leg)
    hi = _bisect_edge(flat, grid[last], np.minimum(grid[last] + step, grid[-1] + 1e-3), margin, leg)
    shape = X.shape[:-1]
    return np.where(any_ok, lo, np.nan).reshape(shape), np.where(any_ok, hi, np.nan).reshape(shape)


def nearest_feasible_hip(
    X: ArrayLike, theta1: ArrayLike, margin: float = 0.0, resolution: int = 2048, leg: Leg = LEG
) -> Array:
    """The feasible θ1 nearest to ``theta1`` at each foot position (itself when already feasible); NaN where none.

    Exact-closure EIKNN clamps the network's hip angle with this; compiled (see :mod:`hil.leg.feasibility`).
    """
    from hil.leg.feasibility import feasibility_args, nearest_feasible_hip_kernel

    X, th1 = _broadcast(X, theta1)
    flat, th1 = np.ascontiguousarray(X.reshape(-1, 2)), np.ascontiguousarray(th1.reshape(-1))
    out = np.empty_like(th1)
    args = feasibility_args(margin, leg)
    for i in range(len(th1)):
        out[i] = nearest_feasible_hip_kernel(flat[i, 0], flat[i, 1], th1[i], resolution, *args)
    return out.reshape(X.shape[:-1])


def sample_joint_box(n: int, rng: np.random.Generator, leg: Leg = LEG) -> Array:
    """n poses drawn uniformly in the joint box (all within limits)."""
    lo, hi = joint_limits(leg)
    return lo + (hi - lo) * rng.random((n, 3))


def sample_workspace(n: int, rng: np.random.Generator, leg: Leg = LEG) -> tuple[Array, Array]:
    """n foot positions reachable within limits, with a pose that reaches each: (X (n,2), theta (n,3)).

    Uniform over the reachable area (rejection sampling in the workspace bounding box), not over joint space, so the
    crescent's edges are as well covered as its middle.
    """
    probe = sample_joint_box(20000, rng, leg)
    pts = foot_position(probe, leg)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    out_X: list[Array] = []
    out_th: list[Array] = []
    have = 0
    while have < n:
        cand = lo + (hi - lo) * rng.random((4 * (n - have) + 64, 2))
        band_lo, band_hi = hip_band(cand, resolution=256, leg=leg)
        keep = np.isfinite(band_lo)
        cand, band_lo, band_hi = cand[keep], band_lo[keep], band_hi[keep]
        th1 = band_lo + (band_hi - band_lo) * rng.random(len(cand))
        out_X.append(cand)
        out_th.append(ik_hip(cand, th1, leg=leg))
        have += len(cand)
    return np.concatenate(out_X)[:n], np.concatenate(out_th)[:n]
