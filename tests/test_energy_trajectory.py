"""trajectory_energy: energies of sampled joint trajectories, and the docs/model.md §5.6 geometric-method example."""

import numpy as np
import pytest

from hil.baselines.geometric import geometric_ik
from hil.energy.losses import LOSS_KINDS, model_p_power, model_s_power, trajectory_energy
from hil.leg.drive import joint_angle, moment_arm
from hil.leg.dynamics import cylinder_load
from hil.leg.kinematics import foot_position, within_limits
from hil.leg.params import GRAVITY, LEG, LUGRE_PLAUSIBLE, LUGRE_PRINTED
from hil.trajectory.quintic import quintic_line

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)


def example_line() -> tuple[np.ndarray, np.ndarray]:
    """(0, −0.6) → (0.4, −0.7) in 2 s, quintic rest-to-rest timing, 1 ms grid (docs/model.md §5.6)."""
    foot = quintic_line((0.0, -0.6), (0.4, -0.7), 2.0, dt=1e-3)
    assert foot.t.size == 2001
    return foot.t, foot.X


def test_geometric_example_matches_model_md() -> None:
    t, X = example_line()
    theta = geometric_ik(X)
    np.testing.assert_allclose(foot_position(theta), X, atol=1e-12)
    assert np.all(within_limits(theta))
    report = trajectory_energy(t, theta, friction=LUGRE_PLAUSIBLE)
    e_p, e_s = report.E_P, report.E_S
    assert e_p == pytest.approx(9.981, abs=5e-4)
    kinds = [report.energy_P[k].sum() for k in LOSS_KINDS]
    np.testing.assert_allclose(kinds, [1.126, 3.240, 5.615], atol=5e-4)
    np.testing.assert_allclose(report.energy_P_hdu, [1.92, 6.02, 2.04], atol=5e-3)
    assert e_s == pytest.approx(368.9, abs=0.05)
    printed = trajectory_energy(t, theta, friction=LUGRE_PRINTED)
    e_printed = printed.E_P
    assert e_printed == pytest.approx(4.367, abs=5e-4)
    assert printed.energy_P["friction"].sum() < 2e-3  # the printed bristles never develop (docs/model.md §2.7)


def test_constant_velocity_approaches_steady_state_power() -> None:
    """HDUs at constant speed: energy → P_ss·T once the bristles have settled (a few ms)."""
    v = np.array([0.02, -0.05, 0.08])
    t = np.linspace(0.0, 0.2, 401)
    s = 0.24 + v * t[:, None]
    theta = joint_angle(s)
    report = trajectory_energy(t, theta, F_L=0.0)
    np.testing.assert_allclose(report.hdu_velocity, np.broadcast_to(v, (401, 3)), rtol=1e-8)
    steady = model_p_power(v).total * 0.2
    np.testing.assert_allclose(report.energy_P_hdu, steady, rtol=2e-3)
    np.testing.assert_allclose(report.energy_S, model_s_power(v) * 0.2, rtol=1e-8)
    assert report.power_P.total.shape == (401, 3)


def test_analytic_rates_agree_with_finite_differences() -> None:
    t, X = example_line()
    theta = geometric_ik(X)
    theta_dot = np.gradient(theta, t, axis=0)
    fd = trajectory_energy(t, theta)
    an = trajectory_energy(t, theta, theta_dot=theta_dot)
    np.testing.assert_allclose(an.hdu_velocity, moment_arm(theta) * theta_dot)
    e_an, e_fd = an.E_P, fd.E_P
    assert e_an == pytest.approx(e_fd, rel=1e-3)


def potential_energy(theta: np.ndarray) -> np.ndarray:
    l1, l2, l3 = LEG.geometry.links
    (m1, m2, m3), (c1, c2, c3) = LEG.masses.m, LEG.masses.c
    phi = np.cumsum(theta, axis=-1)
    y1, y2, y3 = l1 * np.sin(phi[..., 0]), l2 * np.sin(phi[..., 1]), l3 * np.sin(phi[..., 2])
    return GRAVITY * (m1 * c1 * y1 + m2 * (y1 + c2 * y2) + m3 * (y1 + y2 + c3 * y3))


def test_default_load_is_swing_gravity() -> None:
    """Model S subtracts the work done on the load: with the gravity load that is exactly the change of V."""
    t, X = example_line()
    theta = geometric_ik(X)
    report = trajectory_energy(t, theta)
    np.testing.assert_allclose(report.load_force, cylinder_load(theta))
    unloaded = trajectory_energy(t, theta, F_L=0.0)
    delta_v = potential_energy(theta[-1]) - potential_energy(theta[0])
    assert abs(delta_v) > 0.1
    load_work = unloaded.E_S - report.E_S
    assert load_work == pytest.approx(delta_v, rel=1e-4)


@pytest.mark.parametrize(
    ("t", "theta", "match"),
    [
        (np.zeros(1), np.zeros((1, 3)), "N ≥ 2"),
        (np.linspace(0, 1, 5), np.zeros((4, 3)), "shape"),
        (np.array([0.0, 1.0, 1.0]), np.zeros((3, 3)), "strictly increasing"),
        (np.linspace(0, 1, 3), np.array([[0, 0, 0], [np.nan, 0, 0], [0, 0, 0]]), "index 1"),
    ],
)
def test_bad_trajectories_rejected(t: np.ndarray, theta: np.ndarray, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        trajectory_energy(t, theta)
