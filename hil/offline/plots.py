"""PNG figures of an evaluation (matplotlib, Agg backend; no display needed).

- tracking: desired vs actual foot path per method, and the foot error over time;
- energy: cumulative model-P loss energy over time per method (like the paper's Figures 19/21/24), and beside it the
  energy of each method within the limits as sorted bars;
- joints: θ1, θ2, θ3 over time per method (Figures 22-23);
- energy_bars.png: the bars of every trajectory of the run, one panel each.

Every method keeps its colour, style and legend position in all of them (:mod:`hil.offline.method_styles`): EIKNN in
exact closure and the DP on top and thicker, methods outside the limits faded and labelled so.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hil.leg import kinematics
from hil.leg.params import DEG
from hil.offline.evaluate import Evaluation
from hil.offline.method_styles import bar_entries, draw_energy_bars, line_kwargs, ordered


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _methods(evaluation: Evaluation) -> list[tuple[str, bool]]:
    """(method, within limits) in the legend order."""
    return [(m, evaluation.runs[m].score.within_limits) for m in ordered(evaluation.runs)]


def tracking_figure(evaluation: Evaluation, path: Path) -> Path:
    plt = _pyplot()
    foot = evaluation.foot
    fig, (ax, ax_err) = plt.subplots(1, 2, figsize=(11, 4.5))
    ax.plot(foot.X[:, 0], foot.X[:, 1], color="lightgray", linewidth=6, label="desired", zorder=1)
    for method, within in _methods(evaluation):
        theta = evaluation.runs[method].joint.theta
        if not np.all(np.isfinite(theta)):
            continue
        X = kinematics.foot_position(theta)
        ax.plot(X[:, 0], X[:, 1], **line_kwargs(method, within))
        err = np.linalg.norm(X - foot.X, axis=1)
        ax_err.semilogy(foot.t, np.maximum(err, 1e-12) * 1e3, **line_kwargs(method, within))
    ax.set(xlabel="x (m)", ylabel="y (m)", title=f"{foot.name}: foot path")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=7)
    ax_err.set(xlabel="t (s)", ylabel="|FK(θ) − X_d| (mm)", title="foot error", ylim=(1e-9, None))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _bars(evaluation: Evaluation) -> tuple[list[tuple[str, float]], list[str]]:
    """The bar chart's entries and the methods it leaves out."""
    runs = evaluation.runs
    energies = {m: r.score.energy_J["model_P"] for m, r in runs.items()}
    within = {m: r.score.within_limits for m, r in runs.items()}
    entries = bar_entries(energies, within)
    shown = {m for m, _ in entries}
    return entries, [m for m in runs if m not in shown]


def energy_figure(evaluation: Evaluation, path: Path) -> Path:
    plt = _pyplot()
    foot = evaluation.foot
    fig, (ax, ax_bars) = plt.subplots(1, 2, figsize=(12, 4.8), gridspec_kw={"width_ratios": (1.6, 1.0)})
    for method, within in _methods(evaluation):
        run = evaluation.runs[method]
        if run.cumulative_energy_P is None:
            continue
        ax.plot(foot.t, run.cumulative_energy_P, **line_kwargs(method, within))
    ax.set(xlabel="t (s)", ylabel="cumulative loss energy, model P (J)", title=f"{foot.name}: energy")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    entries, left_out = _bars(evaluation)
    draw_energy_bars(ax_bars, entries, "within the limits, lowest first", left_out)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def joints_figure(evaluation: Evaluation, path: Path) -> Path:
    plt = _pyplot()
    foot = evaluation.foot
    fig, axes = plt.subplots(3, 1, figsize=(7, 7.5), sharex=True)
    lo, hi = kinematics.joint_limits()
    for i, (ax, name) in enumerate(zip(axes, ("θ1 hip", "θ2 knee", "θ3 ankle"), strict=True)):
        for method, within in _methods(evaluation):
            ax.plot(foot.t, evaluation.runs[method].joint.theta[:, i] / DEG, **line_kwargs(method, within))
        for bound in (lo[i], hi[i]):
            ax.axhline(bound / DEG, color="gray", linewidth=0.5)
        ax.set_ylabel(f"{name} (deg)")
    axes[0].set_title(f"{foot.name}: joint positions")
    axes[0].legend(fontsize=7, ncol=2)
    axes[-1].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def energy_bars_figure(evaluations: list[Evaluation], path: Path) -> Path:
    """One panel per trajectory: the methods within the limits, sorted by model-P energy."""
    plt = _pyplot()
    cols = min(4, len(evaluations))
    rows = math.ceil(len(evaluations) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.6 * rows), squeeze=False)
    for ax, evaluation in zip(axes.flat, evaluations, strict=False):
        entries, left_out = _bars(evaluation)
        draw_energy_bars(ax, entries, evaluation.foot.name, left_out)
    for ax in list(axes.flat)[len(evaluations):]:
        ax.set_visible(False)
    fig.suptitle("model-P energy per method, within the limits only, lowest first (bold: EIKNN exact and the DP)",
                 fontsize=10)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def evaluation_figures(evaluation: Evaluation, folder: Path) -> list[Path]:
    """The three figures of one trajectory, named ``<trajectory>_{tracking,energy,joints}.png``."""
    stem = folder / evaluation.foot.name
    return [
        tracking_figure(evaluation, stem.with_name(f"{stem.name}_tracking.png")),
        energy_figure(evaluation, stem.with_name(f"{stem.name}_energy.png")),
        joints_figure(evaluation, stem.with_name(f"{stem.name}_joints.png")),
    ]
