"""Leg geometry against docs/model.md §5.1-5.5 reference values."""

import numpy as np
import pytest

from hil.leg import drive
from hil.leg import kinematics as kin
from hil.leg.params import DEG, LEG

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

POSE = np.array([-30.0, -90.0, 45.0]) * DEG


def test_drive_map_reference_values() -> None:
    np.testing.assert_allclose(drive.hdu_length(POSE), [0.249347, 0.243299, 0.247977], atol=1e-6)
    np.testing.assert_allclose(drive.moment_arm(POSE), [-0.082895, 0.043964, -0.045804], atol=1e-6)
    np.testing.assert_allclose(drive.moment_arm_derivative(POSE), [-0.017380, 0.001802, -0.004171], atol=1e-6)
    np.testing.assert_allclose(drive.joint_angle(drive.hdu_length(POSE)), POSE, atol=1e-12)


def test_joint_limits_map_onto_stroke_ends() -> None:
    lo, hi = kin.joint_limits()
    s_lo, s_hi = drive.hdu_length(lo), drive.hdu_length(hi)
    # hip and ankle shorten with increasing angle, the knee lengthens (docs/model.md §1.3)
    np.testing.assert_allclose(s_lo, [0.282, 0.212, 0.282], atol=5e-7)
    np.testing.assert_allclose(s_hi, [0.212, 0.282, 0.212], atol=5e-7)


def test_forward_kinematics_and_jacobians() -> None:
    np.testing.assert_allclose(kin.foot_position(POSE), [0.197724, -0.765235], atol=1e-6)
    np.testing.assert_allclose(
        kin.jacobian(POSE), [[0.765235, 0.615235, 0.346767], [0.197724, -0.062084, 0.092916]], atol=1e-6
    )
    np.testing.assert_allclose(kin.jacobian_dot_qdot(POSE, [0.5, -1.0, 0.8]), [-0.034564, 0.135826], atol=1e-6)


def test_ik_reference_values() -> None:
    X = kin.foot_position(POSE)
    np.testing.assert_allclose(kin.ik_hip(X, POSE[0]), POSE, atol=1e-12)
    np.testing.assert_allclose(kin.ik_knee(X, POSE[1], 1) / DEG, [-30, -90, 45], atol=1e-9)
    np.testing.assert_allclose(kin.ik_knee(X, POSE[1], -1) / DEG, [-29.147, -90, 43.122], atol=1e-3)
    np.testing.assert_allclose(kin.ik_ankle(X, POSE[2], -1) / DEG, [-30, -90, 45], atol=1e-9)
    np.testing.assert_allclose(kin.ik_ankle(X, POSE[2], 1) / DEG, [-121.03, 41.52, 45], atol=1e-2)
    assert not kin.within_limits(kin.ik_ankle(X, POSE[2], 1))


def test_derivatives_match_central_differences() -> None:
    rng = np.random.default_rng(1)
    theta = kin.sample_joint_box(200, rng)
    h = 1e-6
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        fd = (kin.foot_position(theta + e) - kin.foot_position(theta - e)) / (2 * h)
        np.testing.assert_allclose(kin.jacobian(theta)[..., j], fd, atol=1e-8)
    qd = rng.normal(size=(200, 3))
    fd = (kin.jacobian(theta + h * qd) - kin.jacobian(theta - h * qd)) / (2 * h)
    np.testing.assert_allclose(kin.jacobian_dot_qdot(theta, qd), np.einsum("nij,nj->ni", fd, qd), atol=1e-7)
    fd = (drive.moment_arm(theta + h) - drive.moment_arm(theta - h)) / (2 * h)
    np.testing.assert_allclose(drive.moment_arm_derivative(theta), fd, atol=1e-7)


@pytest.mark.parametrize(
    ("solve", "joint", "branches"), [(kin.ik_hip, 0, (1, -1)), (kin.ik_knee, 1, (1, -1)), (kin.ik_ankle, 2, (-1, 1))]
)
def test_ik_round_trip_on_random_poses(solve, joint: int, branches: tuple[int, int]) -> None:
    rng = np.random.default_rng(joint)
    theta = kin.sample_joint_box(10_000, rng)
    X = kin.foot_position(theta)
    recovered = np.zeros(len(theta), dtype=bool)
    for branch in branches:
        sol = solve(X, theta[:, joint], branch)
        valid = np.all(np.isfinite(sol), axis=1)
        assert valid.mean() > 0.99
        err = np.linalg.norm(kin.foot_position(sol[valid]) - X[valid], axis=1)
        assert err.max() < 1e-12
        recovered |= np.all(np.abs(sol - theta) < 1e-9, axis=1)
    assert recovered.all()  # one of the two branches is the original pose, every time


def test_hip_band_at_table8_points() -> None:
    points = np.array([[0, -0.6], [0, -0.7], [0, -0.8], [0.4, -0.6], [0.4, -0.7], [0.4, -0.8]])
    lo, hi = kin.hip_band(points)
    np.testing.assert_allclose(lo / DEG, [-42.42, -54.14, -54.14, -34.91, -54.14, -54.14], atol=0.01)
    np.testing.assert_allclose(hi / DEG, [-4.62, -18.38, -36.05, -4.62, -7.45, -28.97], atol=0.01)


def test_nearest_feasible_hip_clamps_into_band() -> None:
    X = np.array([0.0, -0.6])
    lo, hi = kin.hip_band(X)
    assert kin.nearest_feasible_hip(X, -50 * DEG) == pytest.approx(lo, abs=1e-9)
    assert kin.nearest_feasible_hip(X, 0.0) == pytest.approx(hi, abs=1e-9)
    assert kin.nearest_feasible_hip(X, -20 * DEG) == -20 * DEG
    assert np.isnan(kin.nearest_feasible_hip(np.array([2.0, 2.0]), 0.0))


def test_workspace_sampling_stays_reachable() -> None:
    X, theta = kin.sample_workspace(2000, np.random.default_rng(3))
    assert kin.within_limits(theta).all()
    np.testing.assert_allclose(kin.foot_position(theta), X, atol=1e-12)
    # docs/model.md §5.3 bounds: x ∈ [−0.493, 0.906], y ∈ [−0.912, 0.094]
    assert X[:, 0].min() > -0.494 and X[:, 0].max() < 0.907
    assert X[:, 1].min() > -0.913 and X[:, 1].max() < 0.095
    assert X[:, 0].max() - X[:, 0].min() > 1.2


def test_parameter_digest_is_stable_and_sensitive() -> None:
    from dataclasses import replace

    assert LEG.digest() == LEG.digest()
    assert replace(LEG, friction=replace(LEG.friction, F_c=41.0)).digest() != LEG.digest()
