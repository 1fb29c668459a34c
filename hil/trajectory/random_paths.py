"""Random piecewise-straight foot trajectories through points drawn uniformly in the reachable workspace (the paper's
Figure-14 kind, docs/model.md §3.6): the training paths of the DP labels and the held-out test paths.

Each segment is a straight line with rest-to-rest quintic timing (the foot stops at every via point, so corners need
no infinite acceleration). Its duration is the shortest that keeps a reference redundancy resolution within the HDU
speed and acceleration limits times ``limit_margin``: θ1 runs smoothly through the middle of the feasible hip band
(a cubic in the path fraction, equal to the band midpoint at both via points), knee and ankle by IK case 1. At unit
duration the peak HDU speed v₁ and acceleration a₁ scale as 1/D and 1/D², so D = max(v₁/v_lim, √(a₁/a_lim)) exactly.
A candidate point whose segment leaves the region where the band (with the stroke margin) exists, or where the
reference leaves the band, is discarded and the next candidate drawn.

Seeds: training sets and held-out sets come from disjoint seeds (:data:`HELDOUT_SEEDS` may never make a training set
and a held-out set must use one of them), so no held-out path is ever a training path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.leg import kinematics
from hil.leg.drive import hdu_length
from hil.leg.params import LEG, Leg
from hil.trajectory.foot import Array, FootTrajectory, Source
from hil.trajectory.joint import JointTrajectory, feasibility
from hil.trajectory.quintic import quintic_path, quintic_scaling, segment_times
from hil.trajectory.reference import REFERENCE_MARGIN, hip_band_midpoint

HELDOUT_SEEDS = frozenset({403, 404, 405})  # reserved for test paths; never used to make training data
LIMIT_MARGIN = 0.8  # the reference may use 80 % of v_max and a_max
MIN_DURATION = 0.25  # s, shortest segment
MAX_DURATION = 20.0  # s, a segment that needs longer (near a singular pose) is discarded
_N_BAND = 41  # band checks along a segment
_N_TAU = 801  # timing grid per segment
# hip grid of the band scans: edges are bisected anyway; only bands narrower than 0.2° can be missed, which merely
# discards a candidate point
_BAND_RESOLUTION = 256


def _segment_hips(sigma: Array, theta_a: float, theta_b: float, coef: Array) -> Array:
    """θ1 along a segment: linear between the via values plus σ(1 − σ)(c0 + c1 σ)."""
    return theta_a + (theta_b - theta_a) * sigma + sigma * (1.0 - sigma) * (coef[0] + coef[1] * sigma)


def _segment_joints(a: Array, b: Array, theta_a: float, theta_b: float, coef: Array, tau: Array, leg: Leg) -> Array:
    sigma = quintic_scaling(tau)[0]
    X = a + sigma[:, None] * (b - a)
    return kinematics.ik_hip(X, _segment_hips(sigma, theta_a, theta_b, coef), leg=leg)


@dataclass(frozen=True, eq=False)
class ViaPlan:
    """Via points (M, 2), the reference θ1 at each (M,), per-segment hip coefficients (M−1, 2) and durations."""

    points: Array
    hips: Array
    coefficients: Array
    durations: Array

    def foot(self, name: str, source: Source = "random", dt: float = 1e-3) -> FootTrajectory:
        return quintic_path(self.points, list(self.durations), dt, name, source)

    def reference(self, dt: float = 1e-3, leg: Leg = LEG) -> JointTrajectory:
        """The reference resolution the durations were chosen for, on the trajectory's node grid."""
        t, owner = segment_times(list(self.durations), dt)
        starts = np.concatenate(([0.0], np.cumsum(self.durations)[:-1]))
        theta = np.empty((len(t), 3))
        for k in range(len(self.durations)):
            mask = owner == k
            tau = (t[mask] - starts[k]) / self.durations[k]
            theta[mask] = _segment_joints(
                self.points[k], self.points[k + 1], self.hips[k], self.hips[k + 1], self.coefficients[k], tau, leg
            )
        ok, reason = feasibility(t, theta, None, leg)
        return JointTrajectory(t, theta, "via-reference", feasible=ok, reason=reason, leg=leg)


