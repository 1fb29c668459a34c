"""Kalman estimate of each HDU's piston position and velocity from its quantised, noisy displacement sensor.

Model: constant velocity, x = [x_p, v], driven by piecewise-constant white acceleration of standard deviation
``accel_sigma`` (docs/model.md Table 2: |s̈| ≤ a_max, so a_max is the natural default). For a step dt:

    F = [[1, dt], [0, 1]],   Q = σ_a²·G·Gᵀ with G = [dt²/2, dt],   H = [1, 0],   R = q²/12 + σ_n²

(q: the CAN displacement quantum, σ_n: the sensor's own noise). dt is the difference of measurement timestamps,
so jitter and dropped frames are handled exactly rather than assumed away.

Robustness, in the order the cycle meets it:
- *gating*: a measurement whose normalised innovation squared y²/S exceeds ``gate`` is rejected (a spike) and
  counted; the filter keeps its prediction.
- *re-initialisation*: after ``reinit_after`` consecutive rejections the filter restarts at the measurement: a
  genuine jump (a re-zeroed sensor, a slipped encoder) must not be rejected forever.
- *predict-only*: with no frame the estimate is extrapolated (read-only: the filter stays at its newest
  measurement, so a frame sampled before now but after that is folded in at its own time); the covariance grows with
  the time predicted over, so the gate widens on its own.
- *staleness*: the estimate is flagged ``stale`` once the last accepted measurement is older than ``max_age_s``;
  the lifecycle decides what a stale estimate means (the policy lives there, not here).
- *arrival jitter*: a reading timed by its arrival (the fallback of :mod:`hil.cycle.frame_clock`, which times
  it by its counter) and arriving δ after it was sampled while the piston moves at v reads v·δ off.
  :class:`ArrivalJitter` learns the scatter σ_t of the arrivals about the sender's fixed period, and the leg's filter
  adds σ_t²·v̂² to R (and so to the gate) for such readings. With exact timestamps it adds nothing; in the VM rig
  (~10 ms of scatter) the shipped 2 µm R alone let the velocity swing by ±20 mm/s (docs/rig.md).

filterpy's ``KalmanFilter`` does the algebra. Its predict+update costs tens of µs whatever the size (a dozen tiny
``numpy.dot`` calls and defensive copies), so the leg keeps its three HDUs in one 6-state filter: one predict and one
update per cycle, with results identical to three 2-state filters (block-diagonal F, Q, H, R keep P block diagonal).
The rules above run compiled around those two calls (:mod:`hil.cycle.estimator_kernels`): in Python they cost
more than the filter.
:func:`measure` prints the figure for the three HDUs of a leg.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import KalmanFilter
from numpy.typing import NDArray

from hil.cycle import estimator_kernels as kernels
from hil.cycle.tuning import EstimatorSettings

Array = NDArray[np.float64]


@dataclass(frozen=True)
class HduEstimate:
    """State of one HDU at the requested time, with the health the lifecycle needs."""

    position: float  # m, piston displacement x_p
    velocity: float  # m/s
    position_sigma: float  # m, 1-σ of the position estimate
    initialised: bool  # False until the first measurement
    stale: bool  # last accepted measurement older than max_age_s (or none yet)
    age_s: float  # time since the last accepted measurement (inf before the first)


@dataclass
class EstimatorCounters:
    accepted: int = 0
    rejected: int = 0  # spikes: innovation outside the gate
    reinitialised: int = 0
    out_of_order: int = 0  # timestamp older than the filter's: applied without prediction


@dataclass
class ArrivalJitter:
    """The scatter of frame arrivals about the sender's fixed period, learnt online from consecutive arrivals.

    Each interval is divided by the sender's periods it spans (from the frame counter, so a dropped frame is not
    jitter). Independent delays δ on consecutive frames give var(interval) = 2·var(δ), so σ_t² is half the running
    mean square deviation of the interval from the running period.
    """

    alpha: float = 0.05  # weight of the newest interval: a memory of about 20 frames
    max_periods: int = 8  # a longer gap (a silence, a counter restart) says nothing about the jitter
    period: float | None = None  # s, the sender's period as seen here
    deviation_sq: float = 0.0  # s², running mean of (interval − period)²
    intervals: int = 0  # intervals taken in so far (the period is settled after about 1/alpha of them)
    _last: float | None = None

    def add(self, t: float, periods: int = 1) -> None:
        """A frame arrived at t, ``periods`` sender periods after the previous one (0: unknown, not an interval)."""
        if self._last is not None and t > self._last and 1 <= periods <= self.max_periods:
            interval = (t - self._last) / periods
            self.intervals += 1
            if self.period is None:
                self.period = interval
            else:
                deviation = interval - self.period
                self.deviation_sq += self.alpha * (deviation * deviation - self.deviation_sq)
                self.period += self.alpha * deviation
        self._last = t if self._last is None else max(self._last, t)

    @property
    def variance(self) -> float:
        """σ_t², s²: the variance of one frame's arrival delay."""
        return 0.5 * self.deviation_sq


