"""EIKNN as an IK solver, in the paper's pure-network mode and in exact-closure mode (the default online).

Exact closure: the network chooses the redundancy (θ1); IK case 1 completes θ2, θ3 so the foot lands exactly on the
desired point. A θ1 outside the feasible band at that point is clamped to the nearest feasible hip angle.

Given the sample period, exact closure also limits how fast θ1 may move from one sample to the next: no faster than
the hip HDU's speed limit allows (|Δθ1| ≤ 0.8·v_max·T/|J_s1|). The network's hip output is smooth inside the
workspace, but where it leaves the feasible band the clamp can jump from one band edge to another; the rate limit
turns such a jump into a motion the hip cylinder can make. Only the feasibility clamp may move θ1 faster (the band
itself moved): limits come first.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from hil.eiknn.network import Eiknn, network_inputs, predict_kernel
from hil.leg.drive import drive_kernel
from hil.leg.feasibility import (
    feasibility_args,
    hip_pose_kernel,
    nearest_feasible_hip_kernel,
    pose_within_limits_kernel,
)
from hil.leg.params import LEG, Leg

Array = NDArray[np.float64]
Mode = Literal["exact", "network"]
MODES: tuple[Mode, ...] = ("exact", "network")

_predict = numba.njit(cache=True)(predict_kernel)
_drive = numba.njit(cache=True)(drive_kernel)


RATE_MARGIN = 0.8  # of the hip HDU speed limit that the exact-closure rate limit allows


@numba.njit(cache=True)
def _online_step(xin, weights, exact, limits, prev, max_hdu_step):
    W1, b1, W2, b2, in_lo, in_hi, out_lo, out_hi = weights
    theta = _predict(xin, W1, b1, W2, b2, in_lo, in_hi, out_lo, out_hi)
    if not exact:
        return theta, pose_within_limits_kernel(theta, *limits[3:]), False
    wanted = theta[0]
    if max_hdu_step > 0.0 and np.all(np.isfinite(prev)):
        _, arm, _ = _drive(prev, limits[3], limits[4], limits[5], limits[6])
        step = max_hdu_step / abs(arm[0])
        wanted = min(max(wanted, prev[0] - step), prev[0] + step)
    th1 = nearest_feasible_hip_kernel(xin[2], xin[3], wanted, 2048, *limits)
    if not np.isfinite(th1):  # no band on the coarse grid: look again on a fine one (workspace edge)
        th1 = nearest_feasible_hip_kernel(xin[2], xin[3], wanted, 32768, *limits)
    if not np.isfinite(th1):
        return theta, False, False
    fixed, ok = hip_pose_kernel(xin[2], xin[3], th1, *limits)
    return fixed, ok, th1 != theta[0]


@dataclass(frozen=True)
class Solution:
    theta: Array  # (..., 3) rad
    within_limits: NDArray[np.bool_]  # (...,)
    clamped: NDArray[np.bool_]  # (...,) exact mode: the network's θ1 had to be moved into the feasible band


class EiknnSolver:
    """Joint angles from two consecutive desired foot positions.

    ``period`` (s) is the time between consecutive calls of :meth:`step` (the control period); with it, exact
    closure rate-limits θ1 (module docstring). Without it every call stands alone, as the paper's network.
    """

    def __init__(self, net: Eiknn, mode: Mode = "exact", leg: Leg = LEG, period: float | None = None) -> None:
        if mode not in MODES:
            raise ValueError(f"EIKNN mode {mode!r}: expected one of {', '.join(MODES)}")
        if period is not None and not period > 0:
            raise ValueError(f"EIKNN period {period!r}: must be a positive number of seconds")
        self.net, self.mode, self.leg, self.period = net, mode, leg, period
        self._weights = tuple(np.ascontiguousarray(getattr(net, k)) for k in
                              ("W1", "b1", "W2", "b2", "in_lo", "in_hi", "out_lo", "out_hi"))  # fmt: skip
        self._limits = feasibility_args(0.0, leg)
        self._xin = np.zeros(4)
        self._max_hdu_step = 0.0 if period is None else RATE_MARGIN * leg.limits.v_max * period
        self._prev = np.full(3, np.nan)

    def reset(self) -> None:
        """Forget the previous pose (the next step is not rate-limited)."""
        self._prev = np.full(3, np.nan)

    def solve(self, X_prev: ArrayLike, X: ArrayLike) -> Solution:
        """Over a sequence of (..., 2) foot positions, in order, through the same compiled step as the control loop
        (rate-limited when the solver has a period: the samples are then ``period`` apart)."""
        inputs = network_inputs(X_prev, X)
        flat = inputs.reshape(-1, 4)
        theta = np.empty((len(flat), 3))
        ok = np.empty(len(flat), dtype=bool)
        clamped = np.empty(len(flat), dtype=bool)
        self.reset()
        for n, row in enumerate(flat):
            th, ok[n], clamped[n] = self.step(*row)
            theta[n] = th
        self.reset()
        shape = inputs.shape[:-1]
        return Solution(theta.reshape(*shape, 3), ok.reshape(shape), clamped.reshape(shape))

    def step(self, x_prev: float, y_prev: float, x: float, y: float) -> tuple[Array, bool, bool]:
        """One control-cycle solve: (θ, within limits, clamped). Compiled: a few µs, clamping included."""
        xin = self._xin
        xin[0], xin[1], xin[2], xin[3] = x_prev, y_prev, x, y
        theta, ok, clamped = _online_step(xin, self._weights, self.mode == "exact", self._limits, self._prev,
                                          self._max_hdu_step)  # fmt: skip
        self._prev = theta if ok else np.full(3, np.nan)
        return theta, ok, clamped
