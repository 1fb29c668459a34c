"""The PNG plots of `hil report` (matplotlib, Agg): tracking.png, energy.png, path_energy.png, timing.png.

tracking.png keeps the approach apart from the tracking, as the report's text does: the foot's x and y against the
desired path only while commanded (while the service holds, "desired" is the path's start, hundreds of mm away: that
was a 320 mm spike at t = 0 which set the scale), the approach's foot error in its own panel, and the tracking error in
one of its own, scaled to it. path_energy.png draws the methods' model-P energy on the running path (/energy's
``path_model_P``) in the styles of `hil evaluate`'s figures (:mod:`hil.offline.method_styles`), with the bars of what
each spent by the end.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hil.offline.method_styles import bar_entries, draw_energy_bars, line_kwargs, ordered
from hil.service.log_records import Log, Records, column, foot_phases, times
from hil.service.schemas import HDUS


def _shade(ax: Any, t: np.ndarray, mask: np.ndarray, **kwargs: Any) -> None:
    """Shade the time spans where ``mask`` holds."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(int), [0]))))
    for start, end in zip(edges[::2], edges[1::2], strict=True):
        ax.axvspan(t[start], t[end - 1], linewidth=0, **kwargs)


def _error_panel(ax: Any, t: np.ndarray, error_mm: np.ndarray, mask: np.ndarray, what: str, color: str) -> None:
    shown = np.where(mask, error_mm, np.nan)
    ax.plot(t, shown, color=color, linewidth=0.9)
    if np.isfinite(shown).any():
        k = int(np.nanargmax(shown))
        ax.plot(t[k], shown[k], "o", color=color, markersize=4)
        ax.annotate(f"peak {shown[k]:.3f} mm", (t[k], shown[k]), textcoords="offset points", xytext=(6, -10),
                    fontsize=8)  # fmt: skip
        ax.set_ylim(0.0, 1.15 * float(np.nanmax(shown)) or 1.0)
    else:
        ax.text(0.5, 0.5, f"no {what} in this log", transform=ax.transAxes, ha="center", fontsize=8)
    ax.set_ylabel(f"{what}\nerror [mm]")
    ax.grid(alpha=0.3)


def tracking_plot(foot: Records, t0: int, path: Path) -> Path:
    plt = _pyplot()
    t, d, a = times(foot, t0), column(foot, "desired"), column(foot, "actual")
    approach, tracking = foot_phases(foot)
    commanded = approach | tracking
    error_mm = np.linalg.norm(d - a, axis=1) * 1e3
    fig, axes = plt.subplots(4, 1, sharex=True, figsize=(9, 9), gridspec_kw={"height_ratios": (1.2, 1.2, 1, 1)})
    for i, name in enumerate("xy"):
        ax = axes[i]
        _shade(ax, t, approach, color="tab:blue", alpha=0.08, label="approach to the start")
        _shade(ax, t, tracking, color="tab:green", alpha=0.08, label="tracking")
        ax.plot(t, np.where(commanded, d[:, i], np.nan) * 1e3, label="desired (while commanded)", color="tab:gray",
                linewidth=2.5, alpha=0.6)  # fmt: skip
        ax.plot(t, a[:, i] * 1e3, label="actual", color="tab:red", linewidth=0.9)
        ax.set_ylabel(f"foot {name} [mm]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=7)
    _error_panel(axes[2], t, error_mm, approach, "approach", "tab:blue")
    _error_panel(axes[3], t, error_mm, tracking, "tracking", "tab:green")
    axes[3].set_xlabel("time [s]")
    axes[0].set_title("foot: desired and actual; the approach and the tracking apart", fontsize=10)
    return _save(fig, path)


def energy_plot(energy: Records, t0: int, path: Path) -> Path:
    plt = _pyplot()
    t = times(energy, t0)
    loss = column(energy, "e_valve") + column(energy, "e_pipe") + column(energy, "e_fric")
    panels = [(loss, "loss energy, model P [J]"), (column(energy, "e_hyd_meas"), "hydraulic energy, measured [J]")]
    if any("e_drawn" in r for _, r in energy):  # older logs have none
        panels.append((column(energy, "e_drawn"), "drawn from the supply [J]"))
    fig, axes = plt.subplots(len(panels), 1, sharex=True, figsize=(9, 2.6 * len(panels) + 1))
    for ax, (values, what) in zip(axes, panels, strict=True):
        for i, hdu in enumerate(HDUS):
            ax.plot(t, values[:, i] - values[0, i], label=hdu)
        ax.set_ylabel(what)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    axes[0].legend(loc="upper left")
    return _save(fig, path)


def path_energy_plot(energy: Records, t0: int, path: Path) -> Path | None:
    """Each method's model-P energy along the running path (null at the end: it leaves the limits); None when the
    log has no path_model_P."""
    live = [(t, r) for t, r in energy if isinstance(r.get("path_model_P"), dict)]
    if not live:
        return None
    plt = _pyplot()
    last = live[-1][1]["path_model_P"]
    methods = ordered({m for _, r in live for m in r["path_model_P"]})
    within = {m: last.get(m) is not None for m in methods}
    path_t = np.array([r.get("path_t", np.nan) for _, r in live], dtype=float)
    fig, (ax, ax_bars) = plt.subplots(1, 2, figsize=(12, 4.6), gridspec_kw={"width_ratios": (1.6, 1.0)})
    for m in methods:
        values = np.array([np.nan if r["path_model_P"].get(m) is None else r["path_model_P"][m] for _, r in live])
        ax.plot(path_t, values, **line_kwargs(m, within[m]))  # a method out of limits: an empty, faded entry
    ax.set(xlabel="time along the path [s]", ylabel="model-P energy on the path [J]",
           title="the methods on the running path")  # fmt: skip
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    entries = bar_entries({m: last.get(m) for m in methods}, within)
    draw_energy_bars(ax_bars, entries, "by the end, within the limits, lowest first",
                     [m for m in methods if not within[m]])  # fmt: skip
    return _save(fig, path)


def timing_plot(timing: Records, t0: int, path: Path) -> Path:
    plt = _pyplot()
    t = times(timing, t0)
    fig, axes = plt.subplots(2, 1, figsize=(9, 6))
    for field in ("period_us", "compute_us"):
        axes[0].plot(t, column(timing, field)[:, 0], label=field.removesuffix("_us"), linewidth=0.6)
        axes[1].hist(column(timing, field)[:, 0], bins=100, alpha=0.6, label=field.removesuffix("_us"))
    axes[0].set_xlabel("time [s]")
    axes[0].set_ylabel("[us]")
    axes[0].legend(loc="upper right")
    axes[1].set_xlabel("[us]")
    axes[1].set_yscale("log")
    axes[1].legend(loc="upper right")
    return _save(fig, path)


def plot(log: Log, out: Path) -> list[Path]:
    """tracking.png, energy.png, path_energy.png, timing.png (those the log has data for)."""
    out.mkdir(parents=True, exist_ok=True)
    t0 = min((r[0][0] for r in log.values() if r), default=0)
    written: list[Path] = []
    if foot := log.get("/foot"):
        written.append(tracking_plot(foot, t0, out / "tracking.png"))
    if energy := log.get("/energy"):
        written.append(energy_plot(energy, t0, out / "energy.png"))
        if (drawn := path_energy_plot(energy, t0, out / "path_energy.png")) is not None:
            written.append(drawn)
    if timing := log.get("/timing"):
        written.append(timing_plot(timing, t0, out / "timing.png"))
    return written


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
