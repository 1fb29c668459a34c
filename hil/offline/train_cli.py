"""`hil train`: fit the EIKNN network to DP labels and write a model file with its provenance.

    hil train --labels labels.npz --out model.npz [--hidden 13 | --hidden 4-13 | --hidden 6,9,13]
              [--seed 0] [--restarts 4] [--epochs 1000] [--fk-weight 20] [--labels-extra more.npz ...]
              [--leg LEG.toml]

Several hidden sizes are trained one after another on the same split and the one with the lowest validation MSE
is kept (paper Eq. 53: h ∈ 4…13); the comparison is printed and stored in the provenance. ``--leg``: the leg the
labels were made on (``hil dp --leg``); labels of another leg are refused, and the model file records its digest.
"""

from __future__ import annotations

import argparse
import hashlib
import time
from pathlib import Path
from typing import Any

import numpy as np

from hil.cli import UsageError
from hil.eiknn import save_model
from hil.eiknn.modelfile import MAX_HIDDEN
from hil.eiknn.train import TrainReport, TrainSettings, train
from hil.leg_option import add_leg_option, leg_of, leg_provenance
from hil.offline.dataset import DatasetError, load_dataset


def hidden_sizes(text: str) -> list[int]:
    """"13", "4-13" or "4,8,13" → the hidden sizes to try, each in 1…MAX_HIDDEN."""
    try:
        if "-" in text:
            lo, hi = (int(p) for p in text.split("-", 1))
            sizes = list(range(lo, hi + 1))
        else:
            sizes = [int(p) for p in text.split(",")]
    except ValueError:
        raise UsageError(f"--hidden {text!r}: give a size (13), a range (4-13) or a list (6,9,13)") from None
    if not sizes or any(not 1 <= h <= MAX_HIDDEN for h in sizes):
        raise UsageError(f"--hidden {text!r}: sizes must be in 1…{MAX_HIDDEN}")
    return sorted(set(sizes))


def configure(parser: argparse.ArgumentParser) -> None:
    defaults = TrainSettings()
    parser.add_argument("--labels", required=True, type=Path, help="DP label file written by `hil dp` (.npz)")
    parser.add_argument("--out", required=True, type=Path, help="model file to write (.npz)")
    parser.add_argument("--hidden", default=str(defaults.hidden),
                        help="hidden size, or sizes to choose from by validation: 13, 4-13, 6,9,13 (default 13)")
    parser.add_argument("--seed", type=int, default=defaults.seed, help="split and initialisation seed (default 0)")
    parser.add_argument("--restarts", type=int, default=defaults.restarts,
                        help=f"initialisations per size, best on validation kept (default {defaults.restarts})")
    parser.add_argument("--epochs", type=int, default=defaults.epochs, help="LM epoch limit (default 1000)")
    parser.add_argument("--fk-weight", type=float, default=defaults.fk_weight,
                        help="weight (1/m) of the foot-position residual beside the joint one; 0 = joints only, as "
                             f"the paper (default {defaults.fk_weight:g})")
    parser.add_argument("--labels-extra", type=Path, nargs="*", default=[],
                        help="more label files to train on together with --labels (same leg parameters)")
    add_leg_option(parser, what="the leg the labels were made on (hil dp --leg)")


def file_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _row(h: int, report: TrainReport) -> dict[str, Any]:
    return {"hidden": h, "mse_val": report.mse_val, "mse_test": report.mse_test, "epochs": report.epochs,
            "stop_reason": report.stop_reason, "rmse_test_deg": report.rmse_test_deg, "seconds": report.seconds}


def main(args: argparse.Namespace) -> int:
    sizes = hidden_sizes(args.hidden)
    if args.restarts < 1:
        raise UsageError(f"--restarts {args.restarts}: need at least 1")
    if args.epochs < 1:
        raise UsageError(f"--epochs {args.epochs}: need at least 1")
    if args.out.suffix != ".npz":
        raise UsageError(f"--out {args.out}: model files are .npz")
    try:
        leg = leg_of(args.leg)
        dataset = load_dataset(args.labels, leg)
    except DatasetError as exc:
        raise UsageError(str(exc)) from None
    inputs, targets = dataset.inputs, dataset.targets
    extra = []
    for path in args.labels_extra:
        try:
            more = load_dataset(path, leg)
        except DatasetError as exc:
            raise UsageError(str(exc)) from None
        inputs, targets = np.concatenate([inputs, more.inputs]), np.concatenate([targets, more.targets])
        extra.append({"file": path.name, "sha256": file_digest(path), "samples": len(more.inputs), **more.provenance})
    provenance: dict[str, Any] = {
        "dataset": {"file": args.labels.name, "sha256": file_digest(args.labels), "samples": len(dataset.inputs),
                    **dataset.provenance},
        "datasets_extra": extra,
        "params_digest": leg.digest(),
        "leg": leg_provenance(args.leg, leg),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }  # fmt: skip
    started = time.perf_counter()
    best = None
    table = []
    for h in sizes:
        settings = TrainSettings(hidden=h, epochs=args.epochs, restarts=args.restarts, seed=args.seed,
                                 fk_weight=args.fk_weight)
        try:
            net, report = train(inputs, targets, settings, provenance, leg)
        except ValueError as exc:
            raise UsageError(f"{args.labels}: {exc}") from None
        table.append(_row(h, report))
        if len(sizes) > 1:
            print(f"hidden {h:3d}: val MSE {report.mse_val:.3e}  test MSE {report.mse_test:.3e}  "
                  f"{report.epochs} epochs ({report.stop_reason})  {report.seconds:.1f} s")
        if best is None or report.mse_val < best[1].mse_val:
            best = (net, report)
    assert best is not None
    net, report = best
    if len(sizes) > 1:
        net.provenance["hidden_selection"] = {"by": "validation MSE", "candidates": table}
    net.provenance["training"]["total_seconds"] = time.perf_counter() - started
    path = save_model(args.out, net, leg)
    rmse = ", ".join(f"{name} {value:.3f}°" for name, value in zip(("θ1", "θ2", "θ3"), report.rmse_test_deg,
                                                                      strict=True))
    print(f"wrote {path} (hidden {net.hidden}, {net.n_parameters} weights, {len(inputs)} samples)")
    print(f"stopped: {report.stop_reason} after {report.epochs} epochs; test RMSE per joint: {rmse}")
    print(f"MSE (normalised) train {report.mse_train:.3e} val {report.mse_val:.3e} test {report.mse_test:.3e}; "
          f"training time {report.seconds:.1f} s (all sizes {time.perf_counter() - started:.1f} s)")
    return 0
