"""EIKNN as an IK solver, in the paper's pure-network mode and in exact-closure mode (the default online).

Exact closure: the network chooses the redundancy (θ1); IK case 1 completes θ2, θ3 so the foot lands exactly on the
desired point. A θ1 outside the feasible band at that point is clamped into it: to the band's edge on the side of the
previous hip angle (the hip cannot jump across an infeasible stretch of θ1), on a first step to the nearest feasible
hip angle.

Given the sample period, exact closure also keeps the three HDU speeds within their limit. With θ1 prescribed, the
knee and ankle rates follow from the foot velocity (docs/model.md Eq. 47): [θ̇2 θ̇3] = [J2 J3]⁻¹(Ẋ − J1 θ̇1), so every
piston speed ṡ_i = J_s,i θ̇_i is affine in θ̇1, and |ṡ_i| ≤ 0.8·v_max is an interval of θ̇1. The network's wish
(θ1_net − θ1_prev)/T is clipped into the intersection of the three intervals (or, when they do not meet, the θ̇1
with the least overspeed is taken). Near the workspace edges the network's hip angle can sit where the cylinders
would have to race, or leave the feasible band so that the clamp jumps; this turns both into motions the rig can
make. Only the stroke clamp may move θ1 further (the feasible band itself moved): stroke limits come first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from hil.eiknn.network import Eiknn, network_inputs, predict_kernel
from hil.eiknn.policy import Mlp, PolicyNet
from hil.leg.band_map import BandMap, band_at_kernel, band_map
from hil.leg.drive import drive_kernel
from hil.leg.feasibility import (
    band_edge_kernel,
    feasibility_args,
    hip_pose_kernel,
    nearest_feasible_hip_kernel,
    pose_within_limits_kernel,
)
from hil.leg.kinematics import jacobian_kernel
from hil.leg.params import LEG, Leg

Array = NDArray[np.float64]
Mode = Literal["exact", "network"]
MODES: tuple[Mode, ...] = ("exact", "network")

_predict = numba.njit(cache=True)(predict_kernel)
_drive = numba.njit(cache=True)(drive_kernel)
_jacobian = numba.njit(cache=True)(jacobian_kernel)


RATE_MARGIN = 0.8  # of the HDU speed limit that exact closure keeps to
POLICY_SUBSTEP = 0.01  # s: the longest step over which the policy network's hip acceleration is integrated
_EDGE_TOL = 1e-10  # rad: the band clamp's bisection stops here (the stroke is then met within 1e-11 m)
_EDGE_STEPS = 64  # halvings at most: 2π reaches _EDGE_TOL in 36
_SINGULAR = 1e-6  # m²: |det[J2 J3]| = l2 l3 |sin θ3| below this (θ3 ≈ 0.01°) the knee/ankle rates are not defined


@numba.njit(cache=True)
def _overspeed(a, b, r, v_lim):
    worst = 0.0
    for i in range(3):
        worst = max(worst, abs(a[i] + b[i] * r) - v_lim)
    return worst


@numba.njit(cache=True)
def piston_rate_terms(prev, foot_velocity, limits):
    """(a, b, defined): at the pose ``prev`` with the foot moving at ``foot_velocity``, the piston speeds are
    ṡ_i = a_i + b_i·θ̇1 (the hip rate is the leg's one free rate); not defined where the knee and ankle lose rank."""
    l1, l2, l3, a_, b_, kappa, sigma = limits[0], limits[1], limits[2], limits[3], limits[4], limits[5], limits[6]
    s1, s2, s3, c1, c2, c3 = _jacobian(prev[0], prev[1], prev[2], l1, l2, l3)
    det = s3 * c2 - s2 * c3  # det [J2 J3] with J2 = (−s2, c2), J3 = (−s3, c3)
    if abs(det) < _SINGULAR:
        return np.zeros(3), np.zeros(3), False
    _, arm, _ = _drive(prev, a_, b_, kappa, sigma)
    xd, yd = foot_velocity[0], foot_velocity[1]
    # [θ̇2 θ̇3] = [J2 J3]⁻¹ (Ẋ − J1 θ̇1), J1 = (−s1, c1): a constant part and a part per unit θ̇1
    q2_0, q3_0 = (c3 * xd + s3 * yd) / det, (-c2 * xd - s2 * yd) / det
    q2_1, q3_1 = (c3 * s1 - s3 * c1) / det, (-c2 * s1 + s2 * c1) / det
    a = np.array([0.0, arm[1] * q2_0, arm[2] * q3_0])
    b = np.array([arm[0], arm[1] * q2_1, arm[2] * q3_1])
    return a, b, True


@numba.njit(cache=True)
def _hip_rate(prev, foot_velocity, wanted_rate, limits, v_lim):
    """θ̇1 nearest ``wanted_rate`` that keeps every |ṡ_i| ≤ v_lim at the previous pose (module docstring)."""
    a, b, defined = piston_rate_terms(prev, foot_velocity, limits)
    if not defined:
        return wanted_rate
    lo, hi = -np.inf, np.inf
    for i in range(3):
        if abs(b[i]) > 1e-12:
            r1, r2 = (-v_lim - a[i]) / b[i], (v_lim - a[i]) / b[i]
            lo, hi = max(lo, min(r1, r2)), min(hi, max(r1, r2))
    if lo <= hi:
        return min(max(wanted_rate, lo), hi)
    # no θ̇1 keeps all three: the least overspeed (a convex function of θ̇1) by golden-section search
    left, right = min(lo, hi), max(lo, hi)
    for _ in range(60):
        m1, m2 = left + 0.382 * (right - left), left + 0.618 * (right - left)
        if _overspeed(a, b, m1, v_lim) <= _overspeed(a, b, m2, v_lim):
            right = m2
        else:
            left = m1
    return 0.5 * (left + right)


@numba.njit(cache=True)
def into_band_kernel(x, y, wanted, anchor, limits):
    """The band clamp: ``wanted`` if the pose there is within the limits; else, when the previous hip angle
    ``anchor`` is (at this foot position), the band's edge between the two, by bisection: the hip cannot cross an
    infeasible stretch of θ1 within one step, and it takes log2(|wanted − anchor|/_EDGE_TOL) pose checks (~1 µs each)
    where the walk over the grid and its fixed 45 halvings took up to ~100; else (a first step, or the band moved off
    the previous angle) the nearest feasible angle, on the coarse grid and then a fine one (workspace edge)."""
    if np.isfinite(wanted) and hip_pose_kernel(x, y, wanted, *limits)[1]:
        return wanted
    if np.isfinite(wanted) and np.isfinite(anchor) and hip_pose_kernel(x, y, anchor, *limits)[1]:
        return band_edge_kernel(x, y, anchor, wanted, _EDGE_STEPS, _EDGE_TOL, *limits)
    th1 = nearest_feasible_hip_kernel(x, y, wanted, 2048, *limits)
    if not np.isfinite(th1):
        th1 = nearest_feasible_hip_kernel(x, y, wanted, 32768, *limits)
    return th1


@numba.njit(cache=True)
def _online_step(xin, weights, exact, limits, prev, period, v_lim):
    W1, b1, W2, b2, in_lo, in_hi, out_lo, out_hi = weights
    theta = _predict(xin, W1, b1, W2, b2, in_lo, in_hi, out_lo, out_hi)
    if not exact:
        return theta, pose_within_limits_kernel(theta, *limits[3:]), False
    wanted = theta[0]
    if period > 0.0 and np.all(np.isfinite(prev)):
        foot_velocity = np.array([(xin[2] - xin[0]) / period, (xin[3] - xin[1]) / period])
        wanted = prev[0] + period * _hip_rate(prev, foot_velocity, (wanted - prev[0]) / period, limits, v_lim)
    th1 = into_band_kernel(xin[2], xin[3], wanted, prev[0], limits)
    if not np.isfinite(th1):
        return theta, False, False
    fixed, ok = hip_pose_kernel(xin[2], xin[3], th1, *limits)
    return fixed, ok, th1 != theta[0]


@numba.njit(cache=True)
def _mlp2(x, flat, h1, h2):
    """The two-hidden-layer MLP from one flat array (_mlp_args: one array to pass, not ten, is most of the call)."""
    n = x.shape[0]
    i = 0
    W1 = flat[i : i + h1 * n].reshape(h1, n)
    i += h1 * n
    b1 = flat[i : i + h1]
    i += h1
    W2 = flat[i : i + h2 * h1].reshape(h2, h1)
    i += h2 * h1
    b2 = flat[i : i + h2]
    i += h2
    w3 = flat[i : i + h2]
    i += h2
    b3 = flat[i]
    in_lo, in_hi = flat[i + 1 : i + 1 + n], flat[i + 1 + n : i + 1 + 2 * n]
    out_lo, out_hi = flat[i + 1 + 2 * n], flat[i + 2 + 2 * n]
    a = np.tanh(W1 @ (2.0 * (x - in_lo) / (in_hi - in_lo) - 1.0) + b1)
    a = np.tanh(W2 @ a + b2)
    y = np.dot(w3, a) + b3
    return out_lo + 0.5 * (y + 1.0) * (out_hi - out_lo)


@numba.njit(cache=True)
def _policy_step(xin, preview, has_preview, offsets, rate_prev, policy, start, hidden, band, exact, limits, prev,
                 period, v_lim, start_theta1, trim):  # fmt: skip
    """The policy network's step (hil.eiknn.policy): its features from (X_{k−1}, X_k), the preview (m, 2) or its
    extrapolation and the posture; θ1 when there is no previous pose: ``start_theta1`` (a start chosen for the path,
    hil.eiknn.start_search) or, when NaN, the start network's; else θ1_prev + T·(θ̇1 + T·(θ̈1 + trim)), ``trim`` a
    correction chosen for the path (hil.eiknn.trim_search, 0 when none); then as _online_step:
    speed projection, band clamp, IK case 1 (exact), or IK alone."""
    x, y = xin[2], xin[3]
    m = offsets.shape[0]
    band_lo, band_hi, band_grid, use_band = band
    feat = np.empty(6 + 2 * m + (2 + 2 * m if use_band else 0))
    start_feat = np.empty(2 + 2 * m)
    feat[0], feat[1], feat[2], feat[3] = prev[0], rate_prev, x, y
    feat[4], feat[5] = (x - xin[0]) / period, (y - xin[1]) / period
    start_feat[0], start_feat[1] = x, y
    for i in range(m):
        if has_preview:
            dx, dy = preview[i, 0] - x, preview[i, 1] - y
        else:  # posture-only form: the target extrapolated at its current velocity
            dx, dy = offsets[i] * feat[4], offsets[i] * feat[5]
        feat[6 + 2 * i], feat[7 + 2 * i] = dx, dy
        start_feat[2 + 2 * i], start_feat[3 + 2 * i] = dx, dy
    if use_band:  # hil.eiknn.policy.band_distances, point by point
        for p in range(m + 1):
            px, py = (x, y) if p == 0 else (x + feat[4 + 2 * p], y + feat[5 + 2 * p])
            lo, hi = band_at_kernel(band_lo, band_hi, band_grid[0], band_grid[1], band_grid[2], px, py)
            d_lo, d_hi = prev[0] - lo, hi - prev[0]
            feat[6 + 2 * m + 2 * p] = d_lo if np.isfinite(d_lo) else 0.0
            feat[7 + 2 * m + 2 * p] = d_hi if np.isfinite(d_hi) else 0.0
    if np.all(np.isfinite(prev)):
        rate = rate_prev + period * (_mlp2(feat, policy, hidden[0], hidden[1]) + trim)
        if exact:
            rate = _hip_rate(prev, feat[4:6], rate, limits, v_lim)
        wanted = prev[0] + period * rate
    elif np.isfinite(start_theta1):
        wanted = start_theta1
    else:
        wanted = _mlp2(start_feat, start, hidden[2], hidden[3])
    if not exact:
        theta, ok = hip_pose_kernel(x, y, wanted, *limits)
        return theta, ok, False
    th1 = into_band_kernel(x, y, wanted, prev[0], limits)
    if not np.isfinite(th1):
        return np.array([wanted, np.nan, np.nan]), False, False
    fixed, ok = hip_pose_kernel(x, y, th1, *limits)
    return fixed, ok, th1 != wanted


@numba.njit(cache=True)
def _policy_advance(x_prev, y_prev, x, y, preview, has_preview, offsets, state, policy, start, hidden, band, exact,
                    limits, period, v_lim, substep, start_theta1, trim):  # fmt: skip
    """One control period of the policy network, in place on ``state`` = [θ1, θ2, θ3, θ̇1] (NaN pose: no posture
    yet). The network's acceleration is integrated at most ``substep`` at a time (EiknnSolver._policy_step says why),
    the target interpolated linearly between the two samples and the preview held. (θ, ok, clamped in any substep)."""
    started = np.isfinite(state[0]) and np.isfinite(state[1]) and np.isfinite(state[2])
    n = max(1, math.ceil(period / substep - 1e-9)) if started else 1
    T = period / n
    xin = np.empty(4)
    theta = state[:3].copy()
    ok, clamped_any = False, False
    for i in range(1, n + 1):
        f0, f1 = (i - 1) / n, i / n
        xin[0], xin[1] = x_prev + f0 * (x - x_prev), y_prev + f0 * (y - y_prev)
        xin[2], xin[3] = x_prev + f1 * (x - x_prev), y_prev + f1 * (y - y_prev)
        theta, ok, clamped = _policy_step(xin, preview, has_preview, offsets, state[3], policy, start, hidden, band,
                                          exact, limits, state[:3].copy(), T, v_lim, start_theta1,
                                          trim)  # fmt: skip
        clamped_any = clamped_any or clamped
        # network mode goes on from its own hip angle outside the limits too (it is scored, not corrected)
        if ok or (not exact and np.isfinite(theta[0]) and np.isfinite(theta[1]) and np.isfinite(theta[2])):
            state[3] = (theta[0] - state[0]) / T if np.isfinite(state[0]) else 0.0  # the rate as realised
            state[:3] = theta
        else:
            state[:3] = np.nan
            state[3] = 0.0
            break
    return theta, ok, clamped_any


@numba.njit(cache=True, nogil=True)  # a loaded path's start search runs beside the cycle: let it have the lock
def _policy_rollout(inputs, previews, has_preview, offsets, state, policy, start, hidden, band, exact, limits, period,
                    v_lim, substep, start_theta1, stop_at_fault, theta, ok, clamped, trim):  # fmt: skip
    """_policy_advance over a sequence, in order (EiknnSolver.solve for a policy network: a rollout without a
    Python call per sample). inputs (n, 4) = (x_prev, y_prev, x, y); previews (n, m, 2); outputs in place.
    ``stop_at_fault``: the samples after the first without a pose within the limits are NaN, not solved."""
    n = inputs.shape[0]
    for k in range(n):
        th, ok[k], clamped[k] = _policy_advance(inputs[k, 0], inputs[k, 1], inputs[k, 2], inputs[k, 3], previews[k],
                                                has_preview, offsets, state, policy, start, hidden, band, exact,
                                                limits, period, v_lim, substep, start_theta1,
                                                trim[k])  # fmt: skip
        theta[k] = th
        if stop_at_fault and not ok[k]:
            theta[k + 1:] = np.nan
            ok[k + 1:] = False
            clamped[k + 1:] = False
            break


def _band_args(band: BandMap | None) -> tuple[Array, Array, Array, bool]:
    """What _policy_step reads of a band map: lo, hi, (x0, y0, step) and whether the network sees it (None: an
    unused placeholder of the same types, so that one compiled step serves both kinds of policy network)."""
    if band is None:
        empty = np.full((2, 2), np.nan)
        return empty, empty, np.array([0.0, 0.0, 1.0]), False
    return band.lo, band.hi, np.array([band.x0, band.y0, band.step]), True


def _mlp_args(net: Mlp) -> NDArray[np.float64]:
    """The flat layout _mlp2 reads: W1, b1, W2, b2, w3, b3, in_lo, in_hi, out_lo, out_hi."""
    if len(net.weights) != 3:
        raise ValueError(f"the compiled policy step takes two hidden layers, this network has {len(net.hidden)}")
    parts = [a.reshape(-1) for pair in zip(net.weights, net.biases, strict=True) for a in pair]
    return np.ascontiguousarray(np.concatenate([*parts, net.in_lo, net.in_hi, [net.out_lo, net.out_hi]]))


@dataclass(frozen=True)
class Solution:
    theta: Array  # (..., 3) rad
    within_limits: NDArray[np.bool_]  # (...,)
    clamped: NDArray[np.bool_]  # (...,) exact mode: the network's θ1 had to be moved into the feasible band


class EiknnSolver:
    """Joint angles from two consecutive desired foot positions.

    ``period`` (s) is the time between consecutive calls of :meth:`step` (the control period); with it, exact
    closure keeps the HDU speeds within their limit (module docstring). Without it every call stands alone.
    """

    def __init__(self, net: Eiknn | PolicyNet, mode: Mode = "exact", leg: Leg = LEG,
                 period: float | None = None) -> None:  # fmt: skip
        if mode not in MODES:
            raise ValueError(f"EIKNN mode {mode!r}: expected one of {', '.join(MODES)}")
        if period is not None and not period > 0:
            raise ValueError(f"EIKNN period {period!r}: must be a positive number of seconds")
        self.net, self.mode, self.leg, self.period = net, mode, leg, period
        self._limits = feasibility_args(0.0, leg)
        self._period = 0.0 if period is None else float(period)
        self._v_lim = RATE_MARGIN * leg.limits.v_max
        self._prev = np.full(3, np.nan)
        self.preview_active = False  # the last step had the path ahead (policy network; False: posture-only form)
        if isinstance(net, PolicyNet):
            if period is None:
                raise ValueError("the policy network answers a hip rate: the solver needs the control period")
            self.offsets: tuple[float, ...] = tuple(net.offsets)
            self._policy, self._start = _mlp_args(net.policy), _mlp_args(net.start)
            self._hidden = np.array([*net.policy.hidden, *net.start.hidden], dtype=np.int64)
            self._o = np.asarray(self.offsets, dtype=float)
            self._no_preview = np.zeros((len(self.offsets), 2))
            self._state = np.array([np.nan, np.nan, np.nan, 0.0])  # the posture it integrates: θ (3,), θ̇1
            self._start_theta1 = math.nan  # the next start's θ1 (NaN: the start network's), see reset
            self._band = _band_args(band_map(leg) if net.band else None)
        else:
            self.offsets = ()
            self._weights = tuple(np.ascontiguousarray(getattr(net, k)) for k in
                                  ("W1", "b1", "W2", "b2", "in_lo", "in_hi", "out_lo", "out_hi"))  # fmt: skip
        self._xin = np.zeros(4)

    @property
    def is_policy(self) -> bool:
        return isinstance(self.net, PolicyNet)

    def reset(self, start_theta1: float | None = None) -> None:
        """Forget the previous pose (the next step is not rate-limited; a policy network starts afresh, at hip angle
        ``start_theta1`` when given: a start chosen for the path, :mod:`hil.eiknn.start_search`; None: the start
        network's; the paper's network has no free start and ignores it)."""
        self._prev = np.full(3, np.nan)
        if self.is_policy:
            self._state[:3], self._state[3] = np.nan, 0.0
            self._start_theta1 = math.nan if start_theta1 is None else float(start_theta1)

    def solve(self, X_prev: ArrayLike, X: ArrayLike, preview: ArrayLike | None = None,
              start_theta1: float | None = None, stop_at_fault: bool = False, trim: ArrayLike | None = None,
              state: ArrayLike | None = None) -> Solution:  # fmt: skip
        """Over a sequence of (..., 2) foot positions, in order, through the same compiled step as the control loop
        (rate-limited when the solver has a period: the samples are then ``period`` apart). ``preview``
        (..., m, 2): the desired foot at each sample's offsets (policy network; None: posture-only form);
        ``start_theta1``: as :meth:`reset`; ``stop_at_fault``: a policy network's samples after the first without a
        pose within the limits are left unsolved (NaN; a search that only wants to know whether a rollout holds:
        past the workspace's edge each step is a scan of the band). A policy network's ``trim`` (..., rad/s²): added
        to its hip acceleration at each sample (hil.eiknn.trim_search; None: none); ``state``: [θ1, θ2, θ3, θ̇1]
        before the first sample, to go on from a sample of an earlier rollout (None: a fresh start)."""
        inputs = network_inputs(X_prev, X)
        flat = inputs.reshape(-1, 4)
        shape = inputs.shape[:-1]
        ahead = None if preview is None else np.asarray(preview, dtype=float).reshape(len(flat), -1, 2)
        theta = np.empty((len(flat), 3))
        ok = np.empty(len(flat), dtype=bool)
        clamped = np.empty(len(flat), dtype=bool)
        self.reset(start_theta1)
        if state is not None:
            if not self.is_policy:
                raise ValueError("state: only a policy network integrates a posture to go on from")
            self._state[:] = np.asarray(state, dtype=float).reshape(4)
        if self.is_policy:  # the same compiled step, looped in one compiled call
            self.preview_active = ahead is not None
            previews = np.zeros((len(flat), *self._no_preview.shape)) if ahead is None else ahead
            if previews.shape[1:] != self._no_preview.shape:
                raise ValueError(f"preview: expected (..., {len(self.offsets)}, 2) positions at {self.offsets} s, "
                                 f"got shape {previews.shape}")  # fmt: skip
            _policy_rollout(np.ascontiguousarray(flat, dtype=float), np.ascontiguousarray(previews, dtype=float),
                            self.preview_active, self._o, self._state, self._policy, self._start, self._hidden,
                            self._band, self.mode == "exact", self._limits, self._period, self._v_lim,
                            POLICY_SUBSTEP, self._start_theta1, stop_at_fault, theta, ok, clamped,
                            # a writable copy: a read-only array is another type to numba (another compile)
                            np.zeros(len(flat)) if trim is None else
                            np.array(np.broadcast_to(trim, shape), dtype=float).reshape(-1))  # fmt: skip
        else:
            for n, row in enumerate(flat):
                th, ok[n], clamped[n] = self.step(*row, None if ahead is None else ahead[n])
                theta[n] = th
        self.reset()
        return Solution(theta.reshape(*shape, 3), ok.reshape(shape), clamped.reshape(shape))

    def step(self, x_prev: float, y_prev: float, x: float, y: float, preview: Array | None = None,
             trim: float = 0.0) -> tuple[Array, bool, bool]:  # fmt: skip
        """One control-cycle solve: (θ, within limits, clamped). Compiled: a few µs, clamping included.

        ``preview`` (m, 2): the desired foot at the policy network's offsets ahead of (x, y) (``offsets``), or None
        (posture-only form, ``preview_active`` False); ``trim`` (rad/s²): added to the policy network's hip
        acceleration (hil.eiknn.trim_search); the paper's network ignores both."""
        if self.is_policy:
            return self._policy_step(x_prev, y_prev, x, y, preview, trim)
        xin = self._xin
        xin[0], xin[1], xin[2], xin[3] = x_prev, y_prev, x, y
        theta, ok, clamped = _online_step(xin, self._weights, self.mode == "exact", self._limits, self._prev,
                                          self._period, self._v_lim)  # fmt: skip
        self._prev = theta if ok else np.full(3, np.nan)
        return theta, ok, clamped

    def _policy_step(self, x_prev: float, y_prev: float, x: float, y: float, preview: Array | None,
                     trim: float) -> tuple[Array, bool, bool]:  # fmt: skip
        self.preview_active = preview is not None
        if preview is None:
            ahead = self._no_preview
        else:
            ahead = preview if type(preview) is np.ndarray and preview.dtype == np.float64 else \
                np.asarray(preview, float)
            if ahead.shape != self._no_preview.shape:
                raise ValueError(f"preview: expected {self._no_preview.shape} positions at {self.offsets} s, got "
                                 f"shape {ahead.shape}")  # fmt: skip
        # The network's acceleration is integrated at most POLICY_SUBSTEP at a time: at the paper's 5 Hz a single
        # 200 ms step of θ̈1 made the hip lurch between samples (12 % of travel in y against 1.3 %).
        return _policy_advance(x_prev, y_prev, x, y, ahead, self.preview_active, self._o, self._state, self._policy,
                               self._start, self._hidden, self._band, self.mode == "exact", self._limits,
                               self._period, self._v_lim, POLICY_SUBSTEP, self._start_theta1, trim)  # fmt: skip
