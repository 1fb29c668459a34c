"""The DP planner for known paths (``control.planner = "dp"``): the lattice DP's minimum-energy hip angle, planned
over the whole path at load, followed online through the same exact closure as EIKNN.

Planning: the lattice DP (§3.2) on nodes spaced like ``hil evaluate``'s ``dp`` method, θ1 expanded between the nodes
by PCHIP onto the samples. A looped path (the gait; a line run there and back) must end its pass at the hip angle it
began with, or the hip jumps where one pass wraps to the next: the cyclic DP (j_0 = j_{N−1}). Its free start costs
one full DP per candidate start angle (`hil.dp.lattice` scans about 25), so the planner runs the free DP first: when
its optimum closes the loop by itself (the there-and-back line does) it is the cyclic optimum too (the optimum of a
relaxation that meets the constraint); otherwise the cyclic DP runs from the free optimum's start angle and from
its end angle, and the cheaper one is taken (3 DP runs, not 25; not proven optimal).

Following: per sample, the planned θ1 is what the network's output is in exact-closure EIKNN: the HDU speed
projection (at most 0.8·v_max per piston), the clamp into the feasible hip band, IK case 1 for the knee and ankle.
The planner replaces the network; nothing else in the cycle changes. A path known only as it streams in cannot be
planned: the configuration refuses ``planner = "dp"`` for any trajectory whose whole path is not known at load.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from hil.dp.lattice import (
    DP_ACCEL_MARGIN,
    DP_STROKE_MARGIN,
    LatticeSettings,
    clamp_into_band,
    interpolate_hip,
    solve_nodes,
)
from hil.eiknn.solver import RATE_MARGIN, Solution, _hip_rate, into_band_kernel
from hil.leg.feasibility import feasibility_args, hip_pose_kernel
from hil.leg.params import LEG, Leg
from hil.trajectory.foot import FootTrajectory

Array = NDArray[np.float64]

@dataclass(frozen=True, eq=False)
class HipPlan:
    """The planned θ1 at the path's samples, and what the planning cost."""

    t: Array  # (N,) s, the path's samples
    theta1: Array  # (N,) rad
    cost_J: float  # the DP's node-grid energy (model P)
    n_nodes: int
    n_theta: int
    cyclic: bool
    seconds: float  # wall time of the planning

    @property
    def seconds_per_second(self) -> float:
        """Planning time per second of path."""
        return self.seconds / max(float(self.t[-1] - self.t[0]), 1e-9)


class PlanError(ValueError):
    """The DP found no path within the limits (the reason says where)."""


def plan_hip(path: FootTrajectory, t: ArrayLike, n_theta: int = 1024, node_spacing: float = 2.0 / 124,
             cyclic: bool | None = None, leg: Leg = LEG) -> HipPlan:  # fmt: skip
    """The minimum-energy θ1 along ``path``, at the times ``t`` (s within [0, duration]).

    ``cyclic`` None: cyclic when the path is (it wraps around where it is looped)."""
    started = time.perf_counter()
    cyclic = path.cyclic if cyclic is None else cyclic
    n_nodes = max(125, math.ceil(path.duration / node_spacing - 1e-9) + 1)
    nodes = path.resample(n_nodes)
    # the margins and the expansion of hil evaluate's reference DP: its θ1 between the nodes stays within the limits
    settings = LatticeSettings(n_theta=n_theta, n_nodes=n_nodes, margin=DP_STROKE_MARGIN,
                               accel_margin=DP_ACCEL_MARGIN)  # fmt: skip
    result = solve_nodes(nodes.t, nodes.X, settings, leg)
    if not result.feasible:
        raise PlanError(f"DP planner on {path.name!r}: {result.reason}")
    if cyclic and result.j[0] != result.j[-1]:
        # the free optimum does not close the loop: the cyclic DP from its start angle and from its end angle
        loops = [solve_nodes(nodes.t, nodes.X, replace(settings, cyclic=True, start=float(result.theta[i, 0])), leg)
                 for i in (0, -1)]  # fmt: skip
        feasible = [r for r in loops if r.feasible]
        if not feasible:
            raise PlanError(f"DP planner on {path.name!r} (looped): {loops[0].reason}")
        result = min(feasible, key=lambda r: r.cost)
    t = np.asarray(t, dtype=float)
    theta1 = clamp_into_band(path.position(t), interpolate_hip(result.t, result.theta[:, 0], t, "spline"), leg)
    return HipPlan(np.asarray(t, dtype=float), theta1, result.cost, n_nodes, n_theta, cyclic,
                   time.perf_counter() - started)


