"""Servo-valve flow law (hil.leg.valve): inverse round trip, no-load speeds, numba kernel agreement, the lines in
series with the edges (model P's pipe loss, dissipated by the rig's valve law)."""

from __future__ import annotations

from dataclasses import replace

import numba
import numpy as np
import pytest
from scipy.optimize import brentq

from hil.energy.hydraulics import flow_paths, line_coefficients, line_drop_kernel
from hil.leg.params import LEG
from hil.leg.valve import (
    flow_gain,
    no_load_speeds,
    spool_position,
    supply_flow,
    valve_command_for_flow,
    valve_flow_kernel,
    valve_flows,
)

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

H = LEG.hdu


def test_inverse_round_trip() -> None:
    rng = np.random.default_rng(1)
    v = rng.uniform(-0.2, 0.2, 2000)
    p1 = rng.uniform(0.0, 7.0e6, 2000)
    p2 = rng.uniform(0.0, 7.0e6, 2000)
    u = valve_command_for_flow(v, p1, p2)
    assert np.all(np.abs(u) < H.u_max)  # inside range, so the round trip is exact
    q1, q2 = valve_flows(u, p1, p2, lines=None)  # the bare valve's inverse (lines=None on both sides)
    receiving = np.where(v >= 0, q1, -q2)
    want = np.where(v >= 0, H.A1 * v, H.A2 * np.abs(v))
    np.testing.assert_allclose(receiving, want, rtol=0, atol=1e-9 * H.A1)
    np.testing.assert_allclose(receiving / np.where(v >= 0, H.A1, H.A2), np.abs(v), rtol=1e-9, atol=1e-12)


def test_inverse_is_finite_at_supply_pressure() -> None:
    u = valve_command_for_flow([0.05, -0.05], [H.p_s + 1e5, 0.0], [0.0, H.p_s + 1e5])
    assert np.all(np.isfinite(u))
    assert u[0] > 0 > u[1]


def test_no_load_speeds_match_model_md() -> None:
    v_ext, v_ret = no_load_speeds()
    assert v_ext == pytest.approx(0.408, abs=5e-4)
    assert v_ret == pytest.approx(-0.326, abs=5e-4)


def test_no_load_speeds_from_flow_equations() -> None:
    """Steady state found from the forward law alone: q1 = A1 v, q2 = A2 v, p1 A1 = p2 A2 (p1 from q1)."""

    def imbalance(v: float, u: float) -> float:
        # For the given v, the chamber pressures that pass q1 = A1 v and q2 = A2 v through the valve:
        p1 = brentq(lambda p: valve_flows(u, p, 0.0, lines=None)[0] - H.A1 * v, -1e10, 1e10)
        p2 = brentq(lambda p: valve_flows(u, 0.0, p, lines=None)[1] - H.A2 * v, -1e10, 1e10)
        return p1 * H.A1 - p2 * H.A2

    v_ext = brentq(imbalance, 0.01, 1.0, args=(H.u_max,))
    v_ret = brentq(imbalance, -1.0, -0.01, args=(-H.u_max,))
    assert v_ext == pytest.approx(0.408, rel=2e-3)
    assert v_ret == pytest.approx(-0.326, rel=2e-3)


def test_kernel_matches_vectorised_and_compiles() -> None:
    kernel = numba.njit(cache=False)(valve_flow_kernel)
    rng = np.random.default_rng(2)
    K_q = flow_gain()
    for oil in (LEG.oil, replace(LEG.oil, nu=0.3 * LEG.oil.nu)):  # the second runs the passages past Re 2300
        c = line_coefficients(LEG.lines, oil)
        for _ in range(200):
            u, p1, p2 = rng.uniform(-12, 12), rng.uniform(-1e6, 1.1e7), rng.uniform(-1e6, 1.1e7)
            want = valve_flows(u, p1, p2, oil=oil)
            x_v = float(spool_position(u))
            compiled = kernel(x_v, p1, p2, K_q, H.p_s, H.p_0, c[0], c[1])
            assert compiled == pytest.approx((float(want[0]), float(want[1])), rel=1e-12)
            assert valve_flow_kernel(x_v, p1, p2, K_q, H.p_s, H.p_0, c[0], c[1]) == pytest.approx(compiled, rel=1e-12)