def fill_process_noise(Q: Array, dt: float, accel_sigma: float) -> Array:
    """Q (in place, 2×2) for a step of dt under piecewise-constant white acceleration of σ_a: filterpy's
    ``Q_discrete_white_noise(2, dt, σ_a²)``, written out because that helper costs more than the filter step."""
    g0 = 0.5 * dt * dt
    var = accel_sigma * accel_sigma
    Q[0, 0] = g0 * g0 * var
    Q[0, 1] = Q[1, 0] = g0 * dt * var
    Q[1, 1] = dt * dt * var
    return Q


def _filter(dim_z: int, dim_x: int = 2) -> KalmanFilter:
    kf = KalmanFilter(dim_x=dim_x, dim_z=dim_z)
    # S is diagonal (one 1×1 block per HDU: the HDUs are independent): invert it elementwise, not as a matrix
    kf.inv = np.reciprocal if dim_z == 1 else _inverse_diagonal
    return kf


def _inverse_diagonal(S: Array) -> Array:
    return np.diag(1.0 / S.diagonal())


class FilterBlocks:
    """The policy's state of the HDU blocks of one filter (the arrays :mod:`hil.cycle.estimator_kernels` works
    on): each HDU's filter time (NaN before its first measurement), its newest accepted measurement's time and its
    counts."""

    def __init__(self, n: int) -> None:
        self.t = np.full(n, math.nan)
        self.t_accepted = np.full(n, -math.inf)
        self.counts = np.zeros((n, 5), dtype=np.int64)  # accepted, rejected, reinitialised, out of order, in a row

    def initialised(self, i: int) -> bool:
        return not math.isnan(self.t[i])

    def counters(self, i: int) -> EstimatorCounters:
        c, k = self.counts[i].tolist(), kernels
        return EstimatorCounters(accepted=c[k.ACCEPTED], rejected=c[k.REJECTED], reinitialised=c[k.REINITIALISED],
                                 out_of_order=c[k.OUT_OF_ORDER])  # fmt: skip


class HduStatus:
    """One HDU of a :class:`LegEstimator`: whether it has a measurement yet, and its counts."""

    def __init__(self, blocks: FilterBlocks, i: int) -> None:
        self._blocks, self._i = blocks, i

    @property
    def initialised(self) -> bool:
        return self._blocks.initialised(self._i)

    @property
    def counters(self) -> EstimatorCounters:
        return self._blocks.counters(self._i)

    @property
    def consecutive_rejections(self) -> int:
        return int(self._blocks.counts[self._i, kernels.CONSECUTIVE])


