"""The policy network's start posture chosen from its own rollouts, when the whole path is known.

The leg's start posture is free (any hip angle in the feasible band at the path's first point), and the start network
guesses it from the first point and the preview alone. Where the service knows the whole path (a Table-8 line, a file,
the gait, a random path; not a stream), it does better by asking the network itself: roll it out through exact
closure from a grid of start angles over the band, and from the start network's own guess, and start where the
rollout spends the least model-P energy within the limits (docs/offline.md, "The start, chosen from the network's own
rollouts"). Rollouts that also keep the HDU speed and acceleration limits come first (exact closure's band clamp
can bend θ1 within a step, and from some starts it does). The network still drives every step; only θ1_0 is chosen.
The start network's guess is one of the candidates, so on the model the choice never spends more than it, unless
the guess breaks a rate limit that a dearer start keeps.

The rollouts run at RANK_PERIOD, coarser than the 1 kHz cycle: the policy integrates its hip acceleration in steps of
at most 10 ms whatever the period (hil.eiknn.solver.POLICY_SUBSTEP), and at 5 ms the ranking picked the same start as
1 ms rollouts on every path of the default set (10 ms did not, on heldout-403-1).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from hil.eiknn.policy import PolicyNet, path_preview
from hil.eiknn.solver import EiknnSolver
from hil.energy.losses import trajectory_energy
from hil.leg.kinematics import hip_band
from hil.leg.params import DEG, LEG, Leg
from hil.trajectory.foot import FootTrajectory
from hil.trajectory.joint import limit_violation, peak_rates_within

STARTS = ("searched", "network")  # control.start and hil evaluate's --start: the search, or the start network's guess
RANK_PERIOD = 0.005  # s between the samples of a ranking rollout (module docstring)
START_GRID = 2.0 * DEG  # spacing of the candidate start angles over the band
BAND_INSET = 0.5 * DEG  # the first candidate this far inside the band's lower edge


@dataclass(frozen=True)
class StartChoice:
    """The start hip angle chosen for a path, and what the ranking saw."""

    theta1: float  # rad, the chosen θ1_0
    energy_J: float  # model P of its ranking rollout
    within_rate_limits: bool  # that rollout keeps the HDU speed and acceleration limits too (on its 5 ms samples)
    network_theta1: float  # rad, the start network's own guess (NaN: its rollout left the limits)
    network_energy_J: float | None  # model P of the guess's rollout (None: it left the limits)
    candidates: int  # rollouts run, the guess included
    seconds: float  # wall time of the search

    def as_dict(self) -> dict[str, float | int | bool | None]:
        return {"start_deg": round(math.degrees(self.theta1), 3),
                "network_start_deg": None if math.isnan(self.network_theta1)
                else round(math.degrees(self.network_theta1), 3),
                "start_within_rate_limits": self.within_rate_limits, "candidates": self.candidates,
                "search_s": round(self.seconds, 3)}  # fmt: skip


def _rollout(solver: EiknnSolver, foot: FootTrajectory, preview: np.ndarray, start: float | None,
             leg: Leg) -> tuple[float | None, bool, float]:  # fmt: skip
    """(model-P energy, or None where the rollout leaves a stroke; whether it also keeps the HDU speed and
    acceleration limits; the θ1_0 it started from)."""
    X = foot.X
    solution = solver.solve(np.concatenate([X[:1], X[:-1]]), X, preview, start_theta1=start, stop_at_fault=True)
    theta = solution.theta
    theta0 = float(theta[0, 0])
    if not (solution.within_limits.all() and np.all(np.isfinite(theta))) or limit_violation(foot.t, theta, X, leg):
        return None, False, theta0
    return float(trajectory_energy(foot.t, theta, leg).E_P), peak_rates_within(foot.t, theta, leg), theta0


def search_start(net: PolicyNet, path: FootTrajectory, leg: Leg = LEG, grid: float = START_GRID,
                 rank_period: float = RANK_PERIOD) -> StartChoice | None:  # fmt: skip
    """The cheapest start of ``net``'s exact-closure rollouts along ``path`` (one pass of what the cycle follows);
    None when no candidate stays within the limits (the start network's guess then stands)."""
    if not isinstance(net, PolicyNet):
        raise TypeError("the start search is for a policy network (the paper's network has no free start)")
    started = time.perf_counter()
    foot = path.resample_dt(rank_period)
    solver = EiknnSolver(net, "exact", leg, period=rank_period)
    preview = path_preview(foot, foot.t, net.offsets)
    own_energy, own_rates_ok, own_theta = _rollout(solver, foot, preview, None, leg)
    # a rollout within the speed and acceleration limits too before any that is not (the band clamp can bend θ1
    # within a step), then the least energy
    best = (not own_rates_ok, own_energy, own_theta) if own_energy is not None else (True, math.inf, math.nan)
    lo, hi = hip_band(foot.X[:1], leg=leg)
    candidates = np.arange(lo[0] + BAND_INSET, hi[0], grid) if np.isfinite(lo[0] + hi[0]) else np.empty(0)
    for theta1 in candidates.tolist():
        energy, rates_ok, _ = _rollout(solver, foot, preview, theta1, leg)
        if energy is not None and (not rates_ok, energy) < best[:2]:
            best = (not rates_ok, energy, theta1)
    if not math.isfinite(best[1]):
        return None
    return StartChoice(theta1=best[2], energy_J=best[1], within_rate_limits=not best[0],
                       network_theta1=own_theta if own_energy is not None else math.nan, network_energy_J=own_energy,
                       candidates=len(candidates) + 1, seconds=time.perf_counter() - started)  # fmt: skip
