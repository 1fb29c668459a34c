"""A correction to the policy network's hip acceleration along a known path, chosen from the network's own rollouts.

The policy network imitates the DP's policy with an error that integrates: a bias of a fraction of a rad/s² over a
second leaves the hip a few degrees off the DP's posture, and on a path whose feasible band narrows ahead
(heldout-403-1) it arrives at the band's edge, where the band clamp then drives the hip at many times the DP's
power (docs/offline.md, "Where heldout-403-1's gap accrues"). Where the service knows the whole path (the same paths
as the start search, hil.eiknn.start_search), it corrects that by rollout policy improvement (the network's own
rollouts scored, a change kept where it lowers the cost): the path is cut into segments of SEGMENT_S, and segment
by segment the network is rolled out with a change of its trim on that segment (±STEPS rad/s², added to its
acceleration), the trims chosen so far on the others; candidates are ranked over the segment and HORIZON_S after
it, and the best is kept where the whole rollout then spends less model-P energy (rollouts within the HDU speed and
acceleration limits first, as in the start search) and the cycle can follow it (_Setpoints). Passes over the
segments repeat until one changes nothing, MAX_PASSES at most. Each kept change lowers the whole rollout's energy, so
the trimmed rollout never spends more than the untrimmed one on the model.

This descent ends in a local optimum (a change on one segment at a time cannot leave it, larger steps included), and
which one depends on the ranking horizon and on the network: the band clamp makes the energy jump where a rollout
meets the band's edge. So where the first descent's rollout meets it (exact closure moves the hip off the trimmed
network's answer somewhere: the band clamp or the speed projection), it runs again from no trim with the next
horizon of HORIZONS, and the cheapest result is kept (on the model never dearer than either alone), all within one
budget of MAX_ROLLOUT_SAMPLES; where exact closure follows the trimmed network everywhere, one descent.

The network still answers every step; the trim is added to its answer, at the sample's time along the pass
(TrajectorySource.trim). A candidate's rollout goes on from the sample before its segment (the rollout before it is
the same for every candidate), at RANK_PERIOD like the start search.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hil.eiknn.policy import PolicyNet, path_preview
from hil.eiknn.solver import EiknnSolver
from hil.eiknn.start_search import RANK_PERIOD
from hil.energy.losses import trajectory_energy
from hil.leg.params import LEG, Leg
from hil.trajectory.foot import FootTrajectory
from hil.trajectory.joint import limit_violation, peak_rates_within, setpoints_within_rates

Array = NDArray[np.float64]
TRIMS = ("searched", "none")  # control.trim and hil evaluate's --trim: the search, or the network alone
SEGMENT_S = 0.25  # s of path per trim value at most
MIN_SEGMENTS = 20  # a shorter path gets shorter segments (a 2 s line: 0.1 s; 0.25 s left S2T3 above DLS)
STEPS = (0.5, 1.0, 2.0, 4.0)  # rad/s²: the changes tried on a segment's trim, each with both signs
MAX_PASSES = 6  # passes over the segments at most
# s after a segment over which its candidates are rolled out and ranked (None: to the path's end), one descent per
# horizon and the cheapest kept. 1 s alone: the same energies as to the end on the nominal default set but for
# heldout-403-1 (+2.7 % against +4.4 %), 3x faster on the 10 s heldout-403-0 (8.3 s against 24 s); 0.5 s lost up to
# 0.5 points. But the descent ends in a local optimum that moves with the network: on held-out rig 2201's leg
# (docs/identify.md) the networks trained on that leg ended at +12 % on heldout-403-1 with 1 s and at +2.5 to +5.5 %
# with the whole path, the shipped one +5.7 % against +1.9 %; neither horizon is the better on every network. 3 s
# gave there what the whole path gave, for all three, at a cost that grows with the path's length and not with its
# square (to the end, a 20 s path's search took 1.46 M samples instead of 160 k; 3 s 545 k, and hil ctl load still
# ran past its 30 s wait at load 11): so the descents after the first run only where its rollout has exact closure
# override the network (search_trim), as on that path they need not
HORIZONS: tuple[float | None, ...] = (1.0, 3.0)
WARM_UP = 10  # samples of a rollout scored before the segment it changes (_Ranking.score)
# The search's budget, in samples rolled out (at RANK_PERIOD; each costs ~7 µs on the 2-core build machine, scoring
# included), for all its descents together: on a long path each kept change rolls out the rest of it, so the cost
# grows faster than the path (one 1 s descent: 1-3 s for 2 s, 3.8 s for 10 s, 27 s for a 38 s random path). Past the
# budget the search stops before the next segment and keeps what it has kept (each kept change lowered the energy).
# heldout-403-0 (10 s): 575 k samples with the 1 s descent alone, 1.73 M with the 3 s one after it, under the
# budget; the 38 s path spends it in the first descent (4 passes, 20 s on a quiet machine, 8.6 % saved against 8.7 %
# without the budget), so `hil ctl load` answers within its 30 s wait on a quiet machine.
MAX_ROLLOUT_SAMPLES = 3_000_000


@dataclass(frozen=True)
class AccelTrim:
    """A piecewise-constant trim on the policy network's hip acceleration along one pass of a path."""

    segment_s: float  # s of path per value
    values: Array  # rad/s², one per segment (the last one runs to the pass's end)
    energy_J: float  # model P of the trimmed ranking rollout
    untrimmed_energy_J: float  # model P of the network's own ranking rollout from the same start
    within_rate_limits: bool  # the trimmed ranking rollout keeps the HDU speed and acceleration limits too
    rollouts: int
    passes: int
    seconds: float
    complete: bool = True  # False: stopped by MAX_ROLLOUT_SAMPLES before a pass kept nothing

    def at(self, t: Array) -> Array:
        """The trim (rad/s²) at times ``t`` along the pass."""
        return self.values[segment_index(t, self.segment_s, len(self.values))]

    @property
    def saving(self) -> float:
        """Fraction of the untrimmed rollout's energy the trim saves on the model."""
        return 1.0 - self.energy_J / self.untrimmed_energy_J

    def as_dict(self) -> dict[str, float | int | bool]:
        return {"trim_segments": len(self.values), "trim_nonzero": int(np.count_nonzero(self.values)),
                "trim_peak_rad_s2": float(np.max(np.abs(self.values))), "trim_saving": round(self.saving, 4),
                "trim_within_rate_limits": self.within_rate_limits, "trim_rollouts": self.rollouts,
                "trim_passes": self.passes, "trim_complete": self.complete,
                "trim_s": round(self.seconds, 3)}  # fmt: skip


