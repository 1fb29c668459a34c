"""Foot trajectories: quintic Hermite evaluation, Table-8 lines, random paths timed to the HDU limits, swing gait."""

import numpy as np
import pytest

from hil.leg import kinematics
from hil.leg.drive import moment_arm
from hil.trajectory import (
    HELDOUT_SEEDS,
    TABLE8_LINES,
    FootTrajectory,
    TrajectoryError,
    quintic_line,
    random_set,
    random_via_plan,
    swing_gait,
    table8_line,
    table8_lines,
)
from hil.trajectory.joint import JointTrajectory
from hil.trajectory.quintic import QUINTIC_PEAK_CURVATURE, QUINTIC_PEAK_RATE, quintic_scaling
from hil.trajectory.reference import band_reference, foot_speed_bound

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)


def test_quintic_scaling_is_rest_to_rest_with_known_peaks() -> None:
    tau = np.linspace(0.0, 1.0, 100001)
    s, ds, dds = quintic_scaling(tau)
    np.testing.assert_allclose([s[0], s[-1], ds[0], ds[-1], dds[0], dds[-1]], [0, 1, 0, 0, 0, 0], atol=1e-12)
    assert ds.max() == pytest.approx(QUINTIC_PEAK_RATE, rel=1e-9)
    assert np.abs(dds).max() == pytest.approx(QUINTIC_PEAK_CURVATURE, rel=1e-6)
    np.testing.assert_allclose(np.gradient(s, tau), ds, atol=1e-6)


def test_hermite_nodes_reproduce_a_quintic_exactly_between_nodes() -> None:
    rng = np.random.default_rng(0)
    c = rng.normal(size=(6, 2))
    poly = [np.polynomial.Polynomial(c[:, j]) for j in range(2)]
    t = np.sort(np.concatenate(([0.0, 2.0], rng.uniform(0.0, 2.0, 5))))

    def ev(p_list: list, tq: np.ndarray, d: int) -> np.ndarray:
        return np.stack([p.deriv(d)(tq) if d else p(tq) for p in p_list], axis=-1)

    foot = FootTrajectory("q", "file", t, ev(poly, t, 0), ev(poly, t, 1), ev(poly, t, 2))
    tq = np.linspace(0.0, 2.0, 333)
    np.testing.assert_allclose(foot.position(tq), ev(poly, tq, 0), atol=1e-10)
    np.testing.assert_allclose(foot.velocity(tq), ev(poly, tq, 1), atol=1e-9)
    np.testing.assert_allclose(foot.acceleration(tq), ev(poly, tq, 2), atol=1e-8)


def test_quintic_line_is_analytic_and_resampling_keeps_it() -> None:
    foot = quintic_line((0.0, -0.6), (0.4, -0.7), 2.0)
    assert len(foot) == 2001 and foot.duration == 2.0 and foot.source == "table8"
    np.testing.assert_allclose(foot.travel, [0.4, 0.1], atol=1e-15)
    mid = foot.position(1.0)
    np.testing.assert_allclose(mid, [0.2, -0.65], atol=1e-15)
    np.testing.assert_allclose(foot.velocity(1.0), np.array([0.4, -0.1]) * QUINTIC_PEAK_RATE / 2.0, atol=1e-12)
    coarse = foot.resample(125)
    assert len(coarse) == 125
    np.testing.assert_allclose(coarse.t[1], 2.0 / 124)
    tq = np.linspace(0, 2, 777)
    np.testing.assert_allclose(coarse.position(tq), foot.position(tq), atol=1e-14)
    # (the 1 ms grid loses ~1e-8 m/s² to cancellation in the quintic coefficients)
    np.testing.assert_allclose(coarse.acceleration(tq), foot.acceleration(tq), atol=1e-7)
    fine = foot.resample_dt(0.3)
    np.testing.assert_allclose(fine.t, [0, 0.3, 0.6, 0.9, 1.2, 1.5, 1.8, 2.0])
    # non-cyclic: holds its end points outside [0, T]
    np.testing.assert_allclose(foot.position([-1.0, 5.0]), [[0.0, -0.6], [0.4, -0.7]])
    np.testing.assert_allclose(foot.velocity([-1.0, 5.0]), 0.0)


def test_sampled_data_gets_spline_derivatives() -> None:
    t = np.linspace(0.0, 1.0, 201)
    X = np.stack([0.1 * np.sin(t), -0.7 + 0.05 * t**2], axis=1)
    foot = FootTrajectory("s", "file", t, X)
    tq = np.linspace(0.05, 0.95, 50)
    np.testing.assert_allclose(foot.velocity(tq)[:, 0], 0.1 * np.cos(tq), atol=1e-6)
    np.testing.assert_allclose(foot.acceleration(tq)[:, 1], 0.1, atol=1e-4)


@pytest.mark.parametrize(
    ("t", "X", "cyclic"),
    [
        ([0.0], [[0, -0.7]], False),
        ([0.1, 0.2], [[0, -0.7], [0, -0.7]], False),
        ([0.0, 0.0], [[0, -0.7], [0, -0.7]], False),
        ([0.0, 1.0], [[0, -0.7], [np.nan, -0.7]], False),
        ([0.0, 1.0], [[0, -0.7], [0.1, -0.7]], True),
    ],
)
def test_bad_trajectories_are_refused(t: list, X: list, cyclic: bool) -> None:
    with pytest.raises(TrajectoryError):
        FootTrajectory("bad", "file", np.array(t), np.array(X), cyclic=cyclic)


