"""`hil dp`: minimum-energy DP labels along foot trajectories, written as a label dataset (.npz).

    hil dp --out labels.npz [--trajectories 32] [--seed 1] [--n-theta 1024] [--nodes N | --node-step 0.0161]
           [--margin 0.0] [--model P|S] [--trajectory FILE.csv ...] [--workers N] [--points 8]
           [--guide MODEL.npz --guide-weight 20] [--leg LEG.toml]

Random training trajectories come from ``random_set(seed, count)``; CSV files (``t,x,y``) are labelled instead
when given (and as well, when --trajectories is given explicitly too). ``--leg``: label the leg of that leg file
(its digest is in the labels' provenance, and ``hil train`` takes them only for that leg).
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from hil.cli import UsageError
from hil.dp.lattice import LatticeSettings
from hil.leg.params import Leg
from hil.leg_option import add_leg_option, leg_of
from hil.offline.dataset import NODE_STEP, DatasetError, generate_labels, save_dataset

DEFAULT_TRAJECTORIES = 32  # × ~450 nodes ≈ 14k samples: ample for a ~100-parameter 4→h→3 network


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="label file to write (.npz)")
    parser.add_argument("--trajectories", type=int, default=None,
                        help=f"number of random training trajectories (default {DEFAULT_TRAJECTORIES}, or 0 when "
                        "--trajectory files are given)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the random trajectory set (default 1)")
    parser.add_argument("--n-theta", type=int, default=1024, help="hip grid size N_θ (default 1024; ≥ 470 lets the "
                        "hip move within the acceleration limit)")
    nodes = parser.add_mutually_exclusive_group()
    nodes.add_argument("--nodes", type=int, default=None, help="DP nodes per trajectory (fixed count)")
    nodes.add_argument("--node-step", type=float, default=NODE_STEP,
                       help=f"DP node spacing in s (default {NODE_STEP:.4f} = 125 nodes per 2 s)")
    parser.add_argument("--margin", type=float, default=0.0, help="stroke-end margin δ in mm (default 0)")
    parser.add_argument("--model", choices=("P", "S"), default="P", help="energy model of the stage cost")
    parser.add_argument("--trajectory", action="append", default=[], metavar="FILE.csv",
                        help="label this t,x,y CSV trajectory (repeatable)")
    parser.add_argument("--workers", type=int, default=None, help="processes (default: one per CPU core)")
    parser.add_argument("--points", type=int, default=8,
                        help="via points per random trajectory (default 8; 2 gives single rest-to-rest lines)")
    parser.add_argument("--guide", default=None, metavar="MODEL.npz",
                        help="guided labels: a posture prior towards this network's exact-closure hip angle")
    parser.add_argument("--guide-weight", type=float, default=20.0,
                        help="weight of the posture prior, J per rad² per s (default 20; with --guide)")
    add_leg_option(parser, what="the leg to label")


def _trajectories(args: argparse.Namespace, leg: Leg) -> list[Any]:
    from hil.trajectory.csvfile import read_trajectory_csv
    from hil.trajectory.foot import TrajectoryError
    from hil.trajectory.random_paths import random_set

    count = args.trajectories if args.trajectories is not None else (0 if args.trajectory else DEFAULT_TRAJECTORIES)
    if count < 0:
        raise UsageError(f"--trajectories must be ≥ 0, got {count}")
    if args.points < 2:
        raise UsageError(f"--points must be ≥ 2, got {args.points}")
    found: list[Any] = []
    for name in args.trajectory:
        try:
            found.append(read_trajectory_csv(name, leg=leg))
        except TrajectoryError as exc:
            raise UsageError(str(exc)) from None
    if count:
        try:
            found.extend(random_set(args.seed, count, n_points=args.points, leg=leg))
        except ValueError as exc:
            raise UsageError(f"--seed {args.seed}: {exc}") from None
    if not found:
        raise UsageError("nothing to label: give --trajectories N > 0 or --trajectory FILE.csv")
    return found


def main(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    if not str(args.out).endswith(".npz"):
        raise UsageError(f"--out {args.out}: label files end in .npz")
    if args.node_step is not None and not args.node_step > 0.0 and args.nodes is None:
        raise UsageError(f"--node-step must be > 0 s, got {args.node_step}")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be ≥ 1, got {args.workers}")
    leg = leg_of(args.leg)
    guide = None
    if args.guide is not None:
        from hil.eiknn import ModelFileError, load_paper_model

        if not args.guide_weight > 0:
            raise UsageError(f"--guide-weight must be > 0, got {args.guide_weight}")
        try:
            # guided labels are for the 4-input network; its posture is only a prior, so any leg's network serves
            guide = load_paper_model(args.guide, leg, any_leg=True)
        except ModelFileError as exc:
            raise UsageError(str(exc)) from None
    try:
        settings = LatticeSettings(n_theta=args.n_theta, n_nodes=args.nodes or 125, margin=args.margin * 1e-3,
                                   model=args.model, reference_weight=args.guide_weight if guide else 0.0)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    trajectories = _trajectories(args, leg)
    node_step = None if args.nodes is not None else args.node_step
    started = time.perf_counter()
    with tqdm(total=len(trajectories), desc="DP", unit="traj", file=sys.stderr, disable=None) as bar:
        labels = generate_labels(trajectories, settings, node_step, seed=args.seed, workers=args.workers,
                                 progress=bar.update, guide=guide, leg=leg)
    elapsed = time.perf_counter() - started
    counts = labels.provenance["counts"]
    if counts["samples"] == 0:
        print(f"hil dp: every trajectory was infeasible; nothing written. Reasons: {counts['skip_reasons']}",
              file=sys.stderr)
        return 1
    try:
        path = save_dataset(args.out, labels)
    except (DatasetError, OSError) as exc:
        raise UsageError(f"cannot write {args.out}: {exc}") from None
    print(f"wrote {path}: {counts['samples']} samples from {counts['feasible']} of {counts['trajectories']} "
          f"trajectories in {elapsed:.1f} s ({elapsed / len(trajectories):.2f} s per trajectory)")
    for entry in labels.provenance["skipped"]:
        print(f"skipped {entry['name']}: {entry['reason']}")
    return 0