def segment_index(t: Array, segment_s: float, n_segments: int) -> NDArray[np.int64]:
    """The segment of each time ``t`` along the pass (the last one runs to the pass's end)."""
    index = np.floor(np.asarray(t, dtype=float) / segment_s + 1e-9).astype(np.int64)
    return np.clip(index, 0, n_segments - 1)


class _Ranking:
    """Rollouts of one path at RANK_PERIOD from one start, scored as (outside the rate limits, model-P energy)."""

    def __init__(self, net: PolicyNet, path: FootTrajectory, start_theta1: float | None, leg: Leg) -> None:
        self.foot = foot = path.resample_dt(RANK_PERIOD)
        self.leg, self.start_theta1 = leg, start_theta1
        self.solver = EiknnSolver(net, "exact", leg, period=RANK_PERIOD)
        self.preview = path_preview(foot, foot.t, net.offsets)
        self.X_prev = np.concatenate([foot.X[:1], foot.X[:-1]])
        self.rollouts = self.samples = 0

    def roll(self, trim: Array, theta: Array | None = None, k0: int = 0, k_end: int | None = None) -> Array:
        """θ (k_end, 3) with ``trim`` per sample (k_end None: to the path's end): from the start, or from
        ``theta``'s sample k0 − 1 on (its earlier samples kept); NaN from the first sample without a pose within
        the limits."""
        self.rollouts += 1
        end = len(self.foot.t) if k_end is None else k_end
        self.samples += end - (0 if theta is None else k0)
        if theta is None or k0 == 0:
            return self.solver.solve(self.X_prev[:end], self.foot.X[:end], self.preview[:end], trim=trim[:end],
                                     start_theta1=self.start_theta1, stop_at_fault=True).theta  # fmt: skip
        # the state the rollout had after sample k0 − 1: its pose and realised hip rate (bit for bit, at one
        # substep per RANK_PERIOD)
        rate = (theta[k0 - 1, 0] - theta[k0 - 2, 0]) / RANK_PERIOD if k0 >= 2 else 0.0
        tail = self.solver.solve(self.X_prev[k0:end], self.foot.X[k0:end], self.preview[k0:end], stop_at_fault=True,
                                 trim=trim[k0:end], state=[*theta[k0 - 1], rate]).theta  # fmt: skip
        return np.concatenate([theta[:k0], tail])

    def score(self, theta: Array, k0: int = 0, before_ok: bool = True) -> tuple[bool, float]:
        """(outside a rate limit, model-P energy) of ``theta`` (its first len(theta) samples) from sample
        k0 − WARM_UP on: rollouts that differ only from k0 on rank as they would over the same samples of the whole
        path (the energy before is the same for all, but for the friction state at the window's start, which the
        warm-up lets settle). ``before_ok``: the rates before the window are within the limits
        (:meth:`rates_before`, the same for all)."""
        foot, leg = self.foot, self.leg
        w, end = self.window(k0), len(theta)
        t, window = foot.t[w:end], theta[w:]
        if not np.all(np.isfinite(window)) or limit_violation(t, window, foot.X[w:end], leg):
            return True, math.inf
        return not (before_ok and peak_rates_within(t, window, leg)), float(trajectory_energy(t, window, leg).E_P)

    def overridden(self, values: Array, segment: NDArray[np.int64]) -> bool:
        """Exact closure moves the hip off the trimmed network's answer somewhere (the band clamp or the speed
        projection) in the rollout with the per-segment trim ``values``."""
        foot = self.foot
        solution = self.solver.solve(self.X_prev, foot.X, self.preview, trim=values[segment],
                                     start_theta1=self.start_theta1, stop_at_fault=True)  # fmt: skip
        return bool(np.any(solution.clamped))

    @staticmethod
    def window(k0: int) -> int:
        return max(0, k0 - WARM_UP)

    def rates_before(self, theta: Array, k0: int) -> bool:
        """The HDU rates of ``theta`` before sample k0's scoring window are within the limits."""
        w = self.window(k0)
        return w == 0 or peak_rates_within(self.foot.t[: w + 2], theta[: w + 2], self.leg)


