"""Drive-space map (docs/model.md §2.2): joint angle θ_i ↔ HDU pin length s_i, by the law of cosines.

All functions are vectorised: ``theta`` and ``s`` have shape (..., 3) in the order hip, knee, ankle.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hil.leg.params import LEG, Leg

Array = NDArray[np.float64]


def drive_constants(leg: Leg = LEG) -> tuple[Array, Array, Array, Array]:
    """(a, b, κ, σ) arrays of the three HDU triangles, for :func:`drive_kernel`."""
    levers = np.asarray(leg.geometry.levers)
    return levers[:, 0], levers[:, 1], np.asarray(leg.geometry.kappa), np.asarray(leg.geometry.sigma)


def drive_kernel(theta: Array, a: Array, b: Array, kappa: Array, sigma: Array) -> tuple[Array, Array, Array]:
    """(s, J_s, H_s) from plain arrays. Only numpy arithmetic, so numba can compile it for the plant."""
    phi = kappa + sigma * theta
    s = np.sqrt(a * a + b * b - 2.0 * a * b * np.cos(phi))
    j = sigma * a * b * np.sin(phi) / s
    return s, j, (a * b * np.cos(phi) - j * j) / s


def hdu_length(theta: ArrayLike, leg: Leg = LEG) -> Array:
    """Pin-to-pin length s_i(θ_i) in m."""
    return drive_kernel(np.asarray(theta, dtype=float), *drive_constants(leg))[0]


def hdu_displacement(theta: ArrayLike, leg: Leg = LEG) -> Array:
    """Piston displacement Δx = s − L0 in m (0 at full retraction)."""
    return hdu_length(theta, leg) - leg.limits.L0


def joint_angle(s: ArrayLike, leg: Leg = LEG) -> Array:
    """Inverse map θ_i(s_i); unique because φ_i stays inside (0, π) over the stroke. NaN outside the triangle."""
    a, b, kappa, sigma = drive_constants(leg)
    s = np.asarray(s, dtype=float)
    c = (a * a + b * b - s * s) / (2.0 * a * b)
    with np.errstate(invalid="ignore"):
        return (np.arccos(np.where(np.abs(c) <= 1.0, c, np.nan)) - kappa) / sigma


def moment_arm(theta: ArrayLike, leg: Leg = LEG) -> Array:
    """J_s,i = ds_i/dθ_i in m/rad: ṡ = J_s·θ̇."""
    return drive_kernel(np.asarray(theta, dtype=float), *drive_constants(leg))[1]


def moment_arm_derivative(theta: ArrayLike, leg: Leg = LEG) -> Array:
    """H_s,i = d²s_i/dθ_i² in m/rad²: s̈ = J_s·θ̈ + H_s·θ̇²."""
    return drive_kernel(np.asarray(theta, dtype=float), *drive_constants(leg))[2]


def hdu_velocity(theta: ArrayLike, theta_dot: ArrayLike, leg: Leg = LEG) -> Array:
    """Piston velocity ṡ in m/s."""
    return moment_arm(theta, leg) * np.asarray(theta_dot, dtype=float)


def hdu_acceleration(theta: ArrayLike, theta_dot: ArrayLike, theta_ddot: ArrayLike, leg: Leg = LEG) -> Array:
    """Piston acceleration s̈ in m/s²."""
    td = np.asarray(theta_dot, dtype=float)
    return moment_arm(theta, leg) * np.asarray(theta_ddot, dtype=float) + moment_arm_derivative(theta, leg) * td * td
