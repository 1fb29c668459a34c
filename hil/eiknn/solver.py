"""EIKNN as an IK solver, in the paper's pure-network mode and in exact-closure mode (the default online).

Exact closure: the network chooses the redundancy (θ1); IK case 1 completes θ2, θ3 so the foot lands exactly on the
desired point. A θ1 outside the feasible band at that point is clamped to the nearest feasible hip angle.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from hil.eiknn.network import Eiknn, network_inputs, predict_kernel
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


@numba.njit(cache=True)
def _online_step(xin, weights, exact, limits):
    W1, b1, W2, b2, in_lo, in_hi, out_lo, out_hi = weights
    theta = _predict(xin, W1, b1, W2, b2, in_lo, in_hi, out_lo, out_hi)
    if not exact:
        return theta, pose_within_limits_kernel(theta, *limits[3:]), False
    th1 = nearest_feasible_hip_kernel(xin[2], xin[3], theta[0], 2048, *limits)
    if not np.isfinite(th1):  # no band on the coarse grid: look again on a fine one (workspace edge)
        th1 = nearest_feasible_hip_kernel(xin[2], xin[3], theta[0], 32768, *limits)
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
    """Joint angles from two consecutive desired foot positions."""

    def __init__(self, net: Eiknn, mode: Mode = "exact", leg: Leg = LEG) -> None:
        if mode not in MODES:
            raise ValueError(f"EIKNN mode {mode!r}: expected one of {', '.join(MODES)}")
        self.net, self.mode, self.leg = net, mode, leg
        self._weights = tuple(np.ascontiguousarray(getattr(net, k)) for k in
                              ("W1", "b1", "W2", "b2", "in_lo", "in_hi", "out_lo", "out_hi"))  # fmt: skip
        self._limits = feasibility_args(0.0, leg)
        self._xin = np.zeros(4)

    def solve(self, X_prev: ArrayLike, X: ArrayLike) -> Solution:
        """Vectorised over (..., 2) foot positions, through the same compiled step as the control loop."""
        inputs = network_inputs(X_prev, X)
        flat = inputs.reshape(-1, 4)
        theta = np.empty((len(flat), 3))
        ok = np.empty(len(flat), dtype=bool)
        clamped = np.empty(len(flat), dtype=bool)
        for n, row in enumerate(flat):
            th, ok[n], clamped[n] = self.step(*row)
            theta[n] = th
        shape = inputs.shape[:-1]
        return Solution(theta.reshape(*shape, 3), ok.reshape(shape), clamped.reshape(shape))

    def step(self, x_prev: float, y_prev: float, x: float, y: float) -> tuple[Array, bool, bool]:
        """One control-cycle solve: (θ, within limits, clamped). Compiled: a few µs, clamping included."""
        xin = self._xin
        xin[0], xin[1], xin[2], xin[3] = x_prev, y_prev, x, y
        return _online_step(xin, self._weights, self.mode == "exact", self._limits)