class HduEstimator:
    """Filter of one HDU on its own 2-state filterpy filter. Feed it ``update(t, z)`` for each decoded displacement,
    ``predict(t)`` when none came. The rules are the compiled ones of the leg's filter
    (:mod:`hil.cycle.estimator_kernels`, on one block): the two cannot drift apart."""

    def __init__(self, settings: EstimatorSettings = EstimatorSettings()) -> None:
        self.settings = settings
        self._kf = _filter(1)
        self._kf.H = np.array([[1.0, 0.0]])
        self._kf.R = np.array([[settings.measurement_variance]])
        self._R = settings.measurement_variance
        self._blocks = FilterBlocks(1)
        self._status = HduStatus(self._blocks, 0)
        self._Q = np.zeros((2, 2))  # filled in place each step: allocation costs more than the arithmetic
        self._z = np.zeros(1)
        self._measuring = np.ones(1, dtype=np.bool_)
        self._verdict = np.zeros(1, dtype=np.int64)
        self._out, self._stale, self._rejected = np.empty((4, 1)), np.empty(1, dtype=np.bool_), np.empty(1, np.bool_)

    @property
    def initialised(self) -> bool:
        return self._status.initialised

    @property
    def counters(self) -> EstimatorCounters:
        return self._status.counters

    @property
    def consecutive_rejections(self) -> int:
        return self._status.consecutive_rejections

    def reset(self, t: float, z: float) -> None:
        """Start over at measurement z taken at time t, velocity unknown (σ = v_sigma0)."""
        b = self._blocks
        kernels.reset_block(0, float(t), float(z), self._kf.x, self._kf.P, b.t, b.t_accepted, b.counts, self._R,
                            self.settings.v_sigma0**2)  # fmt: skip

    def predict(self, t: float) -> None:
        """Advance the state to time t without a measurement (no-op before the first one or for t ≤ now)."""
        s = self.settings
        if kernels.advance_blocks(float(t), self._blocks.t, self._kf.F, self._Q, s.accel_sigma * s.accel_sigma):
            self._kf.predict(Q=self._Q)

    def update(self, t: float, z: float) -> bool:
        """Fold in displacement z (m) measured at t (s). Returns False when the gate rejected it as a spike."""
        if not math.isfinite(z):
            raise ValueError(f"displacement {z!r} is not finite; the codec must reject such a frame")
        s, kf, b = self.settings, self._kf, self._blocks
        self.predict(t)
        self._z[0] = z
        kernels.gate_kernel(float(t), self._z, self._measuring, kf.x, kf.P, b.t, b.t_accepted, b.counts, self._R, 0.0,
                            kf.R, float(s.gate), int(s.reinit_after), s.v_sigma0**2, self._verdict)  # fmt: skip
        verdict = int(self._verdict[0])
        if verdict == kernels.UPDATE:
            kf.update(z)
        self._finish(t, t)  # the book-keeping of a measurement folded in, as the leg's
        return verdict != kernels.REJECT

    def estimate(self, t: float) -> HduEstimate:
        """The state extrapolated to time t (read-only: the filter itself stays at its last step)."""
        self._finish(t, math.nan)  # no verdict pending: extrapolation only
        position, velocity, sigma, age = self._out[:, 0].tolist()
        return HduEstimate(position=position, velocity=velocity, position_sigma=sigma,
                           initialised=self._blocks.initialised(0), stale=bool(self._stale[0]), age_s=age)

    def _finish(self, t_now: float, t_meas: float) -> None:
        """The leg's finish_kernel on this one block: the pending verdict's book-keeping, then the state at t_now."""
        s, kf, b = self.settings, self._kf, self._blocks
        kernels.finish_kernel(float(t_now), float(t_meas), self._verdict, kf.x, kf.P, b.t, b.t_accepted, b.counts,
                              0.5 * s.accel_sigma, float(s.max_age_s), self._out, self._stale,
                              self._rejected)  # fmt: skip

    @property
    def covariance(self) -> Array:
        """P at the filter's own time (a copy)."""
        return self._kf.P[0:2, 0:2].copy()


