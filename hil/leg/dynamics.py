"""Rigid-body dynamics of the planar 3-link leg (docs/model.md §4.4) and the loads it puts on the HDUs.

Links are point masses m_k at c_k·l_k from the proximal joint with uniform-rod inertia m_k·l_k²/12 about the COM.
In absolute link angles φ = (θ1, θ1+θ2, θ1+θ2+θ3) the chain's mass matrix is D_ab = h_ab·cos(φ_a − φ_b) and its
velocity terms are c_a = Σ_b h_ab·sin(φ_a − φ_b)·φ̇_b²; joint quantities follow with φ = S·θ (S lower-triangular
ones): M = Sᵀ D S, Cθ̇ = Sᵀ c, G = Sᵀ G_abs.

The per-pose math is in ``*_kernel`` functions of plain arrays (θ as (3,), constants from :func:`chain_constants`)
so that ``numba.njit`` compiles them for the simulated rig. They use only numpy arithmetic on ``theta[i]``, so the
wrappers also call them with θ laid out as (3, ...) to vectorise. Wrappers take (..., 3) and a ``Leg``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hil.leg.drive import moment_arm
from hil.leg.kinematics import jacobian
from hil.leg.params import GRAVITY, LEG, Leg

Array = NDArray[np.float64]


def chain_constants(leg: Leg = LEG) -> tuple[Array, Array, Array]:
    """(lengths, m, c) arrays of the three links (m, kg, COM fraction), for the kernels."""
    return np.asarray(leg.geometry.links), np.asarray(leg.masses.m), np.asarray(leg.masses.c)


def mass_matrix_kernel(theta: Array, lengths: Array, m: Array, c: Array) -> Array:
    """M(θ), 3×3 (kg·m²)."""
    l1, l2, l3 = lengths[0], lengths[1], lengths[2]
    h11 = m[0] * (c[0] * l1) ** 2 + m[0] * l1 * l1 / 12.0 + (m[1] + m[2]) * l1 * l1
    h22 = m[1] * (c[1] * l2) ** 2 + m[1] * l2 * l2 / 12.0 + m[2] * l2 * l2
    h33 = m[2] * (c[2] * l3) ** 2 + m[2] * l3 * l3 / 12.0
    zero = 0.0 * theta[0]  # gives the constant entry θ's shape when the kernel runs vectorised
    d12 = l1 * (m[1] * c[1] + m[2]) * l2 * np.cos(theta[1])
    d13 = l1 * m[2] * c[2] * l3 * np.cos(theta[1] + theta[2])
    d23 = l2 * m[2] * c[2] * l3 * np.cos(theta[2])
    m33 = h33 + zero
    m23 = d23 + h33
    m22 = h22 + 2.0 * d23 + h33
    m13 = d13 + d23 + h33
    m12 = d12 + d13 + h22 + 2.0 * d23 + h33
    m11 = h11 + h22 + h33 + 2.0 * (d12 + d13 + d23)
    return np.array([[m11, m12, m13], [m12, m22, m23], [m13, m23, m33]])


def coriolis_kernel(theta: Array, theta_dot: Array, lengths: Array, m: Array, c: Array) -> Array:
    """C(θ, θ̇)·θ̇, (3,) (N·m): centrifugal and Coriolis torques."""
    l1, l2, l3 = lengths[0], lengths[1], lengths[2]
    h12 = l1 * (m[1] * c[1] + m[2]) * l2
    h13 = l1 * m[2] * c[2] * l3
    h23 = l2 * m[2] * c[2] * l3
    w1 = theta_dot[0]  # absolute link rates φ̇
    w2 = w1 + theta_dot[1]
    w3 = w2 + theta_dot[2]
    s2, s3, s23 = np.sin(theta[1]), np.sin(theta[2]), np.sin(theta[1] + theta[2])
    c1 = -h12 * s2 * w2 * w2 - h13 * s23 * w3 * w3
    c2 = h12 * s2 * w1 * w1 - h23 * s3 * w3 * w3
    c3 = h13 * s23 * w1 * w1 + h23 * s3 * w2 * w2
    return np.array([c1 + c2 + c3, c2 + c3, c3])


def gravity_kernel(theta: Array, lengths: Array, m: Array, c: Array, g: float) -> Array:
    """G(θ) = ∂V/∂θ, (3,) (N·m): the torque the actuators must supply to hold the pose."""
    t1 = theta[0]
    t12 = t1 + theta[1]
    t123 = t12 + theta[2]
    g1 = g * (m[0] * c[0] + m[1] + m[2]) * lengths[0] * np.cos(t1)
    g2 = g * (m[1] * c[1] + m[2]) * lengths[1] * np.cos(t12)
    g3 = g * m[2] * c[2] * lengths[2] * np.cos(t123)
    return np.array([g1 + g2 + g3, g2 + g3, g3])


def _components(x: ArrayLike) -> Array:
    """(..., 3) → (3, ...), the layout in which the kernels vectorise."""
    return np.moveaxis(np.asarray(x, dtype=float), -1, 0)


def mass_matrix(theta: ArrayLike, leg: Leg = LEG) -> Array:
    """M(θ), (..., 3, 3) kg·m²."""
    return np.moveaxis(mass_matrix_kernel(_components(theta), *chain_constants(leg)), (0, 1), (-2, -1))


def coriolis_vector(theta: ArrayLike, theta_dot: ArrayLike, leg: Leg = LEG) -> Array:
    """C(θ, θ̇)·θ̇, (..., 3) N·m."""
    th, td = np.broadcast_arrays(np.asarray(theta, dtype=float), np.asarray(theta_dot, dtype=float))
    return np.moveaxis(coriolis_kernel(_components(th), _components(td), *chain_constants(leg)), 0, -1)


def gravity_torque(theta: ArrayLike, leg: Leg = LEG) -> Array:
    """G(θ), (..., 3) N·m."""
    return np.moveaxis(gravity_kernel(_components(theta), *chain_constants(leg), GRAVITY), 0, -1)


def joint_torque(
    theta: ArrayLike,
    theta_dot: ArrayLike | None = None,
    theta_ddot: ArrayLike | None = None,
    F_z: ArrayLike = 0.0,
    leg: Leg = LEG,
) -> Array:
    """Actuator joint torque τ, (..., 3) N·m.

    Swing (defaults): τ = G(θ). With rates: τ = M θ̈ + C θ̇ + G (a missing θ̇ or θ̈ counts as zero).
    A vertical ground force F_z (N, + pushing the foot up; broadcast over the leading shape) adds −J_yᵀ F_z (stance).
    """
    theta = np.asarray(theta, dtype=float)
    tau = gravity_torque(theta, leg)
    if theta_ddot is not None:
        tau = tau + np.einsum("...ij,...j->...i", mass_matrix(theta, leg), np.asarray(theta_ddot, dtype=float))
    if theta_dot is not None:
        tau = tau + coriolis_vector(theta, theta_dot, leg)
    F_z = np.asarray(F_z, dtype=float)
    if np.any(F_z != 0.0):
        tau = tau - jacobian(theta, leg)[..., 1, :] * F_z[..., None]
    return tau


def cylinder_load(
    theta: ArrayLike,
    theta_dot: ArrayLike | None = None,
    theta_ddot: ArrayLike | None = None,
    F_z: ArrayLike = 0.0,
    leg: Leg = LEG,
) -> Array:
    """HDU force F_L = τ / J_s, (..., 3) N; + means the HDU must push (extend). Arguments as :func:`joint_torque`."""
    theta = np.asarray(theta, dtype=float)
    return joint_torque(theta, theta_dot, theta_ddot, F_z, leg) / moment_arm(theta, leg)


def reflected_mass(theta: ArrayLike, leg: Leg = LEG) -> Array:
    """Link inertia seen by each piston, m_eq,i = M_ii / J_s,i², (..., 3) kg (to add to m_t in the plant)."""
    theta = np.asarray(theta, dtype=float)
    return np.diagonal(mass_matrix(theta, leg), axis1=-2, axis2=-1) / moment_arm(theta, leg) ** 2
