"""Leg rigid-body dynamics (docs/model.md §4.4): reference values, independent Lagrangian checks, numba kernels."""

import numba
import numpy as np
import pytest

from hil.leg.drive import moment_arm
from hil.leg.dynamics import (
    chain_constants,
    coriolis_kernel,
    coriolis_vector,
    cylinder_load,
    gravity_kernel,
    gravity_torque,
    joint_torque,
    mass_matrix,
    mass_matrix_kernel,
    reflected_mass,
)
from hil.leg.kinematics import foot_position, sample_joint_box
from hil.leg.params import DEG, GRAVITY, LEG

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

TEST_POSE = np.array([-30.0, -90.0, 45.0]) * DEG
GC_START = np.array([-21.07, -133.49, 64.56]) * DEG  # geometric method at (0, −0.6)


def com_positions(theta: np.ndarray) -> np.ndarray:
    """Link COMs (..., 3 links, 2), written from the link geometry alone (independent of the kernels)."""
    lengths, _, c = chain_constants()
    phi = np.cumsum(theta, axis=-1)
    u = np.stack([np.cos(phi), np.sin(phi)], axis=-1) * lengths[:, None]
    joints = np.cumsum(u, axis=-2) - u  # proximal joint of each link
    return joints + c[:, None] * u


def kinetic_energy(theta: np.ndarray, theta_dot: np.ndarray, eps: float = 1e-6) -> float:
    """½ Σ m |v_c|² + ½ Σ I ω², with COM velocities by central differences along θ̇."""
    lengths, m, _ = chain_constants()
    v_c = (com_positions(theta + eps * theta_dot) - com_positions(theta - eps * theta_dot)) / (2 * eps)
    omega = np.cumsum(theta_dot)
    return 0.5 * float(np.sum(m * np.sum(v_c**2, axis=-1)) + np.sum(m * lengths**2 / 12 * omega**2))


def potential_energy(theta: np.ndarray) -> np.ndarray:
    _, m, _ = chain_constants()
    return GRAVITY * np.sum(m * com_positions(theta)[..., 1], axis=-1)


def test_reference_gravity_and_cylinder_loads() -> None:
    np.testing.assert_allclose(gravity_torque(TEST_POSE), [11.338, -1.661, 0.164], atol=5e-4)
    np.testing.assert_allclose(cylinder_load(TEST_POSE), [-136.8, -37.8, -3.6], atol=0.05)


def test_reference_reflected_masses() -> None:
    np.testing.assert_allclose(np.diag(mass_matrix(GC_START)), [0.366, 0.122, 0.013], atol=5e-4)
    np.testing.assert_allclose(np.abs(moment_arm(GC_START)) * 1e3, [84.8, 28.6, 44.5], atol=0.05)
    np.testing.assert_allclose(reflected_mass(GC_START), [50.9, 148.2, 6.8], atol=0.05)


def test_mass_matrix_gives_kinetic_energy_of_the_links() -> None:
    rng = np.random.default_rng(3)
    theta = sample_joint_box(20, rng)
    for th, td in zip(theta, rng.normal(0, 1.0, (20, 3)), strict=True):
        M = mass_matrix(th)
        np.testing.assert_allclose(M, M.T, atol=1e-15)
        assert 0.5 * td @ M @ td == pytest.approx(kinetic_energy(th, td), rel=1e-8)
        assert np.all(np.linalg.eigvalsh(M) > 0)


def test_gravity_is_gradient_of_potential() -> None:
    theta = sample_joint_box(20, np.random.default_rng(4))
    eps = 1e-6
    grad = np.stack(
        [(potential_energy(theta + eps * e) - potential_energy(theta - eps * e)) / (2 * eps) for e in np.eye(3)], -1
    )
    np.testing.assert_allclose(gravity_torque(theta), grad, atol=1e-7)


