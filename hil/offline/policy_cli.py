"""`hil policy`: train the policy network (the shipped default) on the DP's policy with DAgger.

    hil policy --out model.npz [--trajectories 16 --seed 1] [--lines 60 --lines-seed 11] [--preview 0.5]
               [--rounds 3] [--band-inputs] [--workers N | --scheduler tcp://HOST:PORT] [--leg LEG.toml]

The DP runs on every path (all cores by default; ``--scheduler``: a dask.distributed cluster), then round 0 and the
DAgger rounds label and fit (hil.offline.policy_dagger). The recipe of the shipped model: hil/models/README.md.
``--leg``: paths, DP, rollouts and limits on that leg file's leg, whose digest the model file records.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from hil.cli import UsageError
from hil.leg_option import add_leg_option, leg_of, leg_provenance


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, help="model file to write (.npz)")
    parser.add_argument("--trajectories", type=int, default=16, metavar="N", help="random 8-point paths (seed --seed)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the random paths (not a held-out seed)")
    parser.add_argument("--lines", type=int, default=60, metavar="N", help="random rest-to-rest lines")
    parser.add_argument("--lines-seed", type=int, default=11, help="seed of the lines")
    parser.add_argument("--preview", type=float, default=0.5, metavar="S",
                        help="preview horizon in s (offsets S/8, S/4, S/2, S); 0: posture only")
    parser.add_argument("--rounds", type=int, default=3, help="DAgger rounds after round 0")
    parser.add_argument("--band-inputs", action="store_true",
                        help="the network also sees θ1's distance to the feasible band's edges at the target and the "
                             "preview points (docs/offline.md: not the shipped recipe)")
    parser.add_argument("--n-theta", type=int, default=1024, help="DP hip grid N_θ")
    parser.add_argument("--workers", type=int, default=None, help="DP processes (default: all cores)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="run the DP on this dask.distributed scheduler instead (tcp://host:port)")
    add_leg_option(parser, what="the leg to train for")


def main(args: argparse.Namespace) -> int:
    from hil.offline.cluster import ClusterError
    from hil.offline.policy_dagger import DaggerSettings, preview_offsets, train_policy
    from hil.trajectory import random_set

    if not str(args.out).endswith(".npz"):
        raise UsageError(f"--out {args.out}: model files end in .npz")
    if args.trajectories < 0 or args.lines < 0 or args.trajectories + args.lines == 0:
        raise UsageError("--trajectories and --lines need N ≥ 0, at least one > 0")
    if not 0.0 <= args.preview <= 5.0:
        raise UsageError(f"--preview {args.preview}: a horizon in [0, 5] s")
    if args.rounds < 0 or args.n_theta < 16 or (args.workers is not None and args.workers < 1):
        raise UsageError("--rounds ≥ 0, --n-theta ≥ 16 and --workers ≥ 1")
    leg = leg_of(args.leg)
    try:
        trajectories = random_set(args.seed, args.trajectories, leg=leg) if args.trajectories else []
        trajectories += random_set(args.lines_seed, args.lines, n_points=2, leg=leg) if args.lines else []
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    settings = DaggerSettings(offsets=preview_offsets(args.preview), rounds=args.rounds, n_theta=args.n_theta,
                              band=args.band_inputs)
    started = time.perf_counter()

    def log(line: str) -> None:
        print(f"[{time.perf_counter() - started:6.1f} s] {line}", file=sys.stderr, flush=True)

    try:
        net, report = train_policy(trajectories, settings, args.workers, args.scheduler, leg, log=log)
    except ClusterError as exc:
        raise UsageError(str(exc)) from None
    except ValueError as exc:  # every path infeasible for the DP: nothing to learn from, nothing written
        print(f"hil policy: {exc}; nothing written", file=sys.stderr)
        return 1
    from hil.eiknn import save_model

    net.provenance["paths"] = {"seed": args.seed, "trajectories": args.trajectories, "lines_seed": args.lines_seed,
                               "lines": args.lines}  # fmt: skip
    net.provenance["leg"] = leg_provenance(args.leg, leg)
    try:
        path = save_model(args.out, net, leg)
    except OSError as exc:
        raise UsageError(f"cannot write {args.out}: {exc}") from None
    print(f"wrote {path}: preview {list(net.offsets)} s, DP {report.dp_seconds:.1f} s, training "
          f"{report.train_seconds:.1f} s, rollouts {report.rollout_seconds:.1f} s, "
          f"{report.rounds[-1]['labels']} labels, {len(report.skipped)} paths skipped")
    return 0
