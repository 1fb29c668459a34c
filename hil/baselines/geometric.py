"""Geometric-constraint IK (docs/model.md §2.5 (b), paper Eq. 54): hip O, ankle H and foot I kept collinear.

With OH = r − l3 the leg reduces to a two-link arm O-G-H reaching H on the ray O→I. The pose is unique, so the method
has no redundancy left to use; it is within the joint limits for only 69% of reachable points (docs/model.md §5.5),
and on S2T1 it leaves the hip limit near (0.4, −0.6) m, where θ1 = −1.44° > −4.618° (docs/model.md §5.4, §6 #30).
Such a result is returned with ``feasible = False`` and the reason, never clipped silently.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from hil.leg.params import LEG, Leg
from hil.trajectory.foot import Array, FootTrajectory
from hil.trajectory.joint import JointTrajectory, feasibility

METHOD = "geometric"


def _arccos_or_nan(c: Array) -> Array:
    with np.errstate(invalid="ignore"):
        return np.arccos(np.where(np.abs(c) <= 1.0, c, np.nan))


def geometric_ik(X: ArrayLike, leg: Leg = LEG) -> Array:
    """Joint angles (..., 3) of the O-H-I-collinear pose at foot positions X (..., 2); NaN where r is outside
    [l3 + |l1 − l2|, l1 + l2 + l3]. Limits are not checked here."""
    l1, l2, l3 = leg.geometry.links
    X = np.asarray(X, dtype=float)
    r = np.hypot(X[..., 0], X[..., 1])
    oh = r - l3
    with np.errstate(divide="ignore", invalid="ignore"):
        th1 = np.arctan2(X[..., 1], X[..., 0]) + _arccos_or_nan((l1 * l1 + oh * oh - l2 * l2) / (2.0 * l1 * oh))
        th2 = _arccos_or_nan((l1 * l1 + l2 * l2 - oh * oh) / (2.0 * l1 * l2)) - np.pi
        th3 = _arccos_or_nan((oh * oh + l2 * l2 - l1 * l1) / (2.0 * oh * l2))
    th = np.stack([th1, th2, th3], axis=-1)
    return np.where(np.isfinite(th).all(axis=-1, keepdims=True) & (oh > 0.0)[..., None], th, np.nan)


def geometric(foot: FootTrajectory, leg: Leg = LEG) -> JointTrajectory:
    """The geometric method on the trajectory's own nodes."""
    theta = geometric_ik(foot.X, leg)
    ok, reason = feasibility(foot.t, theta, foot.X, leg)
    return JointTrajectory(t=foot.t, theta=theta, method=METHOD, feasible=ok, reason=reason, leg=leg)


def geometric_start(foot: FootTrajectory, leg: Leg = LEG) -> Array:
    """The geometric pose at the trajectory's first point: the common start of DLS and the gradient methods."""
    theta0 = geometric_ik(foot.X[0], leg)
    if not np.all(np.isfinite(theta0)):
        x, y = foot.X[0]
        raise ValueError(f"trajectory {foot.name!r}: start ({x:.4f}, {y:.4f}) m has no O-H-I-collinear pose")
    return theta0