def test_coriolis_matches_lagrange_equations() -> None:
    """Cθ̇ = Ṁθ̇ − ½ ∂(θ̇ᵀMθ̇)/∂θ with the derivatives of M by central differences."""
    rng = np.random.default_rng(5)
    eps = 1e-6
    for th, td in zip(sample_joint_box(20, rng), rng.normal(0, 1.5, (20, 3)), strict=True):
        M_dot = (mass_matrix(th + eps * td) - mass_matrix(th - eps * td)) / (2 * eps)
        dT = [td @ (mass_matrix(th + eps * e) - mass_matrix(th - eps * e)) @ td / (2 * eps) for e in np.eye(3)]
        expected = M_dot @ td - 0.5 * np.array(dT)
        np.testing.assert_allclose(coriolis_vector(th, td), expected, atol=1e-7)


def test_unforced_gravity_free_motion_conserves_energy() -> None:
    def accel(th: np.ndarray, td: np.ndarray) -> np.ndarray:
        return np.linalg.solve(mass_matrix(th), -coriolis_vector(th, td))

    th, td = GC_START.copy(), np.array([2.0, -3.0, 4.0])
    energy0 = 0.5 * td @ mass_matrix(th) @ td
    h = 1e-3
    for _ in range(500):
        k1 = (td, accel(th, td))
        k2 = (td + h / 2 * k1[1], accel(th + h / 2 * k1[0], td + h / 2 * k1[1]))
        k3 = (td + h / 2 * k2[1], accel(th + h / 2 * k2[0], td + h / 2 * k2[1]))
        k4 = (td + h * k3[1], accel(th + h * k3[0], td + h * k3[1]))
        th = th + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        td = td + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    assert np.max(np.abs(th - GC_START)) > 0.5  # it really moved
    assert 0.5 * td @ mass_matrix(th) @ td == pytest.approx(energy0, rel=1e-8)


def test_joint_torque_modes() -> None:
    rng = np.random.default_rng(6)
    th = sample_joint_box(8, rng)
    td, tdd = rng.normal(0, 1, (8, 3)), rng.normal(0, 5, (8, 3))
    np.testing.assert_allclose(joint_torque(th), gravity_torque(th))
    dyn = np.einsum("nij,nj->ni", mass_matrix(th), tdd) + coriolis_vector(th, td) + gravity_torque(th)
    np.testing.assert_allclose(joint_torque(th, td, tdd), dyn, rtol=1e-12)
    # stance: the actuators' extra torque balances a ground force F_z on the foot, by virtual work δW = F_z·δy
    eps, F_z = 1e-6, 300.0
    y = [foot_position(th + eps * e)[:, 1] - foot_position(th - eps * e)[:, 1] for e in np.eye(3)]
    dy = np.stack(y, -1) / (2 * eps)
    np.testing.assert_allclose(joint_torque(th, F_z=F_z) - gravity_torque(th), -F_z * dy, atol=1e-6)
    np.testing.assert_allclose(cylinder_load(th, td, tdd), dyn / moment_arm(th), rtol=1e-12)


def test_wrappers_vectorise_over_leading_shape() -> None:
    th = sample_joint_box(12, np.random.default_rng(7)).reshape(3, 4, 3)
    M = mass_matrix(th)
    assert M.shape == (3, 4, 3, 3)
    np.testing.assert_allclose(M[1, 2], mass_matrix(th[1, 2]))
    assert gravity_torque(th).shape == (3, 4, 3)
    assert coriolis_vector(th, np.ones(3)).shape == (3, 4, 3)
    assert reflected_mass(th).shape == (3, 4, 3)


def test_numba_kernels_equal_wrappers() -> None:
    mass_nb, cor_nb, grav_nb = numba.njit(mass_matrix_kernel), numba.njit(coriolis_kernel), numba.njit(gravity_kernel)
    lengths, m, c = chain_constants(LEG)
    rng = np.random.default_rng(8)
    for th, td in zip(sample_joint_box(10, rng), rng.normal(0, 1, (10, 3)), strict=True):
        np.testing.assert_allclose(mass_nb(th, lengths, m, c), mass_matrix(th), rtol=1e-13)
        np.testing.assert_allclose(cor_nb(th, td, lengths, m, c), coriolis_vector(th, td), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(grav_nb(th, lengths, m, c, GRAVITY), gravity_torque(th), rtol=1e-13)
