"""The compiled per-cycle kernels (hil.cycle.cycle_kernels) against the numpy definitions they replace."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from hil.cycle import cycle_kernels
from hil.cycle.accounting import EnergyAccountant
from hil.cycle.servo import LegServo, ServoGains, Setpoint, limit_setpoint, servo_law
from hil.leg.drive import drive_constants, hdu_displacement, joint_angle
from hil.leg.kinematics import foot_position
from hil.leg.params import LEG
from hil.leg.valve import supply_flow
from hil.service.closed_loop import run_lockstep
from hil.service.config import Config

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

RNG = np.random.default_rng(7)


@pytest.mark.parametrize("gains", [ServoGains(), ServoGains(kp=40.0, kv=0.3, ki=500.0, i_max=0.002),
                                   ServoGains(adapt_rate=400.0, adapt_coupling=0.0, offset_rate=0.0, gain_min=0.9,
                                              gain_max=1.1, leak_rate=400.0),
                                   ServoGains(adapt_rate=0.0)])  # fmt: skip
def test_servo_kernel_is_the_servo_law(gains: ServoGains) -> None:
    servo = LegServo(gains)
    integral, flow_gain, offset, leakage, last = np.zeros(3), np.ones((2, 3)), np.zeros(3), np.ones(3), None
    learnt = 0
    for k in range(3000):
        x = RNG.uniform(-0.005, 0.075, 3)  # beyond both stroke ends now and then
        v = RNG.uniform(-0.15, 0.15, 3)
        x_hat, v_hat = x + RNG.normal(0, 2e-3, 3), v + RNG.normal(0, 0.02, 3)
        p1, p2 = RNG.uniform(0.0, 1.2e7, 3), RNG.uniform(0.0, 1.2e7, 3)
        ok = RNG.random(3) > 0.2
        if k % 50 == 0:  # non-finite inputs where the lifecycle would catch them
            x[k % 3] = np.nan
        if k % 70 == 0:
            p1[(k + 1) % 3] = np.inf
        if k % 90 == 0:
            x_hat[(k + 2) % 3] = np.nan
        sp = Setpoint(x, v, np.zeros(3))
        want = servo_law(gains, limit_setpoint(sp, LEG.limits, gains.position_margin), x_hat, v_hat, p1, p2, ok,
                         integral, 1e-3, flow_gain=flow_gain, offset=offset, last=last, leakage=leakage)  # fmt: skip
        servo.integral, servo.flow_gain, servo.offset = integral.copy(), flow_gain.copy(), offset.copy()
        servo.leakage = leakage.copy()
        if last is not None:
            servo.last = last.copy()
        got = servo.command(sp, x_hat, v_hat, p1, p2, ok, 1e-3)
        np.testing.assert_allclose(got.u, want.u, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(got.v_star, want.v_star, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(got.integral, want.integral, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(got.flow_gain, want.flow_gain, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(got.offset, want.offset, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(got.leakage, want.leakage, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(got.last, want.last, rtol=1e-12, atol=1e-15)  # NaN where NaN
        assert np.array_equal(got.saturated, want.saturated) and got.finite == want.finite
        learnt += int(np.sum(want.flow_gain != flow_gain))
        integral, flow_gain, offset, leakage, last = (want.integral, want.flow_gain, want.offset, want.leakage,
                                                      want.last)  # fmt: skip
    assert (learnt > 1000) == (gains.adapt_rate > 0.0)  # the adaptation was exercised, not skipped


def test_energy_kernel_is_the_model_and_falls_back_beyond_the_table() -> None:
    fast, slow = EnergyAccountant(), EnergyAccountant()
    for k in range(2000):
        v = RNG.uniform(-0.3, 0.3, 3) if k % 100 else np.array([0.7, -0.1, 0.0])  # 0.7 m/s: beyond the table
        p1, p2 = RNG.uniform(1e6, 9e6, 3), RNG.uniform(1e6, 9e6, 3)
        if k % 13 == 0:
            p1[k % 3] = 1.1e7  # above p_s: the supply edge's flow reverses
        u = RNG.uniform(-12.0, 12.0, 3)  # beyond ±u_max now and then
        ok = k % 17 != 0
        got = fast.update(v, p1, p2, u, 1e-3, ok)
        # the numpy path: what update did before the kernel, and the valve law's supply edge
        p_valve, p_pipe, p_fric = slow._losses(v, 1e-3)
        tot = slow.totals
        p_piston = (p1 * LEG.hdu.A1 - p2 * LEG.hdu.A2) * v if ok else np.full(3, np.nan)
        p_drawn = LEG.hdu.p_s * supply_flow(u, p1, p2) if ok else np.full(3, np.nan)
        if ok:
            tot.piston += p_piston * 1e-3
            tot.drawn += p_drawn * 1e-3
        for total, power in ((tot.valve, p_valve), (tot.pipe, p_pipe), (tot.friction, p_fric)):
            total += power * 1e-3
        for key, want in (("p_valve", p_valve), ("p_pipe", p_pipe), ("p_fric", p_fric), ("p_hyd_meas", p_piston),
                          ("p_drawn", p_drawn)):  # fmt: skip
            np.testing.assert_allclose(got[key], want, rtol=1e-9, atol=1e-9, err_msg=key)
    np.testing.assert_allclose(fast.z, slow.z, rtol=1e-12)
    for name in ("valve", "pipe", "friction", "piston", "drawn"):
        np.testing.assert_allclose(getattr(fast.totals, name), getattr(slow.totals, name), rtol=1e-9)
    assert fast.totals.model_p == pytest.approx(slow.totals.model_p, rel=1e-9)
    assert fast.totals.drawn_total > 0.0


def test_foot_kernel_is_forward_kinematics_of_the_drive_map() -> None:
    drive, links, out = np.array(drive_constants()), np.array(LEG.geometry.links), np.zeros(2)
    for _ in range(500):
        dx = RNG.uniform(-0.01, 0.08, 3)
        cycle_kernels.foot_kernel(dx, LEG.limits.L0, drive, links, out)
        want = foot_position(joint_angle(dx + LEG.limits.L0))
        np.testing.assert_allclose(out, want, rtol=1e-12, atol=1e-15)  # NaN where the triangle does not close
    cycle_kernels.foot_kernel(np.full(3, np.nan), LEG.limits.L0, drive, links, out)
    assert np.isnan(out).all()


def test_drive_map_kernels_are_the_drive_map() -> None:
    drive, theta, dx = np.array(drive_constants()), np.zeros(3), np.zeros(3)
    for _ in range(500):
        x = RNG.uniform(-0.01, 0.08, 3)
        cycle_kernels.angle_kernel(x, LEG.limits.L0, drive, theta)
        np.testing.assert_allclose(theta, joint_angle(x + LEG.limits.L0), rtol=1e-12, atol=1e-15)
        if np.isfinite(theta).all():
            cycle_kernels.displacement_kernel(theta, LEG.limits.L0, drive, dx)
            np.testing.assert_allclose(dx, hdu_displacement(theta), rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(dx, x, atol=1e-12)


def test_a_run_compiles_nothing_after_the_warm_up() -> None:
    """One signature per kernel: every argument type the cycle passes is the one warm_up compiled."""
    config = replace(Config(), control=replace(Config().control, rate_hz=500.0))
    run_lockstep(config, 1.0)
    for kernel in (cycle_kernels.servo_kernel, cycle_kernels.energy_kernel, cycle_kernels.foot_kernel,
                   cycle_kernels.displacement_kernel, cycle_kernels.angle_kernel):
        assert len(kernel.signatures) == 1, (kernel, kernel.signatures)
