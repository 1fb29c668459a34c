"""Lattice DP (docs/model.md §3.2) against the §5.6 reference values and a brute-force optimum."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from hil.dp.lattice import LatticeSettings, solve, solve_nodes
from hil.dp.nodes import lattice_size, node_tables
from hil.energy.losses import StagePower, trajectory_energy
from hil.leg.params import DEG, LEG
from hil.trajectory import quintic_line, quintic_path, table8_line

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

S1T1 = table8_line("S1T1")  # (0, −0.6) → (0.4, −0.7), 2 s quintic: the §5.6 example


@pytest.fixture(scope="module")
def free_1024():
    result = solve(S1T1, LatticeSettings(n_theta=1024))
    return result, result.joint_trajectory(S1T1)


def energy(joint) -> float:
    return trajectory_energy(joint.t, joint.theta).E_P


def test_sizing_follows_the_hip_moment_arm():
    T = 2.0 / 124
    assert lattice_size(1024, T) == (29, 2)
    assert lattice_size(2048, T) == (56, 4)


def test_free_start_1024_matches_the_reference(free_1024):
    result, joint = free_1024
    assert result.feasible and result.reason == ""
    assert result.cost == pytest.approx(7.940, rel=0.005)  # DP internal node cost
    assert energy(joint) == pytest.approx(7.898, rel=0.01)  # 1 ms grid, LuGre ODE
    assert result.hdu_travel() * 1e3 == pytest.approx([16.1, 31.3, 6.9], abs=0.3)
    assert np.max(result.acceleration_max) <= 0.365
    assert np.all(result.velocity_max <= LEG.limits.v_max)
    assert joint.feasible
    assert np.max(joint.foot_error(S1T1)) < 1e-9


def test_nodes_are_ik_poses_on_the_grid(free_1024):
    result, _ = free_1024
    tables = node_tables(result.X, 1024)
    np.testing.assert_allclose(result.theta, tables.theta[np.arange(len(result.j)), result.j])
    assert np.all(np.abs(np.diff(result.j, 2)) <= result.A)
    assert result.j[1] - result.j[0] in range(-result.A, result.A + 1)  # start at rest


def test_pchip_expansion_keeps_the_energy_and_smooths(free_1024):
    result, linear = free_1024
    cubic = result.joint_trajectory(S1T1, interpolation="pchip")
    assert cubic.feasible
    assert energy(cubic) == pytest.approx(energy(linear), rel=0.002)
    assert np.all(cubic.peak_hdu_rates()[1] < linear.peak_hdu_rates()[1])
    lo = np.minimum(result.theta[:-1, 0], result.theta[1:, 0])
    hi = np.maximum(result.theta[:-1, 0], result.theta[1:, 0])
    k = np.clip(np.searchsorted(result.t, cubic.t, side="right") - 1, 0, len(lo) - 1)
    assert np.all((cubic.theta[:, 0] >= lo[k] - 1e-12) & (cubic.theta[:, 0] <= hi[k] + 1e-12))  # no overshoot


def test_geometric_start_costs_more():
    result = solve(S1T1, LatticeSettings(n_theta=1024, start=-21.07 * DEG))
    assert result.feasible
    assert abs(result.theta[0, 0] - (-21.07 * DEG)) <= 0.5 * (49.521 * DEG / 1023)
    assert energy(result.joint_trajectory(S1T1)) == pytest.approx(8.448, rel=0.01)


def test_paper_sized_grid_freezes_the_hip():
    result = solve(S1T1, LatticeSettings(n_theta=256))
    assert result.feasible
    assert result.hdu_travel()[0] == 0.0
    assert energy(result.joint_trajectory(S1T1)) == pytest.approx(8.811, rel=0.01)


@pytest.mark.slow
def test_free_start_2048_matches_the_reference():
    result = solve(S1T1, LatticeSettings(n_theta=2048))
    assert result.cost == pytest.approx(7.893, rel=0.005)
    assert energy(result.joint_trajectory(S1T1)) == pytest.approx(7.865, rel=0.01)
    assert np.max(result.acceleration_max) <= 0.21


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "reference"), [("S1T2", 4.80), ("S1T3", 4.92), ("S2T3", 5.03), ("S2T1", 4.39)]
)
def test_other_table8_lines(name, reference):
    line = table8_line(name)
    result = solve(line, LatticeSettings(n_theta=1024))
    assert energy(result.joint_trajectory(line)) == pytest.approx(reference, rel=0.01)


def test_stroke_margin_costs_little_then_closes_the_start(free_1024):
    base, _ = free_1024
    margin = solve(S1T1, LatticeSettings(n_theta=1024, margin=0.002))
    assert margin.feasible
    assert margin.cost / base.cost - 1.0 == pytest.approx(0.004, abs=0.002)
    assert solve(S1T1, LatticeSettings(n_theta=1024, margin=0.0036)).feasible
    closed = solve(S1T1, LatticeSettings(n_theta=1024, margin=0.0038))
    assert not closed.feasible
    assert closed.reason.startswith("infeasible: node 0 ") and "no feasible hip angle" in closed.reason
    assert np.all(np.isnan(closed.theta)) and math.isinf(closed.cost)
    with pytest.raises(ValueError, match="infeasible"):
        closed.joint_trajectory(S1T1)


def test_coarse_grid_reports_the_acceleration_limit():
    # the hip bands at the two ends do not overlap, so the hip must move; one lattice unit at N_θ = 256 is too much
    line = quintic_line((0.4, -0.6), (0.0, -0.8), 2.0)
    coarse = solve(line, LatticeSettings(n_theta=256))
    assert not coarse.feasible
    assert "acceleration limits cannot be met with N_θ=256" in coarse.reason
    fine = solve(line, LatticeSettings(n_theta=1024))
    assert fine.feasible and np.all(fine.acceleration_max <= LEG.limits.a_max)


def test_fixed_start_outside_the_band_is_refused():
    result = solve(S1T1, LatticeSettings(n_theta=256, start=-50 * DEG))
    assert not result.feasible and "fixed start θ1(0)=-50.00°" in result.reason


THERE_AND_BACK = quintic_path([(0.0, -0.7), (0.3, -0.65), (0.0, -0.7)], [1.0, 1.0])


def test_cyclic_with_a_fixed_start_closes_the_loop():
    start = -30.0 * DEG
    result = solve(THERE_AND_BACK, LatticeSettings(n_theta=1024, cyclic=True, start=start))
    assert result.feasible and result.j[0] == result.j[-1]
    open_end = solve(THERE_AND_BACK, LatticeSettings(n_theta=1024, start=start))
    assert open_end.j[0] != open_end.j[-1]  # so the constraint did something
    assert result.cost > open_end.cost


@pytest.mark.slow
def test_cyclic_free_start_scans_the_start():
    result = solve(THERE_AND_BACK, LatticeSettings(n_theta=512, cyclic=True))
    assert result.feasible and result.j[0] == result.j[-1]
    assert result.cost >= solve(THERE_AND_BACK, LatticeSettings(n_theta=512)).cost - 1e-9


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="margin"):
        LatticeSettings(margin=-0.001)
    with pytest.raises(ValueError, match="uniformly spaced"):
        solve_nodes(np.array([0.0, 0.1, 0.3]), np.tile([0.0, -0.7], (3, 1)))


def test_recursion_equals_brute_force():
    """On a tiny lattice every admissible j sequence is enumerated; the DP must find the cheapest."""
    n_nodes, n_theta, W, A = 5, 24, 3, 1
    line = table8_line("S1T2").resample(n_nodes)
    settings = LatticeSettings(n_theta=n_theta, n_nodes=n_nodes, W=W, A=A, k_lim=1e3)
    result = solve_nodes(line.t, line.X, settings)
    tables = node_tables(line.X, n_theta)
    power, T = StagePower(), float(line.t[1] - line.t[0])
    best = math.inf
    for j0, controls in itertools.product(range(n_theta), itertools.product(range(-A, A + 1), repeat=n_nodes - 1)):
        w = np.cumsum(controls)  # start at rest: w_0 = 0, w_{k+1} = w_k + a_k
        j = np.concatenate([[j0], j0 + np.cumsum(w)])
        if np.any(np.abs(w) > W) or np.any((j < 0) | (j >= n_theta)):
            continue
        if not tables.feasible[np.arange(n_nodes), j].all():
            continue
        s = tables.s[np.arange(n_nodes), j]
        v = np.diff(s, axis=0) / T
        acc = (s[1:] - 2 * s[:-1] + np.concatenate([s[:1], s[:-2]])) / T**2
        cost = T * power(v).sum() + 1e3 * ((np.abs(v) > 0.1).sum() + (np.abs(acc) > 0.5).sum())
        best = min(best, cost)
    assert result.cost == pytest.approx(best, rel=1e-9)