@pytest.mark.parametrize("nu_factor", [0.3, 1.0, 3.0])
def test_each_edge_sees_its_drop_less_the_lines_at_its_own_flow(nu_factor: float) -> None:
    """q = K_q·|x_v|·√(Δ − Δp_line(q)) on every edge, laminar or (thin oil, wide open) turbulent; the bare valve's
    flow is the larger; the flow through a wide-open valve depends on ν (what makes it identifiable)."""
    oil = replace(LEG.oil, nu=nu_factor * LEG.oil.nu)
    c = line_coefficients(LEG.lines, oil)
    rng = np.random.default_rng(4)
    u, p1, p2 = rng.uniform(-10, 10, 3000), rng.uniform(1e6, 9e6, 3000), rng.uniform(1e6, 9e6, 3000)
    q1, q2 = valve_flows(u, p1, p2, oil=oil)
    k = flow_gain() * np.abs(spool_position(u))
    ext = u >= 0
    d1, d2 = np.where(ext, H.p_s - p1, p1 - H.p_0), np.where(ext, p2 - H.p_0, H.p_s - p2)
    for q, d, line in ((q1, d1, c[0]), (q2, d2, c[1])):
        seen = d - np.sign(d) * line_drop_kernel(q, line)[0]
        # λ jumps at Re 2300 (C/Re against Blasius): within 2 % of it the law may have no exact root
        clear = np.all(np.abs(np.abs(q)[:, None] * line[[3, 7]] / 2300.0 - 1.0) > 0.02, axis=1)
        # exact while laminar; NEWTON_STEPS on the Blasius branch leave under 1e-7 of the flow
        np.testing.assert_allclose(np.abs(q)[clear], (k * np.sqrt(np.abs(seen)))[clear],
                                   rtol=1e-6 if nu_factor < 1 else 1e-9, atol=1e-15)  # fmt: skip
        assert np.all(np.abs(q) <= k * np.sqrt(np.abs(d)) * 1.001)
    bare = valve_flows(u, p1, p2, lines=None)
    assert np.all(np.abs(q1) <= np.abs(bare[0]) + 1e-18) and np.all(np.abs(q2) <= np.abs(bare[1]) + 1e-18)
    if nu_factor == 0.3:
        assert np.max(np.abs(q1) * c[0][7]) > 2300.0  # the passage's Reynolds number: the Blasius branch ran
    thick = valve_flows(10.0, 3e6, 2e6, oil=replace(oil, nu=2.0 * oil.nu))[0]
    assert thick < valve_flows(10.0, 3e6, 2e6, oil=oil)[0] * 0.99


def test_the_lines_dissipate_model_ps_pipe_loss() -> None:
    """At steady motion (q1 = A1·v, q2 = A2·v) the power the lines of both edges take is model P's pipe loss power
    (hil.energy.hydraulics.flow_paths): the rig dissipates what the accounting counts."""
    v = np.linspace(-0.3, 0.3, 61)
    c = line_coefficients()
    q1, q2 = H.A1 * np.abs(v), H.A2 * np.abs(v)
    taken = line_drop_kernel(q1, c[0])[0] * q1 + line_drop_kernel(q2, c[1])[0] * q2
    np.testing.assert_allclose(taken, flow_paths(v).pipe_power, rtol=1e-12, atol=1e-12)


def test_null_command_gives_no_flow_and_saturation() -> None:
    assert tuple(map(float, valve_flows(0.0, 3e6, 2e6))) == (0.0, 0.0)
    np.testing.assert_allclose(valve_flows(25.0, 3e6, 2e6), valve_flows(H.u_max, 3e6, 2e6))
    assert flow_gain() == pytest.approx(1.98e-5, rel=2e-3)


def test_supply_flow_is_the_supply_edge_and_what_the_plant_draws() -> None:
    """The accounting's q_s (hil.cycle.accounting) and the rig's true drawn power (firmware_sim.plant's E_drawn
    rate) are the same p_s·q_s: P→A's q1 when extending, −q2 through P→B when retracting."""
    from firmware_sim.plant import E_DRAWN, N_STATE, P1, P2, PlantConfig, plant_arrays, plant_rhs_jit
    from hil.leg.kinematics import joint_limits

    rng = np.random.default_rng(3)
    u, p1, p2 = rng.uniform(-12, 12, 500), rng.uniform(0.0, 1.2e7, 500), rng.uniform(0.0, 1.2e7, 500)
    q1, q2 = valve_flows(u, p1, p2)
    np.testing.assert_allclose(supply_flow(u, p1, p2), np.where(u >= 0.0, q1, -q2), rtol=1e-12, atol=0.0)
    assert np.all(supply_flow(u, p1, p2)[(p1 < H.p_s) & (p2 < H.p_s)] >= 0.0)  # below p_s it only draws
    P, D = plant_arrays(PlantConfig())
    lo, hi = joint_limits()
    y, dy, work = np.zeros(N_STATE), np.zeros(N_STATE), np.empty((7, 3))
    for k in range(0, 498, 3):
        y[:3] = 0.5 * (lo + hi)
        y[P1:P1 + 3], y[P2:P2 + 3] = p1[k:k + 3], p2[k:k + 3]
        plant_rhs_jit(y, u[k:k + 3], P, D, dy, work)
        np.testing.assert_allclose(dy[E_DRAWN:E_DRAWN + 3], H.p_s * supply_flow(u[k:k + 3], p1[k:k + 3], p2[k:k + 3]),
                                   rtol=1e-12)  # fmt: skip