class _Setpoints:
    """Whether a trim keeps, at the cycle's own period, the rate limits that the untrimmed network keeps there: the
    HDU setpoint rates a path must keep to be followed (hil.trajectory.joint.setpoints_within_rates) and the peak
    HDU speeds and accelerations that ``hil evaluate`` scores. Rollouts at RANK_PERIOD can pass beside the band's
    edge where the cycle's finer steps touch it, and a clamp there bends θ1 within a step (heldout-403-2: 2.0 m/s²
    at 1 kHz where the ranking rollout read 0.35). Asked only of a trim about to be kept."""

    def __init__(self, net: PolicyNet, path: FootTrajectory, start_theta1: float | None, leg: Leg,
                 cycle_t: Array, segment_s: float, n_segments: int) -> None:  # fmt: skip
        # the cycle's own samples: a rollout on a grid 0.1 % apart can touch the band's edge where this one does not
        self.t = t = np.asarray(cycle_t, dtype=float)
        self.segment = segment_index(t, segment_s, n_segments)
        self.X = np.asarray(path.position(t), dtype=float)
        period = float(np.median(np.diff(t)))
        self.period, self.leg, self.start_theta1 = period, leg, start_theta1
        self.solver = EiknnSolver(net, "exact", leg, period=period)
        self.preview = path_preview(path, t, net.offsets)
        self.X_prev = np.concatenate([self.X[:1], self.X[:-1]])
        self.untrimmed = self._kept(None)

    @property
    def active(self) -> bool:
        """The untrimmed network keeps any of the two at the cycle's period (else there is nothing to lose)."""
        return any(self.untrimmed)

    def keeps(self, values: Array) -> bool:
        """The trim of these per-segment ``values`` keeps what the untrimmed network keeps."""
        return all(now or not before for now, before in zip(self._kept(values), self.untrimmed, strict=True))

    def _kept(self, values: Array | None) -> tuple[bool, bool]:
        solution = self.solver.solve(self.X_prev, self.X, self.preview, start_theta1=self.start_theta1,
                                     stop_at_fault=True, trim=None if values is None else values[self.segment])
        theta = solution.theta
        if not np.all(np.isfinite(theta)):
            return False, False
        return setpoints_within_rates(theta, self.period, self.leg), peak_rates_within(self.t, theta, self.leg)


