"""Labelling and training time of the policy network's recipe: ``python -m hil.offline.label_bench``.

The DP with its policy kept (hil.offline.policy_dagger.solve_policies, the labelling's cost) on the same paths three
ways: serial, a process pool on all cores, and a local dask.distributed cluster of 2 worker processes (what
``hil policy --scheduler`` talks to, here on this machine); then round 0 of the training (hil.eiknn.policy_train) on
those labels. One table, side by side. The paths are the shipped recipe's kinds (8-point random paths and
rest-to-rest lines, hil/models/README.md), fewer of them: the full recipe's times scale with the path count.

    python -m hil.offline.label_bench [--paths 4] [--lines 8] [--n-theta 1024]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any

import numpy as np

from hil.dp.lattice import MIN_N_THETA
from hil.offline.policy_dagger import DaggerSettings, optimum_labels, solve_policies
from hil.trajectory.random_paths import random_set


class NoLabelsError(ValueError):
    """Every path was skipped by the DP: no labels to fit."""


def _timed(call: Any) -> tuple[Any, float]:
    started = time.perf_counter()
    out = call()
    return out, time.perf_counter() - started


def _same_labels(a: list[Any], b: list[Any]) -> bool:
    """Path by path, the same DP policy (or the same reason it was skipped)."""
    return all((isinstance(p, str) and p == q) or (not isinstance(p, str) and np.array_equal(p.policy, q.policy))
               for p, q in zip(a, b, strict=True))  # fmt: skip


def measure(paths: int = 4, lines: int = 8, n_theta: int = 1024) -> dict[str, Any]:
    settings = DaggerSettings(n_theta=n_theta)
    lattice = settings.lattice
    trajectories = random_set(1, paths) + random_set(11, lines, n_points=2)
    seconds = sum(f.duration for f in trajectories)
    cores = os.cpu_count() or 1
    out: dict[str, Any] = {"paths": len(trajectories), "path_seconds": seconds, "n_theta": n_theta, "cores": cores,
                           "load_average": os.getloadavg()[0]}  # fmt: skip
    serial, out["serial_s"] = _timed(lambda: solve_policies(trajectories, lattice, workers=1))
    pooled, out["all_cores_s"] = _timed(lambda: solve_policies(trajectories, lattice, workers=cores))
    try:
        import distributed
    except ImportError:  # pragma: no cover - a declared dependency
        out["cluster_s"] = None
    else:
        with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                      dashboard_address=None) as cluster:  # fmt: skip
            remote, out["cluster_s"] = _timed(
                lambda: solve_policies(trajectories, lattice, scheduler=cluster.scheduler_address))
        out["cluster_same_labels"] = _same_labels(serial, remote)
    out["pool_same_labels"] = _same_labels(serial, pooled)
    from hil.eiknn.policy_train import fit_mlp

    rng = np.random.default_rng(settings.seed)
    data = [optimum_labels(f, p, settings, rng) for f, p in zip(trajectories, serial, strict=True)
            if not isinstance(p, str)]  # fmt: skip
    if not data:  # every path skipped: nothing to train round 0 on
        reasons = sorted({p for p in serial if isinstance(p, str)})
        raise NoLabelsError(f"the DP found no path feasible at N_θ {n_theta} ({'; '.join(reasons)}); use a finer "
                            "--n-theta (the recipe's 1024)")  # fmt: skip
    x, y = np.concatenate([d[0] for d in data]), np.concatenate([d[1] for d in data])
    _, fit = fit_mlp(x, y, settings.policy)
    out["labels"] = len(y)
    out["round0_fit_s"] = fit["seconds"]
    out["round0_steps"] = settings.policy.steps
    return out


def main() -> int:
    parser = argparse.ArgumentParser(prog="python -m hil.offline.label_bench", description=__doc__.split("\n")[0])
    parser.add_argument("--paths", type=int, default=4, help="random 8-point paths")
    parser.add_argument("--lines", type=int, default=8, help="random rest-to-rest lines")
    parser.add_argument("--n-theta", type=int, default=1024, help="DP hip grid")
    args = parser.parse_args()
    if args.paths < 0 or args.lines < 0 or args.paths + args.lines == 0:
        parser.error(f"--paths {args.paths} --lines {args.lines}: at least one path, neither negative")
    if args.n_theta < MIN_N_THETA:
        parser.error(f"--n-theta {args.n_theta}: the DP's hip grid needs at least {MIN_N_THETA} points")
    try:
        m = measure(args.paths, args.lines, args.n_theta)
    except NoLabelsError as exc:
        print(f"label_bench: {exc}", file=sys.stderr)
        return 2
    per = 1.0 / m["path_seconds"]
    print(f"{m['paths']} paths ({m['path_seconds']:.1f} s of path), N_θ {m['n_theta']}, {m['cores']} cores, "
          f"load average {m['load_average']:.1f} at the start")
    print("| labelling (DP with its policy) | wall s | s per s of path | vs serial | labels identical to serial |")
    print("|---|---|---|---|---|")
    print(f"| serial | {m['serial_s']:.1f} | {m['serial_s'] * per:.3f} | 1.00x | — |")
    print(f"| process pool, {m['cores']} workers | {m['all_cores_s']:.1f} | {m['all_cores_s'] * per:.3f} | "
          f"{m['serial_s'] / m['all_cores_s']:.2f}x | {m['pool_same_labels']} |")
    if m["cluster_s"] is not None:
        print(f"| dask LocalCluster, 2 worker processes | {m['cluster_s']:.1f} | {m['cluster_s'] * per:.3f} | "
              f"{m['serial_s'] / m['cluster_s']:.2f}x | {m['cluster_same_labels']} |")
    print(f"training round 0: {m['round0_steps']} Adam steps on {m['labels']} labels in {m['round0_fit_s']:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
