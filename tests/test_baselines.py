"""Comparison IK methods against docs/model.md §5.4-5.6 (example line S1T1: (0, −0.6) → (0.4, −0.7), 2 s quintic,
1 ms)."""

import numpy as np
import pytest

from hil.baselines.dls import CLIK_GAIN, dls
from hil.baselines.geometric import geometric, geometric_ik, geometric_start
from hil.baselines.gradient import (
    STEP_SI,
    TOLERANCE_FRACTION,
    gradient_descent,
    joint_limit_gradient,
    null_space_projection,
)
from hil.energy.losses import trajectory_energy
from hil.leg import kinematics
from hil.leg.params import DEG, LEG
from hil.trajectory import JointTrajectory, table8_line, table8_lines

# untimed, yet run by the timed worker: it balances the two workers' shares (tests/conftest.py)


@pytest.fixture(scope="module")
def s1t1():
    return table8_line("S1T1")


@pytest.fixture(scope="module")
def runs(s1t1) -> dict[str, JointTrajectory]:
    return {
        "geometric": geometric(s1t1),
        "dls": dls(s1t1),
        "clik": dls(s1t1, gain=CLIK_GAIN),
        "gradient": gradient_descent(s1t1),
        "null-space": null_space_projection(s1t1),
    }


def test_geometric_reference_poses() -> None:
    pose = np.array([-30.0, -90.0, 45.0]) * DEG
    np.testing.assert_allclose(
        geometric_ik(kinematics.foot_position(pose)) / DEG, [-29.570, -90.007, 44.064], atol=1e-3
    )
    table = {
        (0.0, -0.6): (-21.07, -133.49, 64.56),
        (0.0, -0.7): (-32.58, -112.05, 54.63),
        (0.0, -0.8): (-45.39, -87.42, 42.81),
        (0.4, -0.6): (-1.44, -107.19, 52.32),
        (0.4, -0.7): (-16.53, -85.71, 41.98),
        (0.4, -0.8): (-34.29, -57.26, 28.12),
    }
    X = np.array(list(table))
    theta = geometric_ik(X)
    np.testing.assert_allclose(theta / DEG, np.array(list(table.values())), atol=0.01)
    # O, H and I collinear, and the foot exact
    l1, l2, _ = LEG.geometry.links
    H = l1 * np.stack([np.cos(theta[:, 0]), np.sin(theta[:, 0])], 1) + l2 * np.stack(
        [np.cos(theta[:, 0] + theta[:, 1]), np.sin(theta[:, 0] + theta[:, 1])], 1
    )
    np.testing.assert_allclose(H[:, 0] * X[:, 1] - H[:, 1] * X[:, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(kinematics.foot_position(theta), X, atol=1e-14)
    assert np.all(np.isnan(geometric_ik(np.array([[0.0, -0.1], [0.0, -1.2]]))))


def test_geometric_flags_the_hip_limit_on_s2t1() -> None:
    run = geometric(table8_line("S2T1"))
    assert not run.feasible
    assert "hip limit violated" in run.reason and "θ1 = -1.44° > -4.618°" in run.reason
    for foot in table8_lines():
        if foot.name != "S2T1":
            assert geometric(foot).feasible, foot.name


def test_hdu_travel_and_foot_error_match_the_reference(s1t1, runs) -> None:
    expected = {  # docs/model.md §5.6: travel hip/knee/ankle (mm), max foot error (mm)
        "geometric": ((17.6, 32.6, 18.0), 0.0),
        "dls": ((13.2, 33.7, 9.3), 1.59),
        "clik": ((13.4, 34.0, 9.5), 0.18),
    }
    for name, (travel, error) in expected.items():
        run = runs[name]
        assert run.feasible, (name, run.reason)
        np.testing.assert_allclose(run.hdu_travel * 1e3, travel, atol=0.06, err_msg=name)
        assert run.foot_error(s1t1).max() * 1e3 == pytest.approx(error, abs=0.006), name
    # all start from the geometric pose, on the 1 ms grid
    for run in runs.values():
        np.testing.assert_allclose(run.theta[0], geometric_start(s1t1), atol=1e-15)
        assert len(run.t) == 2001


def test_open_loop_dls_drifts_and_clik_does_not(s1t1, runs) -> None:
    drift = runs["dls"].foot_error(s1t1)
    clik = runs["clik"].foot_error(s1t1)
    assert drift[-1] > 1e-3 and clik[-1] < 1e-4  # CLIK pulls the error back when the foot comes to rest


def test_paper_gradient_descent_hovers_at_its_tolerance(s1t1, runs) -> None:
    run = runs["gradient"]
    delta = TOLERANCE_FRACTION * np.max(s1t1.travel)
    error = run.foot_error(s1t1)
    assert run.feasible
    assert error.max() < delta and error.max() > 0.9 * delta
    assert pytest.approx(0.3046, rel=1e-3) == STEP_SI
    # a tighter tolerance tracks better; too few iterations is reported, not hidden
    tight = gradient_descent(s1t1.resample(101), tolerance=1e-4)
    assert tight.foot_error(s1t1.resample(101)).max() < 1e-4
    stuck = gradient_descent(s1t1.resample(101), tolerance=1e-9, max_iterations=2)
    assert not stuck.feasible and "no convergence" in stuck.reason


def test_null_space_projection_tracks_and_pulls_towards_mid_range(s1t1, runs) -> None:
    run = runs["null-space"]
    assert run.feasible and run.foot_error(s1t1).max() < 1e-5
    lo, hi = kinematics.joint_limits()
    w = lambda th: np.sum(((th - (lo + hi) / 2) / (hi - lo)) ** 2, axis=-1)  # noqa: E731
    assert w(run.theta[-1]) < w(runs["clik"].theta[-1])
    th = np.array([-0.5, -1.5, 0.8])
    h = 1e-6
    numeric = [(w(th + h * e) - w(th - h * e)) / (2 * h) for e in np.eye(3)]
    np.testing.assert_allclose(joint_limit_gradient(th), numeric, rtol=1e-6)


def test_energies_match_the_reference(runs) -> None:
    expected = {"geometric": 9.981, "dls": 8.484, "clik": 8.660}  # docs/model.md §5.6, model P, plausible LuGre
    for name, energy in expected.items():
        run = runs[name]
        assert pytest.approx(energy, rel=0.01) == trajectory_energy(run.t, run.theta).E_P, name


def test_energies_on_the_other_table8_lines() -> None:
    expected = {"S1T2": (7.31, 5.15), "S1T3": (10.52, 7.80), "S2T1": (8.09, 4.86), "S2T3": (6.69, 5.42)}
    for name, (geo, least) in expected.items():
        foot = table8_line(name)
        for run, energy in ((geometric(foot), geo), (dls(foot), least)):
            assert pytest.approx(energy, rel=0.01) == trajectory_energy(run.t, run.theta).E_P, (name, run.method)
