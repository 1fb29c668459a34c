"""`hil report LOG.mcap [...] [--out DIR]`: summarise a service log and plot it.

Prints duration, cycles, messages per channel, energy per HDU, peak foot tracking error (and, apart from it, the
foot error of the approach to the path's start), timing percentiles and the faults/events; writes tracking.png,
energy.png, path_energy.png (the methods on the running path) and timing.png (:mod:`hil.service.report_plots`).
Works on unfinished (crashed) files: it reads every complete chunk. Several files (a
rotated run) are read as one log.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from hil.cli import UsageError
from hil.service.log_records import Log, column, foot_phases, load
from hil.service.mcap_log import is_finished
from hil.service.schemas import HDUS


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("logs", nargs="+", type=Path, metavar="LOG.mcap", help="log file(s) of one run")
    parser.add_argument("--out", type=Path, metavar="DIR",
                        help="folder for the plots (default: <first log>_report next to it)")
    parser.add_argument("--no-plots", action="store_true", help="print the summary only")


def _foot_error(foot: list[tuple[int, dict[str, Any]]], t0: int) -> dict[str, Any]:
    error = np.linalg.norm(column(foot, "desired") - column(foot, "actual"), axis=1)
    finite = np.isfinite(error).any()
    worst = int(np.nanargmax(error)) if finite else 0
    return {"peak": float(np.nanmax(error)) * 1e3 if finite else float("nan"),
            "rms": float(np.sqrt(np.nanmean(error**2))) * 1e3 if finite else float("nan"),
            "peak_at_s": (foot[worst][0] - t0) / 1e9, "cycles": len(foot)}


def summarise(log: Log) -> dict[str, Any]:
    """The figures of a log: pure, values in and values out."""
    times = [t for records in log.values() for t, _ in records]
    summary: dict[str, Any] = {"messages": {ch: len(r) for ch, r in sorted(log.items())},
                               "duration_s": (max(times) - min(times)) / 1e9 if times else 0.0}
    cycles = [r["cycle"] for records in log.values() for _, r in records if isinstance(r.get("cycle"), int)]
    summary["cycles"] = max(cycles) - min(cycles) + 1 if cycles else len(log.get("/timing", []))
    if energy := log.get("/energy"):
        first, last = energy[0][1], energy[-1][1]

        def gained(key: str) -> np.ndarray:
            return np.asarray(last[key], dtype=float) - np.asarray(first[key], dtype=float)

        loss = {k: gained(k) for k in ("e_valve", "e_pipe", "e_fric")}
        # logs written before the drawn energy was accounted have no e_drawn: NaN, printed as such
        drawn = gained("e_drawn") if "e_drawn" in first and "e_drawn" in last else np.full(3, np.nan)
        summary["energy_J"] = {hdu: {"valve": loss["e_valve"][i], "pipe": loss["e_pipe"][i],
                                     "friction": loss["e_fric"][i], "loss": sum(v[i] for v in loss.values()),
                                     "hydraulic_measured": gained("e_hyd_meas")[i], "drawn": float(drawn[i])}
                               for i, hdu in enumerate(HDUS)}  # fmt: skip
    if foot := log.get("/foot"):
        approach_mask, tracking_mask = foot_phases(foot)
        tracking = [rec for rec, keep in zip(foot, tracking_mask, strict=True) if keep]
        approach = [rec for rec, keep in zip(foot, approach_mask, strict=True) if keep]
        for key, records in (("tracking_mm", tracking), ("approach_mm", approach)):
            if records:
                summary[key] = _foot_error(records, min(times))
    if timing := log.get("/timing"):
        summary["timing_us"] = {
            field: {"p50": float(np.nanpercentile(column(timing, field), 50)),
                    "p99": float(np.nanpercentile(column(timing, field), 99)),
                    "max": float(np.nanmax(column(timing, field)))}
            for field in ("period_us", "jitter_us", "compute_us")}
        summary["overruns"] = int(np.nanmax(column(timing, "overruns")))
    events = log.get("/events", [])
    summary["events"] = [((t - min(times)) / 1e9, r.get("kind", "?"), r.get("text", "")) for t, r in events]
    summary["faults"] = sorted({r["fault"] for _, r in log.get("/health", []) if r.get("fault")}
                               | {text for _, kind, text in summary["events"] if kind == "fault"})
    return summary


def format_summary(summary: dict[str, Any], unfinished: list[Path]) -> str:
    lines = [f"duration {summary['duration_s']:.3f} s, {summary['cycles']} cycles"]
    lines += [f"unfinished file (read up to its last complete chunk): {p}" for p in unfinished]
    lines.append("messages: " + ", ".join(f"{ch} {n}" for ch, n in summary["messages"].items()))
    if "energy_J" in summary:
        lines.append("energy [J]   valve    pipe  friction  loss (model P)  hydraulic (measured)  drawn from supply")
        for hdu, e in summary["energy_J"].items():
            lines.append(f"  {hdu:<6} {e['valve']:8.3f} {e['pipe']:7.3f} {e['friction']:9.3f} {e['loss']:15.3f}"
                         f" {e['hydraulic_measured']:21.3f} {e['drawn']:18.3f}")
        total = sum(e["loss"] for e in summary["energy_J"].values())
        drawn = sum(e["drawn"] for e in summary["energy_J"].values())
        lines.append(f"  total loss {total:.3f} J, drawn from the supply {drawn:.3f} J")
    for key, what in (("tracking_mm", "foot tracking error"), ("approach_mm", "approach to the path's start")):
        if key in summary:
            tr = summary[key]
            lines.append(f"{what} ({tr['cycles']} cycles): peak {tr['peak']:.3f} mm at {tr['peak_at_s']:.3f} s, "
                         f"rms {tr['rms']:.3f} mm")
    if "timing_us" in summary:
        for field, q in summary["timing_us"].items():
            lines.append(f"{field.removesuffix('_us'):<8} p50 {q['p50']:9.1f} us  p99 {q['p99']:9.1f} us  "
                         f"max {q['max']:9.1f} us")
        lines.append(f"overruns {summary['overruns']}")
    lines.append(f"faults: {'; '.join(summary['faults']) if summary['faults'] else 'none'}")
    lines.append(f"events: {len(summary['events'])}")
    lines += [f"  {t:9.3f} s  {kind:<10} {text}" for t, kind, text in summary["events"][:50]]
    if len(summary["events"]) > 50:
        lines.append(f"  ... {len(summary['events']) - 50} more")
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    log = load(args.logs)
    if not any(log.values()):
        raise UsageError(f"{', '.join(map(str, args.logs))}: no complete chunk with messages (a crash in the first "
                         "second of a run leaves nothing to read)")
    print(format_summary(summarise(log), [p for p in args.logs if not is_finished(p)]))
    if not args.no_plots:
        out = args.out or args.logs[0].with_name(args.logs[0].stem + "_report")
        from hil.service.report_plots import plot  # matplotlib only when plotting

        for path in plot(log, out):
            print(f"wrote {path}")
    return 0