@dataclass(frozen=True)
class LegEstimate:
    """The three HDUs at one instant: what the servo law and the lifecycle read each cycle."""

    positions: Array  # (3,) m
    velocities: Array  # (3,) m/s
    stale: NDArray[np.bool_]  # (3,)
    rejected: NDArray[np.bool_]  # (3,) this cycle's measurement was gated out
    position_sigmas: tuple[float, float, float] = field(repr=False)  # m
    ages: tuple[float, float, float] = field(repr=False)  # s since each HDU's last accepted measurement

    @property
    def hdus(self) -> tuple[HduEstimate, HduEstimate, HduEstimate]:
        """Each HDU's estimate (built on demand: the cycle reads the arrays)."""
        return tuple(HduEstimate(float(self.positions[i]), float(self.velocities[i]), self.position_sigmas[i],
                                 math.isfinite(self.ages[i]), bool(self.stale[i]), self.ages[i])
                     for i in range(3))  # type: ignore[return-value]  # fmt: skip

    @property
    def healthy(self) -> bool:
        """Every HDU initialised and fresh."""
        return not bool(self.stale.any())


class LegEstimator:
    """The three HDUs (hip, knee, ankle) stepped together once per control cycle.

    Their states are the blocks of one 6-state filterpy filter, so a cycle costs one predict and one update for the
    leg instead of three of each. F, Q, H and R are block diagonal, so P stays block diagonal (its off-block entries
    are exact zeros) and the result is the three independent 2-state filters'. The rules around the filter run
    compiled, on the three HDUs at once (:mod:`hil.cycle.estimator_kernels`).
    """

    def __init__(self, settings: EstimatorSettings = EstimatorSettings()) -> None:
        self.settings = settings
        self._kf = _filter(3, dim_x=6)
        self._blocks = FilterBlocks(3)
        self.hdus = tuple(HduStatus(self._blocks, i) for i in range(3))
        self._F = np.eye(6)
        self._Q = np.zeros((6, 6))
        self._H = np.zeros((3, 6))
        self._H[0, 0] = self._H[1, 2] = self._H[2, 4] = 1.0
        self._R0 = settings.measurement_variance
        self._R = np.eye(3) * self._R0
        self._z = np.zeros((3, 1))
        self._accel_var = settings.accel_sigma * settings.accel_sigma
        self._v_var0 = settings.v_sigma0**2
        self._g = 0.5 * settings.accel_sigma
        # the kernels' argument types, fixed (an int from a TOML file would compile another specialisation)
        self._gate, self._reinit_after = float(settings.gate), int(settings.reinit_after)
        self._max_age = float(settings.max_age_s)
        self._all = np.ones(3, dtype=np.bool_)
        self._nothing = np.zeros(3)
        self._verdict = np.zeros(3, dtype=np.int64)
        self.jitter = ArrivalJitter()

    def step(
        self, t_now: float, t_meas: float | None, displacements: Array | None, valid: NDArray[np.bool_] | None = None,
        periods: int = 1, arrival: float | None = None,
    ) -> LegEstimate:
        """One cycle: fold in the displacement frame (taken at ``t_meas``; None when no frame came this cycle),
        skipping HDUs whose ``valid`` entry is False (sensor fault flag), and return the estimate extrapolated to
        ``t_now``. The filter itself stays at the newest measurement time (a frame that arrives late is still newer
        than the last one, and is folded in at its own time). ``periods``: the sender's periods since its previous
        frame (the frame counter's step; 0 when unknown), for the arrival-jitter estimate. ``arrival``: when the
        frame arrived, given when ``t_meas`` is its sampling time from the sender's schedule
        (:mod:`hil.cycle.frame_clock`): then the arrival scatter is learnt from it but adds nothing to R; None:
        ``t_meas`` is the arrival and R grows by the scatter."""
        kf, b, verdict = self._kf, self._blocks, self._verdict
        rows = 0
        t = math.nan
        if t_meas is not None and displacements is not None:
            t = float(t_meas)
            z = np.asarray(displacements, dtype=np.float64)
            measuring = self._all if valid is None else np.asarray(valid, dtype=np.bool_)
            # one predict, of every HDU to the measurement time (none without a measurement: the estimate is
            # extrapolated to now below, read-only, so a later frame sampled before now is still in the filter's
            # future)
            moved = kernels.advance_kernel(t, z, measuring, b.t, self._F, self._Q, self._accel_var)
            if moved == kernels.NOT_FINITE:
                bad = next(float(d) for d, m in zip(z, measuring, strict=True) if m and not math.isfinite(d))
                raise ValueError(f"displacement {bad!r} is not finite; the codec must reject such a frame")
            if moved == kernels.STEPPED:
                kf.predict(F=self._F, Q=self._Q)
            if moved != kernels.NO_MEASUREMENT:
                # gate each measurement against its own prediction, then one update with the accepted ones; R grows
                # by the error the arrival jitter makes at each HDU's predicted speed
                self.jitter.add(t if arrival is None else arrival, periods)
                jitter_var = self.jitter.variance if arrival is None else 0.0
                rows = kernels.gate_kernel(t, z, measuring, kf.x, kf.P, b.t, b.t_accepted, b.counts, self._R0,
                                     float(jitter_var), self._R, self._gate, self._reinit_after, self._v_var0,
                                     verdict)  # fmt: skip
        if rows == 3:
            self._z[:, 0] = z
            kf.update(self._z, R=self._R, H=self._H)
        elif rows:
            take = [i for i in range(3) if verdict[i] == kernels.UPDATE]
            kf.update(np.array([[z[i]] for i in take]), R=self._R[np.ix_(take, take)], H=self._H[take])
        out, stale, rejected = np.empty((4, 3)), np.empty(3, dtype=np.bool_), np.empty(3, dtype=np.bool_)
        kernels.finish_kernel(float(t_now), t, verdict, kf.x, kf.P, b.t, b.t_accepted, b.counts, self._g, self._max_age,
                              out, stale, rejected)  # fmt: skip
        return LegEstimate(positions=out[0], velocities=out[1], stale=stale, rejected=rejected,
                           position_sigmas=tuple(out[2].tolist()), ages=tuple(out[3].tolist()))  # type: ignore[arg-type]

    @property
    def counters(self) -> tuple[EstimatorCounters, EstimatorCounters, EstimatorCounters]:
        return tuple(h.counters for h in self.hdus)  # type: ignore[return-value]

    @property
    def initialised(self) -> bool:
        """Every HDU has had a measurement."""
        return not any(math.isnan(t) for t in self._blocks.t.tolist())

    @property
    def spikes_rejected(self) -> list[int]:
        """Each HDU's measurements gated out as spikes so far (the /health record's, every cycle)."""
        return self._blocks.counts[:, kernels.REJECTED].tolist()


