"""PNG figures of an evaluation (matplotlib, Agg backend; no display needed).

- tracking: desired vs actual foot path per method, and the foot error over time;
- energy: cumulative model-P loss energy over time per method (like the paper's Figures 19/21/24);
- joints: θ1, θ2, θ3 over time per method (Figures 22-23).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hil.leg import kinematics
from hil.leg.params import DEG
from hil.offline.evaluate import Evaluation

STYLE = {
    "eiknn": ("tab:red", "-"),
    "eiknn_exact": ("tab:orange", "-"),
    "dp": ("black", "--"),
    "geometric": ("tab:blue", "-"),
    "dls": ("tab:green", "-"),
    "dls_clik": ("tab:olive", ":"),
    "gradient_projection": ("tab:purple", "-."),
    "least_power": ("tab:brown", "--"),
}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _style(method: str) -> dict[str, str]:
    color, line = STYLE.get(method, ("gray", "-"))
    return {"color": color, "linestyle": line}


def tracking_figure(evaluation: Evaluation, path: Path) -> Path:
    plt = _pyplot()
    foot = evaluation.foot
    fig, (ax, ax_err) = plt.subplots(1, 2, figsize=(11, 4.5))
    ax.plot(foot.X[:, 0], foot.X[:, 1], color="lightgray", linewidth=6, label="desired")
    for method, run in evaluation.runs.items():
        theta = run.joint.theta
        if not np.all(np.isfinite(theta)):
            continue
        X = kinematics.foot_position(theta)
        ax.plot(X[:, 0], X[:, 1], linewidth=1, label=method, **_style(method))
        err = np.linalg.norm(X - foot.X, axis=1)
        ax_err.semilogy(foot.t, np.maximum(err, 1e-12) * 1e3, linewidth=1, label=method, **_style(method))
    ax.set(xlabel="x (m)", ylabel="y (m)", title=f"{foot.name}: foot path")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=7)
    ax_err.set(xlabel="t (s)", ylabel="|FK(θ) − X_d| (mm)", title="foot error", ylim=(1e-9, None))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def energy_figure(evaluation: Evaluation, path: Path) -> Path:
    plt = _pyplot()
    foot = evaluation.foot
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for method, run in evaluation.runs.items():
        if run.cumulative_energy_P is None:
            continue
        marker = "" if run.score.within_limits else " (out of limits)"
        ax.plot(foot.t, run.cumulative_energy_P, label=f"{method}{marker}", **_style(method))
    ax.set(xlabel="t (s)", ylabel="cumulative loss energy, model P (J)", title=f"{foot.name}: energy")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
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
        for method, run in evaluation.runs.items():
            ax.plot(foot.t, run.joint.theta[:, i] / DEG, linewidth=1, label=method, **_style(method))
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


def evaluation_figures(evaluation: Evaluation, folder: Path) -> list[Path]:
    """The three figures of one trajectory, named ``<trajectory>_{tracking,energy,joints}.png``."""
    stem = folder / evaluation.foot.name
    return [
        tracking_figure(evaluation, stem.with_name(f"{stem.name}_tracking.png")),
        energy_figure(evaluation, stem.with_name(f"{stem.name}_energy.png")),
        joints_figure(evaluation, stem.with_name(f"{stem.name}_joints.png")),
    ]
