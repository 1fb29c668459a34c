"""Labels from the DP's policy and DAgger: the recipe of the policy network (hil.eiknn.policy).

1. The lattice DP on every training path, its policy kept (hil.dp.policy): in a process pool on all cores by
   default, or on a dask.distributed cluster (hil.offline.cluster).
2. Round 0: label the states along each DP optimum and states scattered around it (θ1 and θ̇1 perturbed) with the
   DP's hip acceleration from that state; fit the network.
3. Rounds 1…n (DAgger): roll the network out through exact closure on every path, query the DP at the states it
   visits (at the node times), add those labels, refit from the last weights.

The start network learns each path's free-start θ1_0 from X_0 and the preview.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.dp.lattice import LatticeSettings
from hil.dp.policy import DpPolicy, solve_policy
from hil.eiknn.policy import PolicyNet, features, path_preview, preview_displacements, realised_rate, start_features
from hil.eiknn.policy_train import MlpSettings, fit_mlp
from hil.eiknn.solver import EiknnSolver
from hil.leg.band_map import BandMap, band_map
from hil.leg.params import LEG, Leg
from hil.offline.dataset import NODE_STEP, node_count
from hil.offline.evaluate import DP_STROKE_MARGIN

Array = NDArray[np.float64]


def preview_offsets(horizon: float, count: int = 4) -> tuple[float, ...]:
    """``count`` offsets doubling up to ``horizon`` s (0.5 s, 4: 62.5, 125, 250, 500 ms); () for none."""
    if horizon <= 0.0:
        return ()
    return tuple(horizon / 2.0 ** (count - 1 - i) for i in range(count))


@dataclass(frozen=True)
class DaggerSettings:
    offsets: tuple[float, ...] = preview_offsets(0.5)
    band: bool = False  # the policy sees the band's edges at X_k and the preview points (hil.leg.band_map)
    rounds: int = 3  # DAgger rounds after round 0
    perturbed: int = 3  # states scattered around the DP optimum per node in round 0
    perturb_theta: float = 0.1  # rad (σ)
    perturb_rate: float = 0.3  # rad/s (σ)
    rollout_dt: float = 2e-3  # s, the control period of the rollouts
    n_theta: int = 1024
    accel_margin: float = 0.1  # the shipped model's labels (the reference DP now keeps DP_ACCEL_MARGIN)
    stroke_margin: float = DP_STROKE_MARGIN
    policy: MlpSettings = field(default_factory=lambda: MlpSettings(hidden=(24, 24), steps=800))
    refit_steps: int = 300  # Adam steps of each DAgger refit (warm start)
    start: MlpSettings = field(default_factory=lambda: MlpSettings(hidden=(6, 6), steps=1500))
    seed: int = 0

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    @property
    def lattice(self) -> LatticeSettings:
        """The DP the labels come from: its grid and the stroke and acceleration margins it keeps."""
        return LatticeSettings(n_theta=self.n_theta, margin=self.stroke_margin, accel_margin=self.accel_margin)


@dataclass
class DaggerReport:
    dp_seconds: float = 0.0
    train_seconds: float = 0.0
    rollout_seconds: float = 0.0
    rounds: list[dict[str, Any]] = field(default_factory=list)
    skipped: list[dict[str, str]] = field(default_factory=list)


def _dp_job(job: tuple[Any, LatticeSettings, Leg]) -> DpPolicy | str:
    foot, settings, leg = job
    nodes = foot.resample(node_count(foot.duration, NODE_STEP, settings.n_nodes))
    return solve_policy(str(foot.name), nodes.t, nodes.X, settings, leg)


def _init_worker() -> None:
    import numba

    numba.set_num_threads(1)


def _cluster_dp_job(job: tuple[Any, LatticeSettings, Leg]) -> DpPolicy | str:
    """``_dp_job`` on a dask worker, with one numba thread as in the pool: a worker per core, each with numba's
    default thread per core, contend (on 2 cores, 2 workers: the recipe's DP 96.6 s against 24.0 s; the pool 17.3 s).
    set_num_threads holds for the calling thread, the worker's task thread."""
    _init_worker()
    return _dp_job(job)


def solve_policies(trajectories: Sequence[Any], settings: LatticeSettings, workers: int | None = None,
                   scheduler: str | None = None, leg: Leg = LEG,
                   progress: Callable[[int], None] | None = None) -> list[DpPolicy | str]:  # fmt: skip
    """The DP with its policy on every path, in order: serial (``workers`` 1), a process pool (default: all
    cores) or a dask.distributed cluster at ``scheduler``. Each entry is the policy or why there is none."""
    import os

    jobs = [(foot, settings, leg) for foot in trajectories]
    if scheduler is not None:
        from hil.offline.cluster import map_on_cluster

        return map_on_cluster(_cluster_dp_job, jobs, scheduler, progress)
    workers = (os.cpu_count() or 1) if workers is None else workers
    if workers <= 1 or len(jobs) <= 1:
        out = []
        for job in jobs:
            out.append(_dp_job(job))
            if progress is not None:
                progress(1)
        return out
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    # spawn, not fork: forking a process whose numba OpenMP threads have run aborts the child
    context = multiprocessing.get_context("spawn")
    results = []
    with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=context, initializer=_init_worker) as pool:
        for result in pool.map(_dp_job, jobs):
            results.append(result)
            if progress is not None:
                progress(1)
    return results