def measure(cycles: int = 20000, rate_hz: float = 1000.0) -> dict[str, float]:
    """Per-cycle cost (µs) of :meth:`LegEstimator.step` for three HDUs on a noisy 1 kHz ramp."""
    rng = np.random.default_rng(0)
    est = LegEstimator()
    dt = 1.0 / rate_hz
    z = 0.035 + 0.05 * dt * np.arange(cycles)[:, None] + rng.normal(0.0, 2e-6, (cycles, 3))
    costs = np.empty(cycles)
    for k in range(cycles):
        t = k * dt
        t0 = time.perf_counter()
        est.step(t + 0.2 * dt, t, z[k])
        costs[k] = time.perf_counter() - t0
    costs *= 1e6
    single = HduEstimator()
    single.update(0.0, 0.0)
    t0 = time.perf_counter()
    for k in range(1, cycles):
        single.update(k * dt, 0.0)
    per_hdu = (time.perf_counter() - t0) / (cycles - 1) * 1e6
    return {
        "estimator_leg_step_us_median": float(np.median(costs)),
        "estimator_leg_step_us_p99": float(np.percentile(costs, 99)),
        "estimator_hdu_update_us_mean": per_hdu,
    }


if __name__ == "__main__":
    for key, value in measure().items():
        print(f"{key}: {value:.1f}")