def _plan_segment(
    a: Array, b: Array, theta_a: float, margin: float, limit_margin: float, leg: Leg
) -> tuple[float, Array, float] | None:
    """(θ1 at b, hip coefficients, duration) for the segment a → b, or None when it cannot be used."""
    sigma = np.linspace(0.0, 1.0, _N_BAND)
    X = a + sigma[:, None] * (b - a)
    lo, hi = kinematics.hip_band(X, margin, _BAND_RESOLUTION, leg=leg)
    if not np.all(np.isfinite(lo)):
        return None
    theta_b = 0.5 * (lo[-1] + hi[-1])
    # least-squares bump towards the band midpoint, zero at both ends
    linear = theta_a + (theta_b - theta_a) * sigma
    basis = np.stack([sigma * (1 - sigma), sigma**2 * (1 - sigma)], axis=1)
    coef = np.linalg.lstsq(basis, 0.5 * (lo + hi) - linear, rcond=None)[0]
    hips = _segment_hips(sigma, theta_a, theta_b, coef)
    if np.any(hips < lo - 1e-9) or np.any(hips > hi + 1e-9):
        return None
    tau = np.linspace(0.0, 1.0, _N_TAU)
    theta = _segment_joints(a, b, theta_a, theta_b, coef, tau, leg)
    if not np.all(kinematics.within_limits(theta, leg=leg)):
        return None
    s = hdu_length(theta, leg)
    v1 = np.max(np.abs(np.gradient(s, tau, axis=0, edge_order=2)))
    a1 = np.max(np.abs(np.gradient(np.gradient(s, tau, axis=0, edge_order=2), tau, axis=0, edge_order=2)))
    duration = max(
        MIN_DURATION, v1 / (limit_margin * leg.limits.v_max), float(np.sqrt(a1 / (limit_margin * leg.limits.a_max)))
    )
    if duration > MAX_DURATION:
        return None
    return float(theta_b), coef, float(duration)


def random_via_plan(
    rng: np.random.Generator,
    n_points: int,
    max_segment: float | None = None,
    margin: float = REFERENCE_MARGIN,
    limit_margin: float = LIMIT_MARGIN,
    leg: Leg = LEG,
) -> ViaPlan:
    """``n_points`` via points drawn uniformly in the workspace, each reachable from the last by a usable segment.

    ``max_segment`` (m) optionally bounds a segment's length (None: any length, as in the paper's figure).
    """
    if n_points < 2:
        raise ValueError(f"a random path needs n_points ≥ 2, got {n_points}")
    pool = np.empty((0, 2))
    points: list[Array] = []
    hips: list[float] = []
    coefs: list[Array] = []
    durations: list[float] = []
    draws = 0
    while len(points) < n_points:
        if len(pool) == 0:
            pool = kinematics.sample_workspace(4 * n_points + 16, rng, leg)[0]
        cand, pool = pool[0], pool[1:]
        draws += 1
        if draws > 200 * n_points:
            raise RuntimeError(f"random path: only {len(points)} of {n_points} via points after {draws} draws")
        if not points:
            mid = float(hip_band_midpoint(cand, margin, _BAND_RESOLUTION, leg))
            if np.isfinite(mid):
                points.append(cand)
                hips.append(mid)
            continue
        if max_segment is not None and np.linalg.norm(cand - points[-1]) > max_segment:
            continue
        plan = _plan_segment(points[-1], cand, hips[-1], margin, limit_margin, leg)
        if plan is None:
            continue
        points.append(cand)
        hips.append(plan[0])
        coefs.append(plan[1])
        durations.append(plan[2])
    return ViaPlan(np.array(points), np.array(hips), np.array(coefs), np.array(durations))


def random_piecewise(
    rng: np.random.Generator,
    n_points: int = 8,
    dt: float = 1e-3,
    name: str = "random",
    source: Source = "random",
    max_segment: float | None = None,
    leg: Leg = LEG,
) -> FootTrajectory:
    """A random piecewise-straight foot trajectory through ``n_points`` via points (deterministic for a given rng)."""
    return random_via_plan(rng, n_points, max_segment, leg=leg).foot(name, source, dt)


def random_set(
    seed: int,
    count: int,
    n_points: int = 8,
    heldout: bool = False,
    dt: float = 1e-3,
    max_segment: float | None = None,
    leg: Leg = LEG,
) -> list[FootTrajectory]:
    """``count`` random trajectories from ``seed``: a training set, or a held-out set (``heldout=True``).

    Trajectory i uses the i-th child of ``SeedSequence(seed)``, so a larger count extends a set without changing
    its first members. Held-out sets must use a seed of :data:`HELDOUT_SEEDS`, training sets must not.
    """
    if heldout and seed not in HELDOUT_SEEDS:
        raise ValueError(f"held-out seed {seed} is not reserved; use one of {sorted(HELDOUT_SEEDS)}")
    if not heldout and seed in HELDOUT_SEEDS:
        raise ValueError(f"seed {seed} is reserved for held-out paths; pick another seed for training data")
    source: Source = "heldout" if heldout else "random"
    children = np.random.SeedSequence(seed).spawn(count)
    return [
        random_piecewise(np.random.default_rng(child), n_points, dt, f"{source}-{seed}-{i}", source, max_segment, leg)
        for i, child in enumerate(children)
    ]
