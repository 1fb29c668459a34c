"""The estimator's policy around filterpy's algebra, compiled: the per-HDU arithmetic of one step, for n HDUs at once.

:mod:`hil.cycle.estimator` states the rules (timestamps, gating, re-initialisation, extrapolation, staleness);
these kernels are those rules and nothing else, and filterpy's ``KalmanFilter.predict``/``update`` still does the
filter between them. A step is three calls:

1. :func:`advance_kernel`: the frame's values checked, each HDU's time to the measurement's, and its blocks of F and
   Q for the step;
2. (filterpy ``predict``) then :func:`gate_kernel`: each measurement against its own prediction: initialise, update,
   reject as a spike, or re-initialise after ``reinit_after`` rejections in a row; R's diagonal for the update;
3. (filterpy ``update`` with the accepted rows) then :func:`finish_kernel`: the accepted measurements' book-keeping
   and every HDU's state extrapolated to now, read-only.

Why compiled: in Python the same rules cost more than filterpy itself (three HDU objects, a dozen numpy scalar
reads and writes each, lists turned into arrays every cycle: LegEstimator.step 168 -> 144 µs p50 inside the 1 kHz
lockstep loop, filterpy's predict + update 97 µs of it; measured with perf_counter_ns spans on the loaded build
machine). The arithmetic is written in the order the Python had it (no fastmath): the estimates and the closed-loop
runs came out the same to the bit. The standalone :class:`~hil.cycle.estimator.HduEstimator` runs the same
kernels on one block, so tests/test_estimator.py holds both to the rules, and tests/test_estimator_kernels.py the
leg's filter to three independent HDU filters.

State per HDU (arrays owned by the caller): ``t_state`` the filter's time (NaN: no measurement yet), ``t_accepted``
the newest accepted measurement's time (−inf before one), ``counts`` (n, 5) int64: accepted, rejected,
reinitialised, out of order, consecutive rejections. HDU i is block 2i..2i+1 of the filter state (x_p, v).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

# columns of ``counts``
ACCEPTED, REJECTED, REINITIALISED, OUT_OF_ORDER, CONSECUTIVE = 0, 1, 2, 3, 4
# what :func:`gate_kernel` decided per HDU
IDLE, UPDATE, REJECT, INITIALISED_NOW, REINITIALISED_NOW = 0, 1, 2, 3, 4
# what :func:`advance_kernel` found
NOT_FINITE, NO_MEASUREMENT, MEASURED, STEPPED = -1, 0, 1, 2


@numba.njit(cache=True)
def advance_blocks(t_meas: float, t_state: Array, F: Array, Q: Array, accel_var: float) -> bool:
    """Move every initialised HDU's time forward to ``t_meas`` and write its blocks of F and Q for the step (dt = 0
    for an HDU that is not behind it). Returns True when some HDU has a step to predict over."""
    stepped = False
    for i in range(t_state.shape[0]):
        dt = 0.0
        t = t_state[i]
        if not math.isnan(t) and t_meas > t:
            dt = t_meas - t
            t_state[i] = t_meas
            stepped = True
        j = 2 * i
        F[j, j + 1] = dt
        g0 = 0.5 * dt * dt
        Q[j, j] = g0 * g0 * accel_var
        Q[j, j + 1] = g0 * dt * accel_var
        Q[j + 1, j] = g0 * dt * accel_var
        Q[j + 1, j + 1] = dt * dt * accel_var
    return stepped


@numba.njit(cache=True)
def advance_kernel(t_meas: float, z: Array, measuring: NDArray[np.bool_], t_state: Array, F: Array, Q: Array,
                   accel_var: float) -> int:  # fmt: skip
    """A frame taken at ``t_meas`` with displacements z, ``measuring`` the HDUs whose value is valid: NOT_FINITE
    (nothing touched: a valid value is not finite), NO_MEASUREMENT (no valid value: nothing to do), MEASURED (no HDU
    behind it) or STEPPED (predict with F and Q, as :func:`advance_blocks` wrote them)."""
    any_measuring = False
    for i in range(t_state.shape[0]):
        if measuring[i]:
            if not math.isfinite(z[i]):
                return NOT_FINITE
            any_measuring = True
    if not any_measuring:
        return NO_MEASUREMENT
    return STEPPED if advance_blocks(t_meas, t_state, F, Q, accel_var) else MEASURED


@numba.njit(cache=True)
def reset_block(i: int, t: float, z: float, x: Array, P: Array, t_state: Array, t_accepted: Array,
                counts: NDArray[np.int64], R0: float, v_var0: float) -> None:  # fmt: skip
    """Start HDU i over at measurement z taken at t, velocity unknown."""
    j = 2 * i
    x[j, 0] = z
    x[j + 1, 0] = 0.0
    P[j, :] = 0.0
    P[j + 1, :] = 0.0
    P[:, j] = 0.0
    P[:, j + 1] = 0.0
    P[j, j] = R0
    P[j + 1, j + 1] = v_var0
    t_state[i] = t
    t_accepted[i] = t
    counts[i, CONSECUTIVE] = 0


@numba.njit(cache=True)
def gate_kernel(t_meas: float, z: Array, measuring: NDArray[np.bool_], x: Array, P: Array, t_state: Array,
                t_accepted: Array, counts: NDArray[np.int64], R0: float, jitter_var: float, R: Array, gate: float,
                reinit_after: int, v_var0: float, verdict: NDArray[np.int64]) -> int:  # fmt: skip
    """Each measuring HDU's verdict on its measurement z[i] (after the predict; ``verdict`` per HDU, IDLE for the
    others), with R[i, i] set to R0 + the arrival-jitter term σ_t²·v̂² (``jitter_var`` = σ_t², 0 for a frame timed
    by its counter) that the gate adds too. Initialisations and re-initialisations are done here. Returns the number
    of HDUs to update."""
    rows = 0
    for i in range(t_state.shape[0]):
        verdict[i] = IDLE
        if not measuring[i]:
            continue
        j = 2 * i
        initialised = not math.isnan(t_state[i])
        v = x[j + 1, 0] if initialised else 0.0
        extra = jitter_var * v * v
        R[i, i] = R0 + extra
        if not initialised:
            reset_block(i, t_meas, z[i], x, P, t_state, t_accepted, counts, R0, v_var0)
            counts[i, ACCEPTED] += 1
            verdict[i] = INITIALISED_NOW
            continue
        if t_meas < t_state[i]:
            counts[i, OUT_OF_ORDER] += 1
        y = z[i] - x[j, 0]
        if y * y / (P[j, j] + R0 + extra) > gate:
            counts[i, REJECTED] += 1
            counts[i, CONSECUTIVE] += 1
            if counts[i, CONSECUTIVE] >= reinit_after:
                counts[i, REINITIALISED] += 1
                reset_block(i, t_state[i], z[i], x, P, t_state, t_accepted, counts, R0, v_var0)
                counts[i, ACCEPTED] += 1
                verdict[i] = REINITIALISED_NOW
            else:
                verdict[i] = REJECT
            continue
        verdict[i] = UPDATE
        rows += 1
    return rows


@numba.njit(cache=True)
def finish_kernel(t_now: float, t_meas: float, verdict: NDArray[np.int64], x: Array, P: Array, t_state: Array,
                  t_accepted: Array, counts: NDArray[np.int64], g: float, max_age: float, out: Array,
                  stale: NDArray[np.bool_], rejected: NDArray[np.bool_]) -> None:  # fmt: skip
    """Book-keeping of the measurements the update folded in, then every HDU at ``t_now``: ``out`` (4, n) position,
    velocity, position σ, age of the newest accepted measurement; ``stale`` (age > max_age), ``rejected`` (this
    step's measurement gated out). g = σ_a/2. Read-only for the filter; ``verdict`` is left all IDLE for the next
    step."""
    for i in range(t_state.shape[0]):
        if verdict[i] == UPDATE:
            counts[i, CONSECUTIVE] = 0
            counts[i, ACCEPTED] += 1
            if t_meas > t_accepted[i]:
                t_accepted[i] = t_meas
        rejected[i] = verdict[i] == REJECT
        verdict[i] = IDLE
        t = t_state[i]
        if math.isnan(t):
            out[0, i] = np.nan
            out[1, i] = np.nan
            out[2, i] = np.inf
            out[3, i] = np.inf
            stale[i] = True
            continue
        a = t_now - t_accepted[i]
        j = 2 * i
        h = t_now - t
        if h < 0.0:
            h = 0.0
        gh = g * h * h
        x0, x1 = x[j, 0], x[j + 1, 0]
        out[0, i] = x0 + h * x1
        out[1, i] = x1
        out[2, i] = math.sqrt(P[j, j] + 2.0 * h * P[j, j + 1] + h * h * P[j + 1, j + 1] + gh * gh)
        out[3, i] = a
        stale[i] = a > max_age
