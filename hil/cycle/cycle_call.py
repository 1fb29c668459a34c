"""The control cycle's arithmetic after decode as one compiled call: every displacement frame of the cycle folded into
the leg's filter at its own sampling time with the energy accounted between consecutive frames, the HDU setpoint
from the solver's joint angles, the servo law with its adaptation and the valve inversion, the following error and
the measured foot for the records.

:func:`cycle_kernel` calls the kernels that define each step (:mod:`hil.cycle.estimator_kernels`,
:mod:`hil.cycle.cycle_kernels`), in the order :class:`~hil.cycle.controller.Controller` had them as separate
calls; the state lives in arrays the controller's parts own (the filter's x, P and counts, the LuGre state and
energy totals, the servo's integrator and adapted values), updated in place. Why one call: each numba dispatch from
Python costs microseconds on this machine's loaded cores, and the numpy glue between them (arrays made, copied and
turned into lists) cost more than the arithmetic. What stays in Python around it: decoding (python-can frames), the
network's inference (torch), the approach's quintic, the lifecycle and the records' dictionaries.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from hil.cycle.cycle_kernels import displacement_kernel, energy_kernel, foot_kernel, servo_kernel
from hil.cycle.estimator_kernels import NOT_FINITE, REJECTED, leg_step_kernel

Array = NDArray[np.float64]

# the setpoint's source this cycle
HOLD, GIVEN, TRACK = 0, 1, 2  # hold where the leg is; x_ref, v_ref given (the approach); from the joint angles
DONE = -1  # what cycle_kernel returns when every frame is in; i ≥ 0: frame i needs the energy model in numpy;
# −2 − i: frame i has a valid value that is not finite (nothing of it taken in)
# indices into ``acc`` (the accounting's scalars) and ``results``
ACC_TO, ACC_PRESSURES_VALID = 0, 1
R_FOLLOWING_ERROR, R_SERVO_FINITE, R_SETPOINT_FINITE = 0, 1, 2


@numba.njit(cache=True)
def frames_kernel(now: float, n: int, start: int, frame_t: Array, frame_z: Array, frame_valid: NDArray[np.bool_],
                  frame_periods: NDArray[np.int64], frame_arrival: Array, x: Array, P: Array, t_state: Array,
                  t_accepted: Array, counts: NDArray[np.int64], F: Array, Q: Array, R: Array, jitter: Array,
                  settings: Array, verdict: NDArray[np.int64], est: Array, stale: NDArray[np.bool_],
                  rejected: NDArray[np.bool_], acc: Array, p1: Array, p2: Array, u_held: Array, pressures_ok: bool,
                  grid: Array, tables: Array, lugre_z: Array, lugre: Array, energy_hdu: Array, lines: Array,
                  totals: Array, power: Array) -> int:  # fmt: skip
    """Frames ``start`` to n − 1 of the cycle (time, z, valid, the counter's step, arrival: NaN when timed by it)
    into the filter, each estimate at ``now`` into ``est`` (4, 3); after each, the energy over the interval since the
    newest frame accounted so far (Controller._estimate's rule). With no frame (n = 0) the estimate is extrapolated."""
    if n == 0:
        # (argument types as below: one specialisation; t NaN: the values are not read)
        leg_step_kernel(now, frame_t[0] * math.nan, frame_z[0], frame_valid[0], frame_periods[0], frame_arrival[0], x,
                        P, t_state, t_accepted, counts, F, Q, R, jitter, settings, verdict, est, stale,
                        rejected)  # fmt: skip
        return DONE
    for f in range(start, n):
        t = frame_t[f]
        moved = leg_step_kernel(now, t, frame_z[f], frame_valid[f], frame_periods[f], frame_arrival[f], x, P,
                                t_state, t_accepted, counts, F, Q, R, jitter, settings, verdict, est, stale,
                                rejected)  # fmt: skip
        if moved == NOT_FINITE:
            return -2 - f
        to = acc[ACC_TO]
        if not math.isnan(to) and t > to:
            if not pressures_ok:
                acc[ACC_PRESSURES_VALID] = 0.0
            if not energy_kernel(est[1], p1, p2, u_held, t - to, pressures_ok, grid, tables, lugre_z, lugre,
                                 energy_hdu, lines, totals, power):  # fmt: skip
                return f  # beyond the tables: the caller evaluates the model, then goes on from f + 1
        acc[ACC_TO] = t if math.isnan(to) else max(t, to)
    return DONE


@numba.njit(cache=True)
def command_kernel(mode: int, theta: Array, L0: float, drive: Array, behind: int, has_prev: bool, x_prev: Array,
                   period: float, x_ref: Array, v_ref: Array, x_next: Array, est: Array, p1: Array, p2: Array,
                   pressures_ok: NDArray[np.bool_], forget: bool, integral: Array, flow_gain: Array, offset: Array,
                   leakage: Array, last: Array, gains: Array, servo_hdu: Array, servo_out: Array, dx_meas: Array,
                   links: Array, foot: Array, results: Array) -> None:  # fmt: skip
    """The setpoint (``mode``: HOLD at the estimate, GIVEN in x_ref and v_ref, or TRACK: the previous target now,
    skipped ahead by ``behind`` samples, and the velocity that reaches ``x_next`` from the joint angles in one
    period: Controller._setpoint's rule), then the servo law (its memory forgotten first when ``forget``) with its
    state updated in place, the following error and the measured foot. ``results``: following error (0 when not
    finite), servo commands finite (1/0), setpoint finite (1/0)."""
    setpoint_finite = True
    if mode == HOLD:
        for i in range(3):
            x_ref[i] = est[0, i]
            v_ref[i] = 0.0
    elif mode == TRACK:
        displacement_kernel(theta, L0, drive, x_next)
        share = behind / (behind + 1)
        for i in range(3):
            xr = x_prev[i] if has_prev else x_next[i]
            if behind > 0:
                xr = xr + (x_next[i] - xr) * share
            x_ref[i] = xr
            v_ref[i] = (x_next[i] - xr) / period
            setpoint_finite = setpoint_finite and math.isfinite(x_next[i])
    if forget:
        last[:, :] = np.nan
    finite = servo_kernel(x_ref, v_ref, est[0], est[1], p1, p2, pressures_ok, integral, flow_gain, offset, leakage,
                          last, period, gains, servo_hdu, servo_out)  # fmt: skip
    for i in range(3):
        integral[i] = servo_out[2, i]
        flow_gain[0, i] = servo_out[4, i]
        flow_gain[1, i] = servo_out[5, i]
        offset[i] = servo_out[6, i]
        leakage[i] = servo_out[7, i]
        for r in range(8):
            last[r, i] = servo_out[8 + r, i]
    error = 0.0
    for i in range(3):
        e = abs(x_ref[i] - est[0, i])
        if not math.isfinite(e):
            error = 0.0
            break
        error = max(error, e)
    foot_kernel(dx_meas, L0, drive, links, foot)
    results[R_FOLLOWING_ERROR] = error
    results[R_SERVO_FINITE] = 1.0 if finite else 0.0
    results[R_SETPOINT_FINITE] = 1.0 if setpoint_finite else 0.0


@numba.njit(cache=True)
def cycle_kernel(now: float, n: int, frame_t: Array, frame_z: Array, frame_valid: NDArray[np.bool_],
                 frame_periods: NDArray[np.int64], frame_arrival: Array, x: Array, P: Array, t_state: Array,
                 t_accepted: Array, counts: NDArray[np.int64], F: Array, Q: Array, R: Array, jitter: Array,
                 settings: Array, verdict: NDArray[np.int64], est: Array, stale: NDArray[np.bool_],
                 rejected: NDArray[np.bool_], acc: Array, p1: Array, p2: Array, u_held: Array, pressures_ok: bool,
                 grid: Array, tables: Array, lugre_z: Array, lugre: Array, energy_hdu: Array, lines: Array,
                 totals: Array, power: Array, mode: int, theta: Array, L0: float, drive: Array, behind: int,
                 has_prev: bool, x_prev: Array, period: float, x_ref: Array, v_ref: Array, x_next: Array,
                 servo_pressures_ok: NDArray[np.bool_], forget: bool, integral: Array, flow_gain: Array,
                 offset: Array, leakage: Array, last: Array, gains: Array, servo_hdu: Array, servo_out: Array,
                 dx_meas: Array, links: Array, foot: Array, results: Array, X_des: Array, row: Array,
                 columns: NDArray[np.int64], estimate_only: bool) -> int:  # fmt: skip
    """:func:`frames_kernel` then, unless it stopped early or ``estimate_only`` (the caller needs this cycle's
    estimate for its setpoint), :func:`command_kernel` and :func:`record_kernel`: a cycle's arithmetic in one call.
    Returns frames_kernel's verdict; the command stage ran when it is DONE and not ``estimate_only``."""
    # from frame 0 (n * 0: an int64 as the Python caller's, not the literal 0: one specialisation of frames_kernel)
    done = frames_kernel(now, n, n * 0, frame_t, frame_z, frame_valid, frame_periods, frame_arrival, x, P, t_state,
                         t_accepted, counts, F, Q, R, jitter, settings, verdict, est, stale, rejected, acc, p1, p2,
                         u_held, pressures_ok, grid, tables, lugre_z, lugre, energy_hdu, lines, totals,
                         power)  # fmt: skip
    if done == DONE and not estimate_only:
        command_kernel(mode, theta, L0, drive, behind, has_prev, x_prev, period, x_ref, v_ref, x_next, est, p1, p2,
                       servo_pressures_ok, forget, integral, flow_gain, offset, leakage, last, gains, servo_hdu,
                       servo_out, dx_meas, links, foot, results)  # fmt: skip
        record_kernel(row, columns, dx_meas, est, p1, p2, theta, x_ref, v_ref, X_des, foot, servo_out[0], flow_gain,
                      offset, leakage, power, totals, counts)  # fmt: skip
    return done


class FrameBuffer:
    """The displacement frames of one cycle, in arrival order, in arrays :func:`cycle_kernel` reads: each frame's
    sampling time, values, valid flags, the sender's periods since the frame before (the counter's step, 0 when
    unknown) and its arrival when the sampling time came from the counter (NaN: timed by its arrival). Grows by
    doubling when a cycle brings more frames than it holds (after a pause; never in steady state)."""

    def __init__(self, capacity: int = 64) -> None:
        self.n = 0
        self._allocate(capacity)

    def _allocate(self, capacity: int) -> None:
        old = [getattr(self, name, None) for name in ("t", "z", "valid", "periods", "arrival")]
        self.t = np.zeros(capacity)
        self.z = np.zeros((capacity, 3))
        self.valid = np.ones((capacity, 3), dtype=np.bool_)
        self.periods = np.zeros(capacity, dtype=np.int64)
        self.arrival = np.full(capacity, np.nan)
        for new, kept in zip((self.t, self.z, self.valid, self.periods, self.arrival), old, strict=True):
            if kept is not None:
                new[: self.n] = kept[: self.n]

    def add(self, t: float, dx: tuple[float, ...], valid: NDArray[np.bool_], periods: int,
            arrival: float | None) -> None:  # fmt: skip
        n = self.n
        if n == self.t.shape[0]:
            self._allocate(2 * n)
        self.t[n] = t
        self.z[n] = dx
        self.valid[n] = valid
        self.periods[n] = periods
        self.arrival[n] = math.nan if arrival is None else arrival
        self.n = n + 1

    def clear(self) -> None:
        self.n = 0


@numba.njit(cache=True)
def record_kernel(row: Array, columns: NDArray[np.int64], dx: Array, est: Array, p1: Array, p2: Array, theta: Array,
                  x_ref: Array, v_ref: Array, X_des: Array, foot: Array, u: Array, flow_gain: Array, offset: Array,
                  leakage: Array, power: Array, totals: Array, counts: NDArray[np.int64]) -> None:  # fmt: skip
    """The cycle's numbers into its record row (hil.cycle.cycle_records: ``columns`` are the fields' first
    columns in its FIELDS order)."""
    c = columns
    for i in range(3):
        row[c[0] + i] = dx[i]
        row[c[1] + i] = est[0, i]
        row[c[2] + i] = est[1, i]
        row[c[3] + i] = p1[i]
        row[c[4] + i] = p2[i]
        row[c[5] + i] = theta[i]
        row[c[6] + i] = x_ref[i]
        row[c[7] + i] = v_ref[i]
        row[c[10] + i] = u[i]
        row[c[11] + i] = flow_gain[0, i]
        row[c[11] + 3 + i] = flow_gain[1, i]
        row[c[12] + i] = offset[i]
        row[c[13] + i] = leakage[i]
        for k in range(5):
            row[c[14] + 3 * k + i] = power[k, i]
            row[c[15] + 3 * k + i] = totals[k, i]
        row[c[16] + i] = counts[i, REJECTED]
    for i in range(2):
        row[c[8] + i] = X_des[i]
        row[c[9] + i] = foot[i]
