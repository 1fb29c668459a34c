"""The leg's filter (one 6-state filterpy filter, the rules compiled for the three HDUs at once) against three
independent 2-state HDU filters: the same estimates, verdicts and counts, spikes, sensor faults, re-initialisation,
out-of-order frames and cycles without a frame included."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.cycle.estimator import EstimatorSettings, HduEstimator, LegEstimator

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

SETTINGS = EstimatorSettings(max_age_s=0.02)


def test_leg_filter_is_three_independent_hdu_filters() -> None:
    rng = np.random.default_rng(4)
    leg = LegEstimator(SETTINGS)
    hdus = [HduEstimator(SETTINGS) for _ in range(3)]
    t = 0.0
    for k in range(4000):
        t += 1e-3 * (1 + int(rng.integers(0, 3)) * (rng.random() < 0.05))
        z = 0.03 + 0.04 * np.sin(np.array([1.0, 2.5, 4.0]) * t) + rng.normal(0.0, 2e-6, 3)
        if rng.random() < 0.03:
            z[rng.integers(0, 3)] += 4e-3  # a spike
        if 2000 <= k < 2006:
            z[2] += 0.02  # a jump: rejected, then re-initialised
        valid = rng.random(3) < 0.8 if rng.random() < 0.1 else np.ones(3, dtype=bool)
        t_meas = t - 1.5e-3 if rng.random() < 0.03 else t  # now and then an older frame
        now = t + 2e-4
        if rng.random() < 0.05:
            out = leg.step(now, None, None)
            accepted = [None, None, None]
        else:
            # timed by the sender's counter: no arrival-jitter term, as in the standalone filter
            out = leg.step(now, t_meas, z, valid, 1, arrival=t_meas)
            # the leg predicts every HDU to the frame's time, a faulted sensor's too (when any HDU measured)
            accepted = [h.update(t_meas, float(z[i])) if valid[i] else h.predict(t_meas) if valid.any() else None
                        for i, h in enumerate(hdus)]  # fmt: skip
        for i, h in enumerate(hdus):
            e = h.estimate(now)
            assert out.positions[i] == pytest.approx(e.position, rel=1e-12, nan_ok=True)
            assert out.velocities[i] == pytest.approx(e.velocity, rel=1e-12, abs=1e-15, nan_ok=True)
            assert out.position_sigmas[i] == pytest.approx(e.position_sigma, rel=1e-9)
            assert bool(out.stale[i]) is e.stale
            assert out.ages[i] == e.age_s or (math.isinf(out.ages[i]) and math.isinf(e.age_s))
            if accepted[i] is not None:
                assert bool(out.rejected[i]) is (not accepted[i])
    assert [c.__dict__ for c in leg.counters] == [h.counters.__dict__ for h in hdus]
    assert all(c.rejected > 0 and c.out_of_order > 0 for c in leg.counters)
    assert leg.counters[2].reinitialised >= 1
    assert [h.consecutive_rejections for h in leg.hdus] == [h.consecutive_rejections for h in hdus]


def test_a_non_finite_valid_value_is_refused_before_anything_changes() -> None:
    leg = LegEstimator()
    leg.step(0.0, 0.0, np.full(3, 0.03))
    with pytest.raises(ValueError, match="not finite"):
        leg.step(1e-3, 1e-3, np.array([0.03, math.nan, 0.03]))
    assert [c.accepted for c in leg.counters] == [1, 1, 1]
    # a non-finite value flagged invalid by the sensor is skipped, not refused
    out = leg.step(2e-3, 2e-3, np.array([0.03, math.nan, 0.03]), np.array([True, False, True]))
    assert [c.accepted for c in leg.counters] == [2, 1, 2] and math.isfinite(out.positions[1])