def test_table8_lines() -> None:
    lines = table8_lines()
    assert [f.name for f in lines] == ["S1T1", "S1T2", "S1T3", "S2T1", "S2T3"]
    assert table8_line("S2T2").name == "S1T2"
    for foot in lines:
        start, end = TABLE8_LINES[foot.name]
        np.testing.assert_allclose(foot.X[[0, -1]], [start, end], atol=1e-15)
        assert foot.duration == 2.0
        # every Table-8 point is reachable: the hip band exists all along the line
        assert np.all(np.isfinite(kinematics.hip_band(foot.resample(41).X)[0]))
    with pytest.raises(KeyError, match="S1T1"):
        table8_line("S9T9")


def _within_hdu_limits(joint: JointTrajectory, slack: float = 1.0) -> None:
    assert joint.feasible, joint.reason
    v, a = joint.peak_hdu_rates()
    assert np.all(v <= 0.1 * slack) and np.all(a <= 0.5 * slack), (v, a)


def test_random_path_is_deterministic_reachable_and_within_limits() -> None:
    plan = random_via_plan(np.random.default_rng(1), 4)
    again = random_via_plan(np.random.default_rng(1), 4)
    np.testing.assert_array_equal(plan.points, again.points)
    np.testing.assert_array_equal(plan.durations, again.durations)
    foot = plan.foot("r")
    ref = plan.reference()
    np.testing.assert_allclose(ref.foot_positions(), foot.X, atol=1e-12)
    _within_hdu_limits(ref)
    v, a = ref.peak_hdu_rates()
    # the durations are the shortest that meet 80 % of a limit on some HDU of each segment
    assert max(v.max() / 0.1, a.max() / 0.5) == pytest.approx(0.8, rel=0.02)
    # the foot is at rest at each via point
    np.testing.assert_allclose(foot.velocity(np.cumsum(plan.durations)), 0.0, atol=1e-12)
    # straight segments stay in the workspace
    assert np.all(np.isfinite(kinematics.hip_band(foot.resample(200).X)[0]))


def test_random_sets_use_disjoint_seeds() -> None:
    train = random_set(1, 2, n_points=3)
    longer = random_set(1, 3, n_points=3)
    np.testing.assert_array_equal(train[1].X, longer[1].X)
    assert not np.array_equal(train[0].X[-1], train[1].X[-1])
    assert {f.source for f in train} == {"random"}
    held = random_set(min(HELDOUT_SEEDS), 1, n_points=3, heldout=True)
    assert held[0].source == "heldout" and held[0].name.startswith("heldout-")
    with pytest.raises(ValueError, match="reserved"):
        random_set(min(HELDOUT_SEEDS), 1, n_points=3)
    with pytest.raises(ValueError, match="not reserved"):
        random_set(1, 1, n_points=3, heldout=True)


def test_swing_gait_is_periodic_smooth_and_within_limits() -> None:
    gait = swing_gait(cycles=2)
    assert gait.cyclic and gait.source == "gait" and gait.duration == 8.0
    T = 4.0
    tq = np.linspace(0.0, 8.0, 4001)
    np.testing.assert_allclose(gait.position(tq + T), gait.position(tq), atol=1e-12)
    np.testing.assert_allclose(gait.velocity(tq + 8.0), gait.velocity(tq), atol=1e-12)
    # C¹: velocity continuous across the wrap and every phase switch
    for t_switch in (0.0, 1.0, 2.0, 4.0):
        np.testing.assert_allclose(gait.velocity(t_switch - 1e-9), gait.velocity(t_switch + 1e-9), atol=1e-6)
    h = 1e-6
    np.testing.assert_allclose((gait.position(tq + h) - gait.position(tq - h)) / (2 * h), gait.velocity(tq), atol=1e-7)
    np.testing.assert_allclose(gait.X[:, 1].max(), -0.70, atol=1e-12)  # lifts by the step height
    np.testing.assert_allclose(gait.travel, [0.2, 0.05], atol=1e-12)
    _within_hdu_limits(band_reference(gait))
    with pytest.raises(TrajectoryError, match="longer period"):
        swing_gait(period=0.4)
    with pytest.raises(TrajectoryError, match="workspace"):
        swing_gait(ground_y=-0.95)


def test_foot_speed_bound_is_a_true_upper_bound() -> None:
    rng = np.random.default_rng(5)
    X, theta = kinematics.sample_workspace(200, rng)
    # any in-limit pose and HDU rates within ±v_max give a foot speed under the bound in that direction
    s_dot = rng.uniform(-0.1, 0.1, (200, 3))
    X_dot = np.einsum("nij,nj->ni", kinematics.jacobian(theta), s_dot / moment_arm(theta))
    bound = foot_speed_bound(X, X_dot)
    assert np.all(np.linalg.norm(X_dot, axis=1) <= bound * (1 + 1e-9))
    # and it is attained (to the hip-grid resolution) by a vertex of the speed box
    corner = 0.1 * np.sign(np.einsum("ni,nij->nj", X_dot, kinematics.jacobian(theta) / moment_arm(theta)[:, None]))
    reach = np.einsum(
        "ni,ni->n",
        X_dot / np.linalg.norm(X_dot, axis=1, keepdims=True),
        np.einsum("nij,nj->ni", kinematics.jacobian(theta), corner / moment_arm(theta)),
    )
    assert np.all(reach <= bound * (1 + 1e-9))
    assert np.all(np.isnan(foot_speed_bound(np.array([[2.0, 0.0]]), np.array([[1.0, 0.0]]))))
