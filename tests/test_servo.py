"""Servo law: exact valve inversion, saturation, pressure fallback, setpoint limits, anti-windup, gain analysis."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.cycle.servo import (
    LegServo,
    ServoGains,
    Setpoint,
    hydraulic_gain_limit,
    hydraulic_natural_frequency,
    limit_setpoint,
    nominal_pressures,
    servo_law,
)
from hil.leg.params import LEG, Lines
from hil.leg.valve import no_load_speeds, valve_flows

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

HDU = LEG.hdu
OK = np.ones(3, dtype=bool)
ZERO = np.zeros(3)
FF_ONLY = ServoGains(kp=0.0)


def feed_forward(v: np.ndarray, p1: np.ndarray, p2: np.ndarray, ok: np.ndarray = OK, gains: ServoGains = FF_ONLY,
                 lines: Lines | None = LEG.lines):  # fmt: skip
    """The command for v alone: no leakage term (κ̂ = 0), so what it opens is the valve law inverted (through the
    leg's lines; None: the bare valve)."""
    x = np.full(3, 0.035)
    return servo_law(gains, Setpoint(x, v, ZERO), x, v, p1, p2, ok, ZERO, 1e-3, leakage=ZERO, lines=lines)


def test_inversion_reproduces_the_requested_flow_through_the_forward_law() -> None:
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(2000):
        v = rng.uniform(-0.3, 0.3, 3)
        p1 = rng.uniform(0.0, HDU.p_s - 1e6, 3)
        p2 = rng.uniform(0.0, HDU.p_s - 1e6, 3)
        out = feed_forward(v, p1, p2)
        inside = ~out.saturated
        q1, q2 = valve_flows(out.u, p1, p2)  # the servo inverts the valve through its chamber's line, as the rig has it
        want = np.where(v >= 0.0, HDU.A1 * v, HDU.A2 * v)  # into chamber 1, or out of 2 (negative) when retracting
        got = np.where(v >= 0.0, q1, q2)
        np.testing.assert_allclose(got[inside], want[inside], rtol=1e-9, atol=1e-18)
        checked += int(inside.sum())
    assert checked > 4000


def test_area_and_load_pressure_change_the_command() -> None:
    v = np.array([0.05, -0.05, 0.05])
    p1 = np.array([3e6, 3e6, 6e6])
    p2 = np.array([3e6, 3e6, 3e6])
    u = feed_forward(v, p1, p2, lines=None).u  # the bare valve's ratios (the lines' drop grows with the flow)
    # retraction needs less flow (A2 < A1) at the same drop
    assert abs(u[1]) / u[0] == pytest.approx(HDU.A2 / HDU.A1, rel=1e-12)
    # a loaded cap side (smaller drop p_s − p1) needs a wider opening
    assert u[2] / u[0] == pytest.approx(math.sqrt(7e6 / 4e6), rel=1e-12)


def test_zero_error_and_zero_feed_forward_give_zero_command() -> None:
    out = servo_law(ServoGains(kp=8.0, kv=0.5, ki=3.0), Setpoint(np.full(3, 0.02), ZERO, ZERO), np.full(3, 0.02),
                    ZERO, np.full(3, 4e6), np.full(3, 4e6), OK, ZERO, 1e-3)
    assert np.array_equal(out.u, ZERO) and np.array_equal(out.integral, ZERO) and out.finite


def test_proportional_action_sign_and_size() -> None:
    g = ServoGains(kp=10.0, ff=0.0)
    out = servo_law(g, Setpoint(np.array([0.031, 0.029, 0.03]), ZERO, ZERO), np.full(3, 0.03), ZERO,
                    np.full(3, 4e6), np.full(3, 4e6), OK, ZERO, 1e-3)
    np.testing.assert_allclose(out.v_star, [0.01, -0.01, 0.0], atol=1e-15)
    assert out.u[0] > 0 > out.u[1] and out.u[2] == 0.0


def test_saturation_at_u_max() -> None:
    g = ServoGains(kp=100.0)
    out = servo_law(g, Setpoint(np.array([0.06, 0.001, 0.03]), ZERO, ZERO), np.array([0.001, 0.06, 0.03]), ZERO,
                    np.full(3, 4e6), np.full(3, 4e6), OK, ZERO, 1e-3)
    assert out.u[0] == HDU.u_max and out.u[1] == -HDU.u_max
    assert list(out.saturated) == [True, True, False]


def test_pressure_floor_keeps_the_command_finite_at_supply_pressure() -> None:
    out = feed_forward(np.full(3, 0.01), np.full(3, HDU.p_s), np.full(3, HDU.p_s + 1e5))
    assert np.isfinite(out.u).all() and (out.u > 0).all()


def test_failed_pressure_sensors_fall_back_to_nominal() -> None:
    v = np.array([0.05, -0.05, 0.02])
    bad = np.array([False, False, True])
    garbage = np.array([np.nan, 1e9, 4e6])
    out = feed_forward(v, garbage, garbage, ok=bad)
    (p1e, p2e), (p1r, p2r) = nominal_pressures()
    ref = feed_forward(v, np.array([p1e, p1r, 4e6]), np.array([p2e, p2r, 4e6]))
    np.testing.assert_array_equal(out.u, ref.u)
    assert out.finite


def test_nominal_pressures_give_full_command_at_the_no_load_speed() -> None:
    """Cross-check of nominal_pressures against valve.py's independently derived no-load speeds."""
    (p1e, p2e), (p1r, p2r) = nominal_pressures()
    assert p1e * HDU.A1 == pytest.approx(p2e * HDU.A2) and p1r * HDU.A1 == pytest.approx(p2r * HDU.A2)
    v_ext, v_ret = no_load_speeds()
    out = servo_law(ServoGains(kp=0.0, dp_floor=1.0), Setpoint(np.full(3, 0.03), np.array([v_ext, v_ret, 0.0]), ZERO),
                    np.full(3, 0.03), ZERO, ZERO, ZERO, ~OK, ZERO, 1e-3)
    np.testing.assert_allclose(out.u[:2], [HDU.u_max, -HDU.u_max], rtol=1e-9)


def test_non_finite_input_gives_null_command_and_flag() -> None:
    out = servo_law(ServoGains(), Setpoint(np.array([np.nan, 0.03, 0.03]), ZERO, ZERO), np.full(3, 0.02), ZERO,
                    np.full(3, 4e6), np.full(3, 4e6), OK, ZERO, 1e-3)
    assert not out.finite and out.u[0] == 0.0 and out.u[1] > 0.0


def test_setpoint_limits() -> None:
    L = LEG.limits
    m = 1e-3
    sp = limit_setpoint(Setpoint(np.array([-0.01, 0.08, 0.03]), np.array([-0.05, 0.05, 0.5]),
                                 np.array([1.0, -2.0, 0.3])), L, m)
    np.testing.assert_allclose(sp.position, [m, L.stroke - m, 0.03])
    # pushing into a clipped end is stopped; the free one is rate-limited
    np.testing.assert_allclose(sp.velocity, [0.0, 0.0, L.v_max])
    np.testing.assert_allclose(sp.acceleration, [0.0, 0.0, 0.3])
    inward = limit_setpoint(Setpoint(np.array([-0.01, 0.08, 0.03]), np.array([0.05, -0.05, -0.5]),
                                     np.array([1.0, -2.0, -0.9])), L, m)
    np.testing.assert_allclose(inward.velocity, [0.05, -0.05, -L.v_max])
    np.testing.assert_allclose(inward.acceleration, [L.a_max, -L.a_max, -L.a_max])


def test_integrator_accumulates_clamps_and_stops_winding_while_saturated() -> None:
    servo = LegServo(ServoGains(kp=0.0, ki=50.0, i_max=0.02, ff=0.0))
    p = np.full(3, 4e6)
    x_hat = np.array([0.0300, 0.0300, 0.0300])
    sp = Setpoint(np.array([0.0302, 0.0298, 0.0300]), ZERO, ZERO)
    servo.command(sp, x_hat, ZERO, p, p, OK, 1e-3)
    np.testing.assert_allclose(servo.integral, [50 * 2e-4 * 1e-3, -50 * 2e-4 * 1e-3, 0.0])
    for _ in range(2500):  # 1e-5 m/s per cycle: the clamp is reached after 2000
        servo.command(sp, x_hat, ZERO, p, p, OK, 1e-3)
    np.testing.assert_allclose(servo.integral, [0.02, -0.02, 0.0])
    # saturated in the error's direction: the integrator holds
    sat = LegServo(ServoGains(kp=1000.0, ki=50.0, ff=0.0))
    sp_far = Setpoint(np.array([0.06, 0.03, 0.03]), ZERO, ZERO)
    out = sat.command(sp_far, x_hat, ZERO, p, p, OK, 1e-3)
    assert out.saturated[0] and sat.integral[0] == 0.0
    sat.reset()
    assert np.array_equal(sat.integral, ZERO)


def test_natural_frequency_matches_model_table() -> None:
    # docs/model.md §4.3: piston only 4359 rad/s minimum at 39.3 mm, 20256 rad/s at x_p = 0; knee 379 rad/s
    assert hydraulic_natural_frequency(0.0393, HDU.m_t) == pytest.approx(4359, rel=2e-3)
    assert hydraulic_natural_frequency(0.0, HDU.m_t) == pytest.approx(20256, rel=2e-3)
    assert hydraulic_natural_frequency(0.0393, 149.4) == pytest.approx(379, rel=3e-3)


def test_default_gain_respects_the_hydraulic_and_sampling_limits() -> None:
    kp = ServoGains().kp
    assert kp < hydraulic_gain_limit(149.4) / 1.5  # knee, worst case, gain margin ≥ 1.5
    assert kp / 1000.0 <= 0.25  # well damped at 1 kHz


def _track_on_an_integrator(gains: ServoGains, gain: tuple[float, float], offset: float, cycles: int = 600,
                            dt: float = 0.01) -> tuple[LegServo, float]:  # fmt: skip
    """The servo on ideal pistons ẋ = θ·g + d (g: the nominal-law velocity of the command, θ per flow direction)
    following a sine of 20 mm at 0.5 Hz; returns the servo and the peak error over the last third (m)."""
    servo = LegServo(gains)
    x = np.full(3, 0.035)
    p = np.full(3, 4e6)
    peak = 0.0
    for k in range(cycles):
        t = k * dt
        w = math.pi
        sp = Setpoint(np.full(3, 0.035 + 0.02 * math.sin(w * t)), np.full(3, 0.02 * w * math.cos(w * t)), ZERO)
        if k > 2 * cycles // 3:
            peak = max(peak, float(np.max(np.abs(sp.position - x))))
        out = servo.command(sp, x, ZERO, p, p, OK, dt)
        g = out.last[0]  # the nominal-law velocity of the command sent
        assert np.isfinite(g).all()  # never saturated here
        x = x + dt * (np.where(g >= 0.0, gain[0], gain[1]) * g + offset)
    return servo, peak


def test_adaptation_learns_a_weaker_valve_and_a_leak() -> None:
    servo, peak = _track_on_an_integrator(ServoGains(), (0.7, 0.8), 0.003)
    # each direction's own gain, to within what the coupling (a step of one moves the other by half) leaves
    np.testing.assert_allclose(servo.flow_gain[0], 0.7, rtol=0.05)
    np.testing.assert_allclose(servo.flow_gain[1], 0.8, rtol=0.05)
    np.testing.assert_allclose(servo.offset, 0.003, atol=1e-3)  # what the gains leave of it
    _, nominal_law = _track_on_an_integrator(ServoGains(adapt_rate=0.0, offset_rate=0.0), (0.7, 0.8), 0.003)
    assert peak < 0.2 * nominal_law and peak < 1e-4, (peak, nominal_law)
    servo.reset()
    assert np.array_equal(servo.flow_gain, np.ones((2, 3))) and np.array_equal(servo.offset, ZERO)
    assert np.isnan(servo.last).all()


def test_adaptation_is_frozen_without_a_usable_command_and_stays_within_its_bounds() -> None:
    g = ServoGains()
    x = np.full(3, 0.03)
    sp = Setpoint(x, ZERO, ZERO)
    p = np.full(3, 4e6)
    theta = np.full((2, 3), 0.9)
    # the last command was saturated (g NaN): nothing is learnt from it, however far the piston went
    last = np.stack([np.full(3, np.nan), np.full(3, 0.05), x - 0.005, x - 0.01, ZERO, ZERO, ZERO, ZERO])
    out = servo_law(g, sp, x, ZERO, p, p, OK, ZERO, 0.01, flow_gain=theta, offset=ZERO, last=last)
    assert np.array_equal(out.flow_gain, theta) and np.array_equal(out.offset, ZERO)
    assert np.array_equal(out.leakage, np.ones(3))
    # a wildly wrong outcome, again and again: θ̂ and d̂ end at their bounds, never beyond
    for sign in (1.0, -1.0):
        theta, d, kappa = np.ones((2, 3)), ZERO, np.ones(3)
        for _ in range(200):
            g_sent = np.array([0.05, -0.05, 0.05])
            lam = np.full(3, 0.002)  # a leakage speed: κ̂ is pushed to its bounds as well
            last = np.stack([g_sent, g_sent, x - sign * 0.005, x - sign * 0.01, ZERO, ZERO, lam, lam])
            out = servo_law(g, sp, x, ZERO, p, p, OK, ZERO, 0.01, flow_gain=theta, offset=d, last=last,
                            leakage=kappa)  # fmt: skip
            theta, d, kappa = out.flow_gain, out.offset, out.leakage
        assert np.all((theta >= g.gain_min) & (theta <= g.gain_max)) and np.all(np.abs(d) <= g.offset_max)
        assert np.any(theta == (g.gain_max if sign > 0 else g.gain_min))
        assert np.all(np.abs(d) == g.offset_max)
        assert np.all(kappa == (0.0 if sign > 0 else g.leak_max))  # faster than predicted: less leakage


def test_the_inversion_adds_the_leakage_flow_it_believes_from_the_measured_pressures() -> None:
    """κ̂·C_ip·(p1 − p2)/A more flow through the metering edge: with a cap-side excess of 5 MPa and κ̂ = 3 the
    command asks for the velocity plus 3 x the nominal leakage speed (none without trusted pressures)."""
    x = np.full(3, 0.035)
    v = np.array([0.05, -0.05, 0.05])
    p1, p2 = np.full(3, 6e6), np.full(3, 1e6)
    leak = 3.0 * HDU.C_ip * 5e6 / np.array([HDU.A1, HDU.A2, HDU.A1])
    out = servo_law(FF_ONLY, Setpoint(x, v, ZERO), x, v, p1, p2, OK, ZERO, 1e-3, leakage=np.full(3, 3.0))
    np.testing.assert_allclose(out.last[0], v + leak, rtol=1e-12)
    blind = servo_law(FF_ONLY, Setpoint(x, v, ZERO), x, v, p1, p2, ~OK, ZERO, 1e-3, leakage=np.full(3, 3.0))
    np.testing.assert_allclose(blind.last[0], v, rtol=1e-12)
