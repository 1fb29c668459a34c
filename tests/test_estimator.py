"""HDU Kalman estimator: steady-state accuracy against the Riccati solution, gating, re-init, staleness."""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise
from scipy.linalg import solve_discrete_are

from hil.cycle.estimator import ArrivalJitter, EstimatorSettings, HduEstimator, LegEstimator, fill_process_noise

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

DT = 1e-3
SETTINGS = EstimatorSettings()


def quantise(z: np.ndarray, q: float) -> np.ndarray:
    return np.round(z / q) * q


def run_ramp(v: float, n: int, seed: int = 1, settings: EstimatorSettings = SETTINGS):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT
    truth = 0.01 + v * t
    z = quantise(truth + rng.normal(0.0, settings.noise_sigma, n), settings.quantum)
    est = HduEstimator(settings)
    pos, vel = np.empty(n), np.empty(n)
    for k in range(n):
        assert est.update(t[k], float(z[k]))
        e = est.estimate(t[k])
        pos[k], vel[k] = e.position, e.velocity
    return est, truth, pos, vel


def steady_state_posterior(settings: EstimatorSettings, dt: float) -> np.ndarray:
    F = np.array([[1.0, dt], [0.0, 1.0]])
    H = np.array([[1.0, 0.0]])
    Q = fill_process_noise(np.zeros((2, 2)), dt, settings.accel_sigma)
    R = np.array([[settings.measurement_variance]])
    P_prior = solve_discrete_are(F.T, H.T, Q, R)
    K = P_prior @ H.T / (H @ P_prior @ H.T + R)
    return (np.eye(2) - K @ H) @ P_prior


def test_process_noise_is_filterpy_discrete_white_noise() -> None:
    for dt in (1e-4, 1e-3, 0.2):
        Q = fill_process_noise(np.zeros((2, 2)), dt, 0.5)
        np.testing.assert_allclose(Q, Q_discrete_white_noise(2, dt, 0.25), rtol=1e-12)


def test_measurement_variance_is_quantisation_plus_noise() -> None:
    s = EstimatorSettings(quantum=1e-5, noise_sigma=3e-6)
    assert s.measurement_variance == pytest.approx(1e-10 / 12 + 9e-12)


def test_noisy_ramp_converges_to_the_riccati_steady_state_error() -> None:
    est, truth, pos, _ = run_ramp(v=0.05, n=6000)
    P_ss = steady_state_posterior(SETTINGS, DT)
    np.testing.assert_allclose(est.covariance, P_ss, rtol=1e-3)
    err = (pos - truth)[1000:]
    sigma = math.sqrt(P_ss[0, 0])
    assert 0.8 < float(np.sqrt(np.mean(err**2))) / sigma < 1.25
    assert abs(float(err.mean())) < 0.2 * sigma  # a constant-velocity model has no lag on a ramp
    # and the filter beats the raw sensor
    assert sigma < 0.8 * math.sqrt(SETTINGS.measurement_variance)


def test_velocity_of_constant_speed_ramp() -> None:
    est, _, _, vel = run_ramp(v=-0.08, n=4000)
    P_ss = est.covariance
    v_err = vel[500:] + 0.08
    assert float(np.max(np.abs(v_err))) < 5.0 * math.sqrt(P_ss[1, 1])
    assert float(np.max(np.abs(v_err))) < 2e-3  # m/s: 2 % of v_max


def test_variable_dt_uses_the_timestamps() -> None:
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.5e-3, 2.5e-3, 3000))
    truth = 0.02 + 0.06 * t
    est = HduEstimator()
    for tk, zk in zip(t, truth + rng.normal(0, 2e-6, t.size), strict=True):
        est.update(float(tk), float(zk))
    e = est.estimate(float(t[-1]))
    assert e.velocity == pytest.approx(0.06, abs=1e-3)
    assert e.position == pytest.approx(truth[-1], abs=5e-6)
    # a filter that assumed a fixed 1 ms period would be off by ~50 % on this velocity
    assert est.counters.accepted == t.size and est.counters.rejected == 0


def test_spike_is_rejected_counted_and_leaves_the_estimate() -> None:
    est, _, _, _ = run_ramp(v=0.05, n=1000)
    t = 1000 * DT
    expected = 0.01 + 0.05 * t
    assert est.update(t, expected + 2e-3) is False
    assert est.counters.rejected == 1
    assert est.consecutive_rejections == 1
    assert est.estimate(t).position == pytest.approx(expected, abs=2e-5)
    assert est.update(t + DT, expected + 0.05 * DT) is True
    assert est.consecutive_rejections == 0


def test_consecutive_rejections_reinitialise_at_the_new_value() -> None:
    est, _, _, _ = run_ramp(v=0.0, n=500)
    jump = 0.03
    n = SETTINGS.reinit_after
    results = [est.update((500 + k) * DT, 0.01 + jump) for k in range(n)]
    assert results == [False] * (n - 1) + [True]
    assert est.counters.reinitialised == 1
    assert est.counters.rejected == n
    assert est.estimate((500 + n) * DT).position == pytest.approx(0.01 + jump, abs=1e-9)
    # after the restart the filter tracks the new level normally
    assert est.update((500 + n + 1) * DT, 0.01 + jump) is True


