"""The leg's compiled filter against filterpy's ``KalmanFilter``, the filter's reference and design tool: the same F,
Q, H and R (written by the estimator's own rule kernels), the same frames for 10⁵ steps (timed by the sender's
counter, with dropped frames, bunches of several frames in one cycle, late and out-of-order ones, cycles without a
frame, spikes, a jump, sensor faults, and stretches timed by their arrival so that R grows by the learnt jitter);
the estimates agree to 1e-9, the verdicts and counts exactly."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from hil.cycle import estimator_kernels as kernels
from hil.cycle.estimator import ArrivalJitter, EstimatorSettings, FilterBlocks, LegEstimator

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

SETTINGS = EstimatorSettings(max_age_s=0.02)
STEPS = 100_000
TOLERANCE = 1e-9


def _inverse_diagonal(S: np.ndarray) -> np.ndarray:
    """S⁻¹ for the diagonal S of the leg (one 1×1 block per HDU), as the estimator always had it."""
    return np.diag(1.0 / S.diagonal())


class FilterpyLeg:
    """The leg's filter with filterpy doing the algebra: one 6-state ``KalmanFilter`` predicted with the F and Q that
    :func:`~hil.cycle.estimator_kernels.advance_kernel` writes and updated with the accepted rows of H and the R
    that :func:`~hil.cycle.estimator_kernels.gate_kernel` writes (the estimator before its algebra was compiled)."""

    def __init__(self, settings: EstimatorSettings) -> None:
        self.kf = KalmanFilter(dim_x=6, dim_z=3)
        self.kf.inv = _inverse_diagonal
        self.blocks = FilterBlocks(3)
        self.F, self.Q = np.eye(6), np.zeros((6, 6))
        self.H = np.zeros((3, 6))
        self.H[0, 0] = self.H[1, 2] = self.H[2, 4] = 1.0
        self.R0 = settings.measurement_variance
        self.R = np.eye(3) * self.R0
        self.s = settings
        self.verdict = np.zeros(3, dtype=np.int64)
        self.jitter = ArrivalJitter()

    def step(self, t_now: float, t_meas: float | None, z: np.ndarray, valid: np.ndarray, periods: int,
             arrival: float | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        kf, b, s, verdict = self.kf, self.blocks, self.s, self.verdict
        t = math.nan
        if t_meas is not None:
            t = t_meas
            moved = kernels.advance_kernel(t, z, valid, b.t, self.F, self.Q, s.accel_sigma**2)
            if moved == kernels.STEPPED:
                kf.predict(F=self.F, Q=self.Q)
            if moved != kernels.NO_MEASUREMENT:
                self.jitter.add(t if arrival is None else arrival, periods)
                jitter_var = self.jitter.variance if arrival is None else 0.0
                kernels.gate_kernel(t, z, valid, kf.x, kf.P, b.t, b.t_accepted, b.counts, self.R0, jitter_var, self.R,
                                    float(s.gate), int(s.reinit_after), s.v_sigma0**2, verdict)  # fmt: skip
                take = [i for i in range(3) if verdict[i] == kernels.UPDATE]
                if len(take) == 3:
                    kf.update(z.reshape(3, 1), R=self.R, H=self.H)
                elif take:
                    kf.update(z[take].reshape(-1, 1), R=self.R[np.ix_(take, take)], H=self.H[take])
        out, stale, rejected = np.empty((4, 3)), np.empty(3, dtype=np.bool_), np.empty(3, dtype=np.bool_)
        kernels.finish_kernel(t_now, t, verdict, kf.x, kf.P, b.t, b.t_accepted, b.counts, 0.5 * s.accel_sigma,
                              float(s.max_age_s), out, stale, rejected)  # fmt: skip
        return out, stale, rejected


def frames(rng: np.random.Generator, steps: int) -> list[tuple[float, float | None, np.ndarray, np.ndarray, int,
                                                                float | None]]:  # fmt: skip
    """(now, sampled, z, valid, periods, arrival) per filter step: a 1 kHz sender (counter-timed frames: arrival
    given), a 1 kHz cycle that takes 0 to 4 of them (a bunch after a late wake-up: each at its own time), dropped
    frames (the counter's step > 1), spikes, a jump, sensor faults, a frame older than the filter, stretches timed by
    arrival (None) and cycles without a frame (sampled None). The random draws in bulk: per draw, numpy's call
    costs more than the filter step."""
    T = 1e-3
    bunch = rng.choice([0, 1, 1, 1, 1, 1, 2, 3, 4], steps)
    idle = rng.random(steps) < 0.1
    periods = 1 + (rng.random(steps) < 0.05) * rng.integers(1, 5, steps)
    noise = rng.normal(0.0, 2e-6, (steps, 3))
    spike = np.where(rng.random(steps) < 0.02, rng.integers(0, 3, steps), -1)
    faulty = rng.random(steps) < 0.05
    valid = np.where(faulty[:, None], rng.random((steps, 3)) < 0.7, True)
    older = rng.random(steps) < 0.01
    delay = np.abs(rng.normal(0.0, 2e-4, steps))
    n = 0  # the sender's sample number
    now = 0.0
    out: list[tuple[float, float | None, np.ndarray, np.ndarray, int, float | None]] = []
    cycle = 0
    while len(out) < steps:
        now += T
        by_arrival = (int(now / 0.5) % 4) == 3  # a quarter of the time the frames are timed by their arrival
        for _ in range(int(bunch[cycle])):
            f = len(out)
            n += int(periods[f])
            sampled = n * T
            z = 0.03 + 0.04 * np.sin(np.array([1.0, 2.5, 4.0]) * sampled) + noise[f]
            if spike[f] >= 0:
                z[spike[f]] += 4e-3  # a spike
            if 50_000 <= f < 50_006:
                z[1] += 0.02  # a jump: rejected, then re-initialised
            if older[f]:
                sampled -= 2.5 * T  # older than the filter's time: applied without prediction
            arrival: float | None = sampled + float(delay[f])
            if by_arrival:
                sampled, arrival = float(arrival), None  # type: ignore[arg-type]
            out.append((now + 2e-4, sampled, z, valid[f], int(periods[f]), arrival))
        if idle[cycle]:
            out.append((now + 2e-4, None, np.zeros(3), np.ones(3, dtype=bool), 1, None))  # predict only
        cycle += 1
    return out[:steps]


def test_compiled_filter_is_filterpys_for_1e5_steps() -> None:
    rng = np.random.default_rng(23)
    steps = frames(rng, STEPS)
    compiled, reference = LegEstimator(SETTINGS), FilterpyLeg(SETTINGS)
    t_compiled = t_reference = 0.0
    worst = 0.0
    for now, sampled, z, valid, periods, arrival in steps:
        t0 = time.perf_counter()
        est = compiled.step(now, sampled, z if sampled is not None else None, valid, periods, arrival)
        t1 = time.perf_counter()
        out, stale, rejected = reference.step(now, sampled, z, valid, periods, arrival)
        t_reference += time.perf_counter() - t1
        t_compiled += t1 - t0
        for a, b in ((est.positions, out[0]), (est.velocities, out[1]), (np.array(est.position_sigmas), out[2])):
            worst = max(worst, float(np.max(np.abs(a - b), initial=0.0, where=np.isfinite(b))))
            assert np.array_equal(np.isfinite(a), np.isfinite(b))
        assert np.array_equal(est.stale, stale) and np.array_equal(est.rejected, rejected)
        assert est.ages == tuple(out[3].tolist())
    assert worst <= TOLERANCE, worst
    np.testing.assert_array_equal(compiled._blocks.counts, reference.blocks.counts)
    np.testing.assert_array_equal(compiled.jitter.state, reference.jitter.state)
    # every rule was met on the way
    counts = compiled._blocks.counts
    assert (counts[:, kernels.REJECTED] > 0).all() and (counts[:, kernels.OUT_OF_ORDER] > 0).all()
    assert counts[1, kernels.REINITIALISED] >= 1
    assert compiled.jitter.variance > 0.0
    print(f"\n{STEPS} steps: worst difference {worst:.2e}; per step compiled {t_compiled / STEPS * 1e6:.1f} us, "
          f"filterpy {t_reference / STEPS * 1e6:.1f} us")