@numba.njit(cache=True)
def close_prescribed(x, y, wanted, foot_velocity, limits, prev, period, v_lim):
    """Exact closure of a prescribed θ1 at foot (x, y) moving at ``foot_velocity`` (EIKNN's, with a plan or a rate
    law in the network's place): HDU speed projection, band clamp, IK case 1. (θ, ok, clamped)."""
    target = wanted
    if period > 0.0 and np.all(np.isfinite(prev)):
        target = prev[0] + period * _hip_rate(prev, foot_velocity, (wanted - prev[0]) / period, limits, v_lim)
    th1 = into_band_kernel(x, y, target, prev[0], limits)
    if not np.isfinite(th1):
        return np.full(3, np.nan), False, False
    theta, ok = hip_pose_kernel(x, y, th1, *limits)
    return theta, ok, th1 != wanted


@numba.njit(cache=True)
def _follow_step(x_prev, y_prev, x, y, wanted, limits, prev, period, v_lim):
    """:func:`close_prescribed` with the foot's velocity from the two targets, as the cycle knows it."""
    foot_velocity = np.array([(x - x_prev) / period, (y - y_prev) / period]) if period > 0.0 else np.zeros(2)
    return close_prescribed(x, y, wanted, foot_velocity, limits, prev, period, v_lim)


class PlannedSolver:
    """The cycle's IK with a plan in the network's place: the interface of :class:`hil.eiknn.EiknnSolver`, plus
    :meth:`cue`, which tells it the sample the next :meth:`step` solves for (the controller calls it while tracking;
    a step without a cue solves for sample 0, the start pose)."""

    mode = "exact"
    offsets: tuple[float, ...] = ()  # no path preview: the plan already knows the whole path

    def __init__(self, plan: HipPlan, looped: bool, leg: Leg = LEG, period: float | None = None) -> None:
        if period is not None and not period > 0:
            raise ValueError(f"planner period {period!r}: must be a positive number of seconds")
        self.plan, self.looped, self.leg, self.period = plan, looped, leg, period
        self._theta1 = plan.theta1.tolist()
        self._n = len(self._theta1) - 1 if looped else len(self._theta1)  # a looped plan's last sample is its first
        self._limits = feasibility_args(0.0, leg)
        self._period = 0.0 if period is None else float(period)
        self._v_lim = RATE_MARGIN * leg.limits.v_max
        self._prev = np.full(3, np.nan)
        self._k = 0

    def cue(self, k: int) -> None:
        self._k = k

    def wanted(self, k: int) -> float:
        """The planned θ1 of sample k (counted from the start of the motion)."""
        i = k % self._n if self.looped else min(max(k, 0), self._n - 1)
        return self._theta1[i]

    def reset(self, start_theta1: float | None = None) -> None:
        """Forget the previous pose; the start is the plan's own (a start chosen for a network is ignored)."""
        self._prev = np.full(3, np.nan)
        self._k = 0

    def step(self, x_prev: float, y_prev: float, x: float, y: float, preview: Array | None = None,
             trim: float = 0.0) -> tuple[Array, bool, bool]:  # fmt: skip
        # ``preview`` and ``trim`` are the policy network's (the cycle passes them to whichever solver it has)
        theta, ok, clamped = _follow_step(x_prev, y_prev, x, y, self.wanted(self._k), self._limits, self._prev,
                                          self._period, self._v_lim)  # fmt: skip
        self._prev = theta if ok else np.full(3, np.nan)
        self._k = 0
        return theta, ok, clamped

    def solve(self, X_prev: ArrayLike, X: ArrayLike) -> Solution:
        """Over the plan's samples in order (sample n is X[n]), as the cycle follows them."""
        Xp, Xn = np.asarray(X_prev, dtype=float), np.asarray(X, dtype=float)
        n = len(Xn)
        theta = np.empty((n, 3))
        ok = np.empty(n, dtype=bool)
        clamped = np.empty(n, dtype=bool)
        self.reset()
        for i in range(n):
            self.cue(i)
            theta[i], ok[i], clamped[i] = self.step(Xp[i, 0], Xp[i, 1], Xn[i, 0], Xn[i, 1])
        self.reset()
        return Solution(theta, ok, clamped)


def follow_plan(path: FootTrajectory, n_theta: int = 1024, node_spacing: float = 2.0 / 124,
                leg: Leg = LEG) -> tuple[Array, HipPlan, Solution]:  # fmt: skip
    """θ (N, 3) on ``path.t`` as the service's planner gives it: plan at the samples, follow through exact closure
    with the sample spacing as the period (what ``hil evaluate``'s ``dp_planner`` method scores)."""
    plan = plan_hip(path, path.t, n_theta, node_spacing, leg=leg)
    period = float(np.median(np.diff(path.t)))
    solver = PlannedSolver(plan, looped=False, leg=leg, period=period)
    X = path.X
    solution = solver.solve(np.concatenate([X[:1], X[:-1]]), X)
    return solution.theta, plan, solution