@dataclass
class _Samples:
    x: list[Array] = field(default_factory=list)
    y: list[Array] = field(default_factory=list)

    def add(self, x: Array, y: Array) -> None:
        self.x.append(x)
        self.y.append(y)

    def arrays(self) -> tuple[Array, Array]:
        return np.concatenate(self.x), np.concatenate(self.y)

    def __len__(self) -> int:
        return sum(len(y) for y in self.y)


def _node_context(foot: Any, policy: DpPolicy, offsets: tuple[float, ...]) -> tuple[Array, Array, Array]:
    """X, Ẋ and the preview displacements at nodes 0…N−2."""
    t = policy.t[:-1]
    X = policy.X[:-1]
    V = np.asarray(foot.velocity(t), dtype=float)
    return X, V, preview_displacements(X, V, path_preview(foot, t, offsets), offsets)


def _band(settings: DaggerSettings, leg: Leg = LEG) -> BandMap | None:
    return band_map(leg) if settings.band else None


def optimum_labels(foot: Any, policy: DpPolicy, settings: DaggerSettings,
                   rng: np.random.Generator, leg: Leg = LEG) -> tuple[Array, Array]:  # fmt: skip
    """Round 0: features and DP rates along the optimum and at perturbed states around it."""
    X, V, ahead = _node_context(foot, policy, settings.offsets)
    k, theta1, rate = policy.optimal_states()
    ks, th, rt = [k], [theta1], [rate]
    for _ in range(settings.perturbed):
        ks.append(k)
        th.append(theta1 + rng.normal(0.0, settings.perturb_theta, len(k)))
        rt.append(rate + rng.normal(0.0, settings.perturb_rate, len(k)))
    kk, tt, rr = np.concatenate(ks), np.concatenate(th), np.concatenate(rt)
    lo, hi = policy.grid[0], policy.grid[-1]
    tt = np.clip(tt, lo, hi)
    labels = policy.next_accel(kk, tt, rr)
    return features(tt, rr, X[kk], V[kk], ahead[kk], _band(settings, leg)), labels


def rollout(net: PolicyNet, foot: Any, dt: float, leg: Leg = LEG) -> tuple[Array, Array]:
    """The network's exact closure on the path every ``dt``: (t, θ1)."""
    t = np.arange(0.0, foot.duration, dt)
    X = np.asarray(foot.position(t), dtype=float)
    previous = np.concatenate([X[:1], X[:-1]])
    solution = EiknnSolver(net, "exact", leg, period=dt).solve(previous, X, path_preview(foot, t, net.offsets))
    return t, solution.theta[:, 0]


def visited_labels(net: PolicyNet, foot: Any, policy: DpPolicy, settings: DaggerSettings,
                   leg: Leg = LEG) -> tuple[Array, Array]:  # fmt: skip
    """DAgger: the states the network's rollout is in at the node times, labelled by the DP."""
    dt = settings.rollout_dt
    t, theta1 = rollout(net, foot, dt, leg)
    X, V, ahead = _node_context(foot, policy, settings.offsets)
    n = np.minimum(np.rint(policy.t[:-1] / dt).astype(np.int64), len(t) - 1)
    state = theta1[np.maximum(n - 1, 0)]  # the posture the network had when it chose step n
    rate = realised_rate(theta1, dt)[n]  # and the rate it had
    ok = np.isfinite(state) & np.isfinite(rate)
    k = np.arange(len(n))[ok]
    labels = policy.next_accel(k, state[ok], rate[ok])
    return features(state[ok], rate[ok], X[k], V[k], ahead[k], _band(settings, leg)), labels