def search_trim(net: PolicyNet, path: FootTrajectory, start_theta1: float | None = None, leg: Leg = LEG,
                cycle_t: Array | None = None, segment_s: float | None = None, steps: tuple[float, ...] = STEPS,
                max_passes: int = MAX_PASSES, horizons: tuple[float | None, ...] = HORIZONS,
                max_samples: int = MAX_ROLLOUT_SAMPLES) -> AccelTrim | None:  # fmt: skip
    """The trim of ``net``'s exact-closure rollouts along ``path`` (one pass of what the cycle follows) from hip
    angle ``start_theta1`` (None: the start network's guess), for a cycle that steps at times ``cycle_t`` along
    the path (None: not checked at the cycle's samples, see _Setpoints); ``segment_s`` None: SEGMENT_S, shorter on
    a path under MIN_SEGMENTS of it. A descent from no trim ranked over the first of ``horizons`` (HORIZONS), then,
    while exact closure overrides the best trimmed rollout so far somewhere, one per further horizon; the cheapest
    kept, all within one budget of ``max_samples``. None when the untrimmed rollout leaves the limits (the
    network alone then stands, and the path's own check says what is wrong)."""
    if not isinstance(net, PolicyNet):
        raise TypeError("the trim search is for a policy network (the paper's network answers no acceleration)")
    if not horizons:
        raise ValueError("the trim search needs at least one ranking horizon")
    started = time.perf_counter()
    ranking = _Ranking(net, path, start_theta1, leg)
    t = ranking.foot.t
    if segment_s is None:
        segment_s = min(SEGMENT_S, max(t[-1], RANK_PERIOD) / MIN_SEGMENTS)
    n_seg = max(1, math.ceil(t[-1] / segment_s - 1e-9))
    setpoints = None if cycle_t is None else _Setpoints(net, path, start_theta1, leg, cycle_t, segment_s, n_seg)
    segment = segment_index(t, segment_s, n_seg)
    theta = ranking.roll(np.zeros(n_seg)[segment])
    untrimmed = ranking.score(theta)
    if not math.isfinite(untrimmed[1]):
        return None
    descent = _Descent(ranking, setpoints, segment, steps, max_samples)
    kept: tuple[tuple[bool, float], Array, int] | None = None
    passes, complete = 0, True
    for n, horizon_s in enumerate(horizons):
        if n and not ranking.overridden(kept[1] if kept is not None else np.zeros(n_seg), segment):
            break  # exact closure follows the trimmed network everywhere: no band edge, no jump (module docstring)
        if ranking.samples >= max_samples:
            complete = False
            break
        horizon = None if horizon_s is None else max(1, round(horizon_s / RANK_PERIOD))
        best, values, n_passes, done = descent.run(theta, untrimmed, horizon, max_passes)
        passes += n_passes
        complete = complete and done
        if kept is None or best < kept[0]:
            kept = (best, values, n_passes)
    assert kept is not None
    best, values, _ = kept
    return AccelTrim(segment_s=segment_s, values=values, energy_J=best[1], untrimmed_energy_J=untrimmed[1],
                     within_rate_limits=not best[0], rollouts=ranking.rollouts, passes=passes,
                     seconds=time.perf_counter() - started, complete=complete)  # fmt: skip


class _Descent:
    """Coordinate descent over the segments' trims from no trim, candidates ranked over a horizon (search_trim)."""

    def __init__(self, ranking: _Ranking, setpoints: _Setpoints | None, segment: NDArray[np.int64],
                 steps: tuple[float, ...], max_samples: int) -> None:  # fmt: skip
        self.ranking, self.setpoints, self.segment = ranking, setpoints, segment
        self.steps, self.max_samples = steps, max_samples
        self.n_seg = int(segment[-1]) + 1
        self.first = np.searchsorted(segment, np.arange(self.n_seg))  # each segment's first sample

    def run(self, theta: Array, untrimmed: tuple[bool, float], horizon: int | None,
            max_passes: int) -> tuple[tuple[bool, float], Array, int, bool]:  # fmt: skip
        """(score, trim values, passes, complete) from the untrimmed rollout ``theta``; passes until one keeps
        nothing, ``max_passes`` at most, or until the budget is spent (complete False)."""
        ranking, setpoints, segment, n_seg, first = self.ranking, self.setpoints, self.segment, self.n_seg, self.first
        n = len(ranking.foot.t)
        values, best = np.zeros(n_seg), untrimmed
        passes, changed, complete = 0, True, True
        while changed and passes < max_passes and complete:
            passes += 1
            changed = False
            for i in range(n_seg):
                if ranking.samples >= self.max_samples:
                    complete = False
                    break
                k0 = int(first[i])
                k_end = n if horizon is None else min(n, int(first[i + 1]) + horizon if i + 1 < n_seg else n)
                before_ok = ranking.rates_before(theta, k0)
                current = ranking.score(theta[:k_end], k0, before_ok)
                better: list[tuple[tuple[bool, float], float]] = []
                for step in (s * sign for s in self.steps for sign in (1.0, -1.0)):
                    trial = values.copy()
                    trial[i] += step
                    scored = ranking.score(ranking.roll(trial[segment], theta, k0, k_end), k0, before_ok)
                    if scored < current:
                        better.append((scored, trial[i]))
                for _, value in sorted(better):
                    trial = values.copy()
                    trial[i] = value
                    # kept only where the whole rollout gains too (the horizon ranked it), and the cycle can follow it
                    whole = ranking.roll(trial[segment], theta, k0)
                    scored = ranking.score(whole)
                    if scored < best and (setpoints is None or not setpoints.active
                                          or setpoints.keeps(trial)):  # fmt: skip
                        theta, values, best = whole, trial, scored
                        changed = True
                        break
        return best, values, passes, complete
