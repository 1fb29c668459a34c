"""`hil field`: fit the exact-closure hip-angle field to model-P energy, and write it as labels for `hil train`.

    hil field --model START.npz --out field.npz [--trajectories 128] [--seed 1] [--lines 150] [--lines-seed 11]
              [--iterations 600] [--learning-rate 0.003] [--label-trajectories 32] [--label-lines 60]

Starts from a trained network (a fit to DP labels), fits the θ1 field on random training paths and rest-to-rest
lines (``random_set``; the held-out seeds are refused), and writes the field's labels on the first
``--label-trajectories`` paths and ``--label-lines`` lines of the same sets (every 10 ms): θ1 from the field, θ2 and
θ3 from IK case 1 (see ``hil.eiknn.energy_field``). Train the final network on them with `hil train`.
"""

from __future__ import annotations

import argparse
import sys

from hil.cli import UsageError
from hil.eiknn.energy_field import FieldSettings


def configure(parser: argparse.ArgumentParser) -> None:
    defaults = FieldSettings()
    parser.add_argument("--model", required=True, help="the network to start from (.npz)")
    parser.add_argument("--out", required=True, help="label file to write (.npz)")
    parser.add_argument("--trajectories", type=int, default=128, help="random 8-point paths (default 128)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the random paths (default 1)")
    parser.add_argument("--lines", type=int, default=150, help="random rest-to-rest lines (default 150)")
    parser.add_argument("--lines-seed", type=int, default=11, help="seed of the lines (default 11)")
    parser.add_argument("--label-trajectories", type=int, default=32,
                        help="paths of the set that labels are written on (default 32)")
    parser.add_argument("--label-lines", type=int, default=60, help="lines that labels are written on (default 60)")
    parser.add_argument("--iterations", type=int, default=defaults.iterations,
                        help=f"Adam steps (default {defaults.iterations})")
    parser.add_argument("--learning-rate", type=float, default=defaults.learning_rate,
                        help=f"Adam step size (default {defaults.learning_rate:g})")


def main(args: argparse.Namespace) -> int:
    import numpy as np

    from hil.eiknn import ModelFileError, load_paper_model
    from hil.eiknn.energy_field import field_labels, fit_field
    from hil.offline.dataset import DatasetError, LabelSet, label_provenance, save_dataset
    from hil.trajectory.random_paths import random_set

    if not str(args.out).endswith(".npz"):
        raise UsageError(f"--out {args.out}: label files end in .npz")
    for fit, labelled in ((args.trajectories, args.label_trajectories), (args.lines, args.label_lines)):
        if fit < 0 or labelled < 0:
            raise UsageError("--trajectories, --lines, --label-trajectories and --label-lines must be ≥ 0")
    if args.trajectories + args.lines == 0 or args.label_trajectories + args.label_lines == 0:
        raise UsageError("nothing to fit on or to label: --trajectories and --lines (and their --label- "
                         "counterparts) must not both be 0")
    try:
        settings = FieldSettings(iterations=args.iterations, learning_rate=args.learning_rate)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    try:
        start = load_paper_model(args.model)  # the field is of the 4-input network
    except ModelFileError as exc:
        raise UsageError(str(exc)) from None

    def path_set(count: int, lines: int) -> list:
        try:
            return ((random_set(args.seed, count) if count else []) +
                    (random_set(args.lines_seed, lines, n_points=2) if lines else []))  # fmt: skip
        except ValueError as exc:
            raise UsageError(f"--seed/--lines-seed: {exc}") from None

    paths = path_set(args.trajectories, args.lines)
    labelled = path_set(args.label_trajectories, args.label_lines)

    def progress(it: int, energy: float) -> None:
        print(f"  iteration {it:4d}: {energy:.1f} J", file=sys.stderr, flush=True)

    try:
        field, report = fit_field(start, paths, settings, progress=progress)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    inputs, targets, index, t = field_labels(field, labelled, settings)
    made_by = {"energy_field": field.provenance["energy_field"], "start_model": start.provenance,
               "lines_seed": args.lines_seed, "fitted_on": [p.name for p in paths]}  # fmt: skip
    labels = LabelSet(inputs=inputs, targets=targets, trajectory=index.astype(np.int32),
                      node=np.zeros(len(inputs), dtype=np.int32), t=t,
                      provenance=label_provenance(made_by, settings.label_dt, args.seed, labelled, len(inputs)))
    try:
        path = save_dataset(args.out, labels)
    except (DatasetError, OSError) as exc:
        raise UsageError(f"cannot write {args.out}: {exc}") from None
    change = 100.0 * (report.energy_after_J / report.energy_before_J - 1.0)
    print(f"wrote {path}: {len(inputs)} samples from {len(labelled)} paths; exact-closure energy on the "
          f"{len(paths)} fitting paths "
          f"{report.energy_before_J:.1f} J -> {report.energy_after_J:.1f} J ({change:+.1f} %) "
          f"in {report.seconds:.0f} s")
    return 0