def train_policy(trajectories: Sequence[Any], settings: DaggerSettings = DaggerSettings(),
                 workers: int | None = None, scheduler: str | None = None, leg: Leg = LEG,
                 log: Callable[[str], None] | None = None,
                 policies: list[DpPolicy | str] | None = None) -> tuple[PolicyNet, DaggerReport]:  # fmt: skip
    """The whole recipe (module docstring). ``policies``: reuse DP results already computed for these paths."""
    say = log or (lambda _: None)
    report = DaggerReport()
    started = time.perf_counter()
    if policies is None:
        policies = solve_policies(trajectories, settings.lattice, workers, scheduler, leg)
    report.dp_seconds = time.perf_counter() - started
    pairs = []
    for foot, pol in zip(trajectories, policies, strict=True):
        if isinstance(pol, str):
            report.skipped.append({"name": str(foot.name), "reason": pol})
        else:
            pairs.append((foot, pol))
    if not pairs:
        raise ValueError("policy training: every path is infeasible for the DP")
    say(f"DP policies: {len(pairs)} paths in {report.dp_seconds:.1f} s ({len(report.skipped)} skipped)")
    rng = np.random.default_rng(settings.seed)
    data = _Samples()
    for foot, pol in pairs:
        data.add(*optimum_labels(foot, pol, settings, rng, leg))
    t0 = time.perf_counter()
    X0 = np.array([pol.X[0] for _, pol in pairs])
    ahead0 = np.concatenate([preview_displacements(pol.X[:1], np.zeros((1, 2)),
                                                   path_preview(foot, np.zeros(1), settings.offsets),
                                                   settings.offsets) for foot, pol in pairs])  # fmt: skip
    lo, hi = pairs[0][1].grid[0], pairs[0][1].grid[-1]
    start, start_fit = fit_mlp(start_features(X0, ahead0), np.array([pol.start for _, pol in pairs]), settings.start,
                               out_range=(float(lo), float(hi)))  # fmt: skip
    policy, fit = fit_mlp(*data.arrays(), settings.policy)
    report.train_seconds += time.perf_counter() - t0
    net = PolicyNet(policy=policy, start=start, offsets=tuple(settings.offsets), band=settings.band)
    report.rounds.append({"round": 0, "labels": len(data), **{f"fit_{k}": v for k, v in fit.items()},
                          "start_rmse_deg": math.degrees(start_fit["rmse"])})
    say(f"round 0: {len(data)} labels, fit rmse {fit['rmse']:.2f} rad/s², start rmse "
        f"{math.degrees(start_fit['rmse']):.2f}°, {fit['seconds']:.1f} s")
    refit = replace(settings.policy, steps=settings.refit_steps, learning_rate=settings.policy.learning_rate * 0.3)
    for r in range(1, settings.rounds + 1):
        t1 = time.perf_counter()
        added = 0
        for foot, pol in pairs:
            x, y = visited_labels(net, foot, pol, settings, leg)
            data.add(x, y)
            added += len(y)
        report.rollout_seconds += time.perf_counter() - t1
        t2 = time.perf_counter()
        policy, fit = fit_mlp(*data.arrays(), refit, start=net.policy)
        report.train_seconds += time.perf_counter() - t2
        net = PolicyNet(policy=policy, start=start, offsets=tuple(settings.offsets), band=settings.band)
        report.rounds.append({"round": r, "labels": len(data), "added": added,
                              **{f"fit_{k}": v for k, v in fit.items()}})  # fmt: skip
        say(f"round {r}: +{added} visited-state labels ({len(data)} in all), fit rmse {fit['rmse']:.2f} rad/s², "
            f"{fit['seconds']:.1f} s")
    provenance = {"recipe": "dp-policy-dagger", "settings": settings.as_dict(),
                  "dp_settings": settings.lattice.as_dict(), "node_step": NODE_STEP,
                  "trajectories": [str(foot.name) for foot, _ in pairs], "report": asdict(report)}  # fmt: skip
    return PolicyNet(policy=policy, start=start, offsets=tuple(settings.offsets), band=settings.band,
                     provenance=provenance), report