def test_stale_when_last_accepted_measurement_is_too_old() -> None:
    est = HduEstimator()
    assert est.estimate(0.0).stale and not est.estimate(0.0).initialised
    est.update(0.0, 0.02)
    est.update(DT, 0.02)
    limit = SETTINGS.max_age_s
    assert not est.estimate(DT + 0.5 * limit).stale
    assert est.estimate(DT + 1.01 * limit).stale
    # a rejected spike does not refresh the age
    est.update(DT + 0.9 * limit, 0.05)
    assert est.estimate(DT + 1.01 * limit).stale
    assert est.estimate(DT + 1.01 * limit).age_s == pytest.approx(1.01 * limit)


def test_predict_only_extrapolates_and_widens() -> None:
    leg = LegEstimator()
    v = np.array([0.05, -0.05, 0.0])
    rng = np.random.default_rng(5)
    for k in range(2000):
        t = k * DT
        leg.step(t, t, 0.03 + v * t + rng.normal(0, 2e-6, 3))
    t_last = 1999 * DT
    fresh = leg.step(t_last, None, None)
    gap = 3 * DT
    later = leg.step(t_last + gap, None, None)
    np.testing.assert_allclose(later.positions, fresh.positions + gap * fresh.velocities, atol=1e-12)
    np.testing.assert_allclose(later.velocities, fresh.velocities)
    assert all(b.position_sigma > a.position_sigma for a, b in zip(fresh.hdus, later.hdus, strict=True))
    assert later.healthy  # 3 ms < max_age_s
    gone = leg.step(t_last + 2 * SETTINGS.max_age_s, None, None)
    assert gone.stale.all() and not gone.healthy


def test_invalid_hdu_is_predicted_only_and_goes_stale() -> None:
    leg = LegEstimator()
    valid = np.array([True, False, True])
    for k in range(20):
        t = k * DT
        out = leg.step(t, t, np.full(3, 0.03), valid if k > 0 else None)
    assert list(out.stale) == [False, True, False]
    assert [c.accepted for c in leg.counters] == [20, 1, 20]


def test_out_of_order_measurement_is_counted_not_crashing() -> None:
    est = HduEstimator()
    est.update(0.010, 0.02)
    est.update(0.011, 0.02)
    assert est.update(0.0105, 0.02) is True
    assert est.counters.out_of_order == 1


def test_non_finite_displacement_is_refused() -> None:
    est = HduEstimator()
    with pytest.raises(ValueError, match="not finite"):
        est.update(0.0, math.nan)


# --- arrival jitter: a reading timed by its arrival is off by v·δ when it arrives δ late ----------------------------


def test_arrival_jitter_learns_the_scatter_and_not_the_drops() -> None:
    rng = np.random.default_rng(11)
    period, sigma = 1 / 30, 2e-3
    jitter = ArrivalJitter()
    k = 0
    for _ in range(3000):
        step = 2 if rng.random() < 0.1 else 1  # 10 % dropped frames: the counter says two periods passed
        k += step
        jitter.add(k * period + rng.normal(0.0, sigma), step)
    assert jitter.period == pytest.approx(period, rel=0.01)
    # drops divide the interval by the periods it spans: they neither inflate nor hide the jitter
    assert math.sqrt(jitter.variance) == pytest.approx(sigma, rel=0.3)


def test_arrival_jitter_is_zero_with_exact_timestamps_and_ignores_long_gaps() -> None:
    jitter = ArrivalJitter()
    for k in range(100):
        jitter.add(k * DT)
    assert jitter.variance == pytest.approx(0.0, abs=1e-18)
    jitter.add(5.0, 4000)  # a silence of seconds (or a counter restart): not an interval
    jitter.add(5.0 + DT)
    assert jitter.variance == pytest.approx(0.0, abs=1e-18)


def late_frames(estimator: LegEstimator, late_sigma: float, seed: int = 0) -> tuple[float, float]:
    """A ramp at 5 mm/s sampled every 33 ms whose frames arrive |N(0, late_sigma)| late; read 50 ms after each
    (as a 10 Hz cycle does): the worst velocity error (m/s) and position error (m)."""
    rng = np.random.default_rng(seed)
    period, v = 1 / 30, 0.005
    dv, dx = [], []
    for k in range(400):
        sampled = k * period
        arrived = sampled + abs(rng.normal(0.0, late_sigma))
        out = estimator.step(arrived + 0.05, arrived, np.full(3, 0.03 + v * sampled))
        if k > 40:
            dv.append(out.velocities[0] - v)
            dx.append(out.positions[0] - (0.03 + v * (sampled + 0.05)))
    return float(np.max(np.abs(dv))), float(np.max(np.abs(dx)))


def test_arrival_jitter_widens_r_and_steadies_the_velocity() -> None:
    fixed = LegEstimator(EstimatorSettings(max_age_s=1.0))
    fixed.jitter = ArrivalJitter(alpha=0.0)  # never learns: R stays the sensor's
    adaptive = LegEstimator(EstimatorSettings(max_age_s=1.0))
    dv_fixed, dx_fixed = late_frames(fixed, 10e-3)
    dv_adaptive, dx_adaptive = late_frames(adaptive, 10e-3)
    # measured: 26.5 → 12.1 mm/s and 1.87 → 0.60 mm
    assert dv_adaptive < 0.6 * dv_fixed
    assert dx_adaptive < 0.5 * dx_fixed
    # and with exact arrivals it changes nothing
    exact_fixed = LegEstimator(EstimatorSettings(max_age_s=1.0))
    exact_fixed.jitter = ArrivalJitter(alpha=0.0)
    assert late_frames(LegEstimator(EstimatorSettings(max_age_s=1.0)), 0.0) == late_frames(exact_fixed, 0.0)
