"""`hil evaluate`: compare EIKNN (pure network and exact closure) with the DP and the baselines, offline.

    hil evaluate [--model FILE] [--table8] [--trajectory FILE.csv ...] [--random N --seed S]
                 [--heldout N --heldout-seed S] [--n-theta 1024] [--joints-out DIR] [--out DIR] [--json]
                 [--leg LEG.toml]

Without a selection the default set is evaluated: the five Table-8 lines, :data:`DEFAULT_RANDOM` random paths
of seed :data:`DEFAULT_RANDOM_SEED` and :data:`DEFAULT_HELDOUT` held-out paths of seed :data:`DEFAULT_HELDOUT_SEED`
(one of ``HELDOUT_SEEDS``, never used for training). Everything is read and validated before anything is computed,
and outputs are written only once every trajectory is done, each file atomically. ``--leg``: every method runs and
is scored on that leg file's leg (the DP, limits, energy); a network trained on another leg is scored all the same,
with a warning (how the nominal network does on an identified leg).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import tempfile
import warnings
from pathlib import Path
from typing import Any

from hil.cli import UsageError
from hil.eiknn import ModelFileError, load_model, load_paper_model
from hil.leg.params import Leg
from hil.leg_option import add_leg_option, leg_of, leg_provenance
from hil.offline.evaluate import METHODS, STARTS, TRIMS, EvaluateSettings, Evaluation, check_preview, evaluate
from hil.trajectory import HELDOUT_SEEDS, FootTrajectory, TrajectoryError, random_set, read_trajectory_csv
from hil.trajectory.table8 import table8_lines

DEFAULT_RANDOM = 3
DEFAULT_RANDOM_SEED = 7  # the shipped model is trained on seed 1 (hil/models/README.md)
DEFAULT_HELDOUT = 3
DEFAULT_HELDOUT_SEED = 403


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", type=Path, default=None, help="model file (default: the shipped model)")
    parser.add_argument("--paper-model", type=Path, default=None,
                        help="the paper's 4-input network for paper_eiknn* (default: hil/models/eiknn_paper.npz)")
    parser.add_argument("--table8", action="store_true", help="evaluate the five Table-8 lines")
    parser.add_argument("--trajectory", action="append", type=Path, default=[], metavar="FILE.csv",
                        help="evaluate this t,x,y CSV trajectory (repeatable)")
    parser.add_argument("--random", type=int, default=None, metavar="N", help="N random paper-style paths")
    parser.add_argument("--seed", type=int, default=DEFAULT_RANDOM_SEED, help="seed of the random paths")
    parser.add_argument("--heldout", type=int, default=None, metavar="N", help="N held-out random paths")
    parser.add_argument("--heldout-seed", type=int, default=DEFAULT_HELDOUT_SEED,
                        help=f"seed of the held-out paths, one of {sorted(HELDOUT_SEEDS)}")
    parser.add_argument("--n-theta", type=int, default=1024, help="DP hip grid N_θ (default 1024)")
    parser.add_argument("--methods", default=",".join(METHODS), help="comma-separated methods (default: all)")
    parser.add_argument("--start", choices=STARTS, default="searched",
                        help="the policy network's start in exact mode: searched from its own rollouts along the "
                             "path, as the service does for a known path (default), or its start network's guess")
    parser.add_argument("--trim", choices=TRIMS, default="searched",
                        help="the policy network's acceleration trim in exact mode: searched from its own rollouts "
                             "along the path from its start, as the shipped service does for a known path "
                             "(default), or none (the network alone)")
    parser.add_argument("--joints-out", type=Path, default=None, metavar="DIR",
                        help="write t,theta1,theta2,theta3 CSVs, one per trajectory and method")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR", help="write results.md and PNG plots")
    parser.add_argument("--json", action="store_true", help="print one JSON object with every score")
    add_leg_option(parser, what="the leg to run and score every method on")


def _trajectories(args: argparse.Namespace, leg: Leg) -> list[FootTrajectory]:
    chosen = args.table8 or args.trajectory or args.random is not None or args.heldout is not None
    table8 = args.table8 or not chosen
    n_random = args.random if args.random is not None else (0 if chosen else DEFAULT_RANDOM)
    n_heldout = args.heldout if args.heldout is not None else (0 if chosen else DEFAULT_HELDOUT)
    if n_random < 0 or n_heldout < 0:
        raise UsageError("--random and --heldout need N ≥ 0")
    found: list[FootTrajectory] = []
    for path in args.trajectory:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # a fast foot is scored (limits say so), not refused
                found.append(read_trajectory_csv(path, leg=leg))
        except TrajectoryError as exc:
            raise UsageError(str(exc)) from None
    if table8:
        found.extend(table8_lines())
    try:
        if n_random:
            found.extend(random_set(args.seed, n_random, leg=leg))
        if n_heldout:
            found.extend(random_set(args.heldout_seed, n_heldout, heldout=True, leg=leg))
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    names = [f.name for f in found]
    duplicate = next((n for n in names if names.count(n) > 1), None)
    if duplicate is not None:
        raise UsageError(f"two trajectories are named {duplicate!r}; output files would collide (rename a CSV)")
    if not found:
        raise UsageError("nothing to evaluate")
    return found


def _check_folder(path: Path | None, flag: str) -> None:
    if path is not None and path.exists() and not path.is_dir():
        raise UsageError(f"{flag} {path}: exists and is not a folder")


def _json_safe(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def _fmt(value: float | None, digits: int = 2) -> str:
    return "—" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def results_markdown(evaluations: list[Evaluation]) -> str:
    lines = ["# EIKNN offline evaluation", "",
             "Peak foot error per axis in % of the trajectory's travel on that axis (paper Table 7); energy in J; "
             "limits: stroke / HDU velocity / HDU acceleration (✓ or ✗).", ""]  # fmt: skip
    for ev in evaluations:
        travel = ev.travel
        lines += [f"## {ev.foot.name} ({ev.foot.source}, {ev.foot.duration:.2f} s, travel "
                  f"{travel['x']:.3f} × {travel['y']:.3f} m)", "",
                  "| method | solved | stroke/v/a | peak err x % | peak err y % | E_P | E_S | E_P hip/knee/ankle | "
                  "hip ampl. ° | HDU travel mm |", "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
        for method, run in ev.runs.items():
            s = run.score
            marks = "/".join("✓" if ok else "✗" for ok in (s.within_limits, s.velocity_within,
                                                          s.acceleration_within))  # fmt: skip
            hdu = "—" if s.energy_P_hdu_J is None else " / ".join(f"{e:.2f}" for e in s.energy_P_hdu_J)
            travel_mm = "—" if s.hdu_travel_mm is None else " / ".join(f"{e:.1f}" for e in s.hdu_travel_mm)
            lines.append(f"| {method} | {'yes' if s.feasible else 'no'} | {marks} | {_fmt(s.peak_error_pct['x'])} | "
                         f"{_fmt(s.peak_error_pct['y'])} | {_fmt(s.energy_J['model_P'], 3)} | "
                         f"{_fmt(s.energy_J['model_S'], 1)} | {hdu} | {_fmt(s.hip_amplitude_deg, 1)} | {travel_mm} |")
        comparison = {k: v for k, v in ev.as_dict()["comparison"].items() if v is not None}
        if comparison:
            lines += ["", "Energy (model P) relative: " + ", ".join(f"{k.removesuffix('_pct').replace('_vs_', ' vs ')}"
                                                                    f" {v:+.1f}%" for k, v in comparison.items())]
        lines.append("")
    return "\n".join(lines)


def _joint_csv(run_theta: Any, t: Any) -> str:
    rows = "".join(f"{ti!r},{a!r},{b!r},{c!r}\n" for ti, (a, b, c) in zip(t.tolist(), run_theta.tolist(),
                                                                           strict=True))  # fmt: skip
    return "t,theta1,theta2,theta3\n" + rows


def _publish(staging: Path, target: Path) -> None:
    """Move every staged file into ``target`` (created if absent), each by an atomic rename."""
    target.mkdir(parents=True, exist_ok=True)
    for item in sorted(staging.iterdir()):
        os.replace(item, target / item.name)


def _stage(target: Path) -> Path:
    parent = target.resolve().parent
    parent.mkdir(parents=True, exist_ok=True)
    return Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=parent))


def main(args: argparse.Namespace) -> int:
    methods = tuple(m.strip() for m in args.methods.split(",") if m.strip())
    try:
        settings = EvaluateSettings(n_theta=args.n_theta, methods=methods, start=args.start, trim=args.trim)
    except ValueError as exc:
        raise UsageError(f"--methods: {exc}") from None
    if args.n_theta < 16:
        raise UsageError(f"--n-theta {args.n_theta}: need at least 16 (1024 recommended)")
    _check_folder(args.out, "--out")
    _check_folder(args.joints_out, "--joints-out")
    leg = leg_of(args.leg)
    net = paper = None
    try:
        if any(m.startswith("eiknn") for m in methods):
            net = load_model(args.model, leg, any_leg=True)
        if any(m.startswith("paper_eiknn") for m in methods):
            paper = load_paper_model(args.paper_model, leg, any_leg=True)
    except ModelFileError as exc:
        raise UsageError(str(exc)) from None
    for flag, model in (("--model", net), ("--paper-model", paper)):
        if model is not None and model.trained_leg != leg.digest():
            print(f"hil evaluate: warning: the {flag} network was trained on leg {model.trained_leg}, it is scored "
                  f"on {leg.digest()}", file=sys.stderr)
    trajectories = _trajectories(args, leg)
    for foot in trajectories:
        try:
            if net is not None:
                check_preview(net, foot)
        except ValueError as exc:
            raise UsageError(str(exc)) from None

    evaluations = []
    for foot in trajectories:
        print(f"evaluating {foot.name} ({foot.duration:.2f} s, {len(foot)} samples)", file=sys.stderr)
        evaluations.append(evaluate(foot, net, settings, leg, paper=paper))

    stages: list[tuple[Path, Path]] = []
    try:
        if args.joints_out is not None:
            staging = _stage(args.joints_out)
            stages.append((staging, args.joints_out))
            for ev in evaluations:
                for method, run in ev.runs.items():
                    (staging / f"{ev.foot.name}_{method}.csv").write_text(_joint_csv(run.joint.theta, ev.foot.t))
        if args.out is not None:
            from hil.offline.plots import energy_bars_figure, evaluation_figures

            staging = _stage(args.out)
            stages.append((staging, args.out))
            (staging / "results.md").write_text(results_markdown(evaluations), encoding="utf-8")
            (staging / "results.json").write_text(json.dumps(_report(evaluations, args, leg), indent=1))
            for ev in evaluations:
                evaluation_figures(ev, staging)
            energy_bars_figure(evaluations, staging / "energy_bars.png")
        for staging, target in stages:
            _publish(staging, target)
    finally:
        for staging, _ in stages:
            shutil.rmtree(staging, ignore_errors=True)

    if args.json:
        print(json.dumps(_report(evaluations, args, leg)))
    else:
        print(results_markdown(evaluations))
    return 0


def _report(evaluations: list[Evaluation], args: argparse.Namespace, leg: Leg) -> dict[str, Any]:
    model = str(args.model) if args.model is not None else "shipped default"
    paper = str(args.paper_model) if args.paper_model is not None else "shipped paper model"
    return _json_safe({"model": model, "paper_model": paper, "n_theta": args.n_theta,
                       "leg": leg_provenance(args.leg, leg),
                       "trajectories": [ev.as_dict() for ev in evaluations]})
