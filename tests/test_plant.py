"""The simulated plant (firmware_sim.plant): no-load speeds, linear closed-loop step, stiff-reference accuracy."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from firmware_sim.plant import (
    E_DRAWN,
    P1,
    P2,
    Plant,
    PlantConfig,
    initial_state,
    plant_arrays,
    reference_rhs,
    rk4_advance_jit,
)
from hil.leg.drive import hdu_displacement, joint_angle
from hil.leg.params import LEG, Lines, LuGre
from hil.leg.valve import no_load_speeds

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

# Lines that take no pressure (no local, no along-path loss): the bare valve of hil.leg.valve's no-load speeds
_FREE = {"zeta": 0.0, "lam_C": 0.0}
NO_LINES = Lines(*(replace(pipe, **_FREE) for pipe in (LEG.lines.hose, LEG.lines.passage1, LEG.lines.passage2)))
# The valve-only bench: no viscous damping, friction, leakage or line loss: docs/model.md's +0.408 / −0.326 m/s.
NO_LOSS = replace(LEG, hdu=replace(LEG.hdu, B_p=0.0, C_ip=0.0), friction=LuGre(0.0103, 0.0, 0.0, 0.0, 0.0, 0.0),
                  lines=NO_LINES)  # fmt: skip
MID = LEG.limits.L0 + 0.035


def test_full_command_no_load_speeds() -> None:
    plant = Plant(joint_angle(np.full(3, MID)), PlantConfig(leg=NO_LOSS, detached=True))
    plant.set_command(np.array([10.0, -10.0, 0.0]))
    plant.advance_to(0.02)  # hydraulic transient ~1 ms, stroke left: 35 mm − 8 mm
    state = plant.state()
    assert state.v[0] == pytest.approx(0.408, rel=0.02)
    assert state.v[1] == pytest.approx(-0.326, rel=0.02)
    assert state.v[0] == pytest.approx(no_load_speeds()[0], rel=1e-3)
    assert state.v[1] == pytest.approx(no_load_speeds()[1], rel=1e-3)
    assert abs(state.v[2]) < 1e-6  # null valve holds


def test_rig_damping_slows_the_no_load_speed() -> None:
    speeds = []
    for leg in (replace(LEG, lines=NO_LINES), LEG):
        plant = Plant(joint_angle(np.full(3, MID)), PlantConfig(leg=leg, detached=True))
        plant.set_command(np.array([10.0, -10.0, 0.0]))
        plant.advance_to(0.02)
        speeds.append(plant.state().v)
    bare, rig = speeds
    # B_p = 2000 N·s/m and the plausible Coulomb force: the steady force balance of hil.leg.valve's docstring
    assert bare[0] == pytest.approx(0.379, rel=0.01)
    assert bare[1] == pytest.approx(-0.296, rel=0.01)
    # the rig's hoses and passages take their drop at the flow (docs/model.md §4.2): slower still, both ways
    assert 0.7 * bare[0] < rig[0] < 0.97 * bare[0] and 0.7 * bare[1] > rig[1] > 0.97 * bare[1]


def test_p_law_step_is_first_order() -> None:
    """Linear analysis: with no loss terms the no-load pressures do not depend on u, so v = K_v·u exactly with
    K_v = v_no_load/u_max; the P law u = Kp (x_ref − x) gives ẋ = Kp K_v (x_ref − x), a first-order lag with
    τ = 1/(Kp K_v) (the hydraulic mode, ω_h ≈ 4e3 rad/s, is 250× faster). Kp = 400 V/m: τ = 61 ms extending."""
    kp, step = 400.0, 0.010
    plant = Plant(joint_angle(np.full(3, MID)), PlantConfig(leg=NO_LOSS, detached=True))
    x0 = plant.state().x.copy()
    target = x0 + np.array([step, -step, 0.0])
    tau = 1.0 / (kp * np.abs(np.array(no_load_speeds()[:2])) / LEG.hdu.u_max)
    period = 1e-3
    worst = 0.0
    for k in range(1, 301):
        plant.set_command(kp * (target - plant.state().x))
        plant.advance_to(k * period)
        t = k * period
        predicted = target[:2] - (target[:2] - x0[:2]) * np.exp(-t / tau)
        worst = max(worst, float(np.max(np.abs(plant.state().x[:2] - predicted))))
    assert worst < 0.02 * step  # within 2% of the step (the 1 kHz zero-order hold adds ~period/2 of lag)
    assert tau[0] == pytest.approx(0.0612, rel=0.01)


KP = 400.0
T_MOVE, T_END = 1.5, 2.0
X0 = np.array([0.030, 0.035, 0.030])
DX = np.array([0.010, -0.010, 0.015])


def _reference_target(t: float) -> np.ndarray:
    r = min(max(t / T_MOVE, 0.0), 1.0)
    return X0 + DX * (10 * r**3 - 15 * r**4 + 6 * r**5)


def _p_law(t: float, y: np.ndarray) -> np.ndarray:
    return KP * (_reference_target(t) - hdu_displacement(y[:3]))


def test_rk4_matches_stiff_reference_on_a_closed_loop_move() -> None:
    """2 s coupled leg with gravity, quintic HDU moves under a P law on the true positions.

    The reference is scipy Radau (rtol 1e-8) on the same compiled RHS with the P law evaluated continuously;
    the fixed-step RK4 holds the P law over each 20 µs step, which is far below the tolerances checked here.
    """
    config = PlantConfig()
    P, D = plant_arrays(config)
    y0 = initial_state(joint_angle(LEG.limits.L0 + X0), config)
    samples = np.linspace(0.0, T_END, 41)
    atol = np.r_[np.full(6, 1e-10), np.full(6, 1.0), np.full(6, 1e-12), np.full(3, 1e-6)]
    ref = solve_ivp(reference_rhs(P, D, _p_law), (0.0, T_END), y0, method="Radau", rtol=1e-8, atol=atol, t_eval=samples)
    assert ref.success, ref.message

    y = y0.copy()
    u = np.zeros(3)
    h = config.step
    per_sample = round((samples[1] - samples[0]) / h)
    worst_x = worst_p = 0.0
    for j in range(1, samples.size):
        for k in range((j - 1) * per_sample, j * per_sample):
            u[:] = _p_law(k * h, y)
            rk4_advance_jit(y, u, P, D, h, 1)
        yr = ref.y[:, j]
        worst_x = max(worst_x, float(np.max(np.abs(hdu_displacement(y[:3]) - hdu_displacement(yr[:3])))))
        worst_p = max(worst_p, float(np.max(np.abs(y[P1 : P2 + 3] - yr[P1 : P2 + 3]) / yr[P1 : P2 + 3])))
    assert worst_x < 1e-4
    assert worst_p < 0.01
    np.testing.assert_allclose(y[E_DRAWN:], ref.y[E_DRAWN:, -1], rtol=1e-3)
    # the loop did track: the HDUs ended where the quintic moves end
    np.testing.assert_allclose(hdu_displacement(y[:3]), X0 + DX, atol=2e-4)


def test_static_pose_holds_under_gravity() -> None:
    """initial_state's pressures carry the gravity load: with the valve at null and no leakage nothing moves.

    (With C_ip the leg creeps: the cross-piston leak equalises p1 and p2, which cannot carry the load, since a
    critically centred valve has no null flow to hold the pressure level. The controller's loop corrects it.)"""
    theta = joint_angle(LEG.limits.L0 + X0)
    tight = replace(LEG, hdu=replace(LEG.hdu, C_ip=0.0))
    plant = Plant(theta, PlantConfig(leg=tight))
    plant.advance_to(0.2)
    assert np.max(np.abs(plant.state().x - X0)) < 1e-7
    assert math.isclose(plant.t, 0.2, rel_tol=1e-12)
    leaky = Plant(theta, PlantConfig())
    leaky.advance_to(0.2)
    creep = np.abs(leaky.state().x - X0)
    assert np.all(creep > 1e-5) and np.all(creep < 1e-3)


def test_pressures_stay_within_bounds_against_the_stop() -> None:
    plant = Plant(joint_angle(np.full(3, MID)), PlantConfig())
    plant.set_command(np.array([10.0, -10.0, 10.0]))
    plant.advance_to(0.5)
    state = plant.state()
    assert np.all(state.p1 >= 0.0) and np.all(state.p1 <= LEG.hdu.p_max)
    assert np.all(state.p2 >= 0.0) and np.all(state.p2 <= LEG.hdu.p_max)
    assert np.all(state.x > -1e-3) and np.all(state.x < LEG.limits.stroke + 1e-3)  # the end stops hold
    assert np.all(np.isfinite(plant.y))
