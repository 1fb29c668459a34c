"""BENCHMARKS.md from one ``hil bench`` result: the machine, the command, the figures beside the anchors, and where
the time of a cycle goes."""

from __future__ import annotations

import os
import platform
from pathlib import Path
from typing import Any

import numpy as np

from hil.bench.anchors import PAPER_RATE_HZ, ROS2_CONTROL_DEFAULT_HZ
from hil.bench.loop import bare_miss_pct
from hil.service.pacing import excess_misses_hold

# issue 12: 1 kHz with < 0.1 % misses, compute p99 ≤ 300 µs, frame in → command out p99 ≤ 1 ms (aim 300 µs); the
# misses, since issue 23, beyond the bare loop's in the same run (what the machine alone misses)
AIM = {"rate_hz": 1000.0, "miss_pct": 0.1, "latency_p99_us": 1000.0, "compute_p99_us": 300.0}


def machine() -> dict[str, Any]:
    """What the figures were measured on: CPU, cores this process may use, kernel, Python, load."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    return {"cpu": cpu, "cores": len(os.sched_getaffinity(0)), "kernel": platform.release(),
            "python": platform.python_version(), "numpy": np.__version__,
            "load_average": [round(x, 2) for x in os.getloadavg()]}  # fmt: skip


def _f(value: Any, digits: int = 1) -> str:
    if value is None:
        return "—"
    if isinstance(value, float):
        return f"{value:,.{digits}f}"
    return str(value)


def _get(d: dict[str, Any], *path: str) -> Any:
    for key in path:
        if not isinstance(d, dict) or key not in d:
            return None
        d = d[key]
    return d


def verdict(result: dict[str, Any]) -> dict[str, Any]:
    """Is the aim (1 kHz, < 0.1 % misses, p99 latency ≤ 1 ms, compute p99 ≤ 300 µs) reached at 1 kHz?"""
    entry = next((e for e in result.get("loop", []) if e["rate_hz"] == AIM["rate_hz"] and "error" not in e), None)
    if entry is None:
        return {"measured": False}
    checks = {"deadline_miss_pct": excess_misses_hold(entry["deadline_miss_pct"], bare_miss_pct(entry)),
              "latency_p99_us": entry["latency_us"]["p99"] <= AIM["latency_p99_us"],
              "compute_p99_us": entry["compute_us"]["p99"] <= AIM["compute_p99_us"]}  # fmt: skip
    return {"measured": True, "reached": all(checks.values()), "checks": checks}


def feedback_pairs(result: dict[str, Any]) -> list[tuple[dict[str, Any] | None, dict[str, Any], float | None]]:
    """Per rate measured with the feedback trigger: (the clock entry of the same rate or None, the feedback entry,
    frame-in → command-out p50 of the clock over the feedback's, None without both)."""
    clock = {e["rate_hz"]: e for e in result["loop"] if "error" not in e}
    pairs = []
    for f in result.get("loop_feedback", []):
        if "error" in f:
            continue
        c = clock.get(f["rate_hz"])
        gain = c["latency_us"]["p50"] / f["latency_us"]["p50"] if c is not None and f["latency_us"]["p50"] > 0 else None
        pairs.append((c, f, gain))
    return pairs


def _feedback_section(result: dict[str, Any]) -> list[str]:
    """The same loop with each cycle started by the feedback frame, beside the clock-paced rows of this run."""
    pairs = feedback_pairs(result)
    if not pairs:
        return []
    lines = ["### Cycle started by the feedback frame (`control.trigger = \"feedback\"`), beside the clock", "",
             "Same run, same settings; the cycle waits for the displacement frame (at most half a period past its "
             "deadline) instead of sleeping to the deadline.", "",
             "| rate Hz | trigger | achieved Hz | misses % | latency p50 / p99 µs | compute p50 µs | cycles started by "
             "a frame % | state | latency p50 clock / feedback |", "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for c, f, gain in pairs:
        for e, name in ((c, "clock"), (f, "feedback")):
            if e is None:
                continue
            lat = e["latency_us"]
            ratio = f"{gain:.2f}×" if name == "feedback" and gain is not None else ""
            lines.append(f"| {e['rate_hz']:g} | {name} | {_f(e['achieved_hz'])} | {_f(e['deadline_miss_pct'], 3)} | "
                         f"{_f(lat['p50'])} / {_f(lat['p99'])} | {_f(e['compute_us']['p50'])} | "
                         f"{_f(e.get('triggered_pct', 0.0))} | {e['state']}"
                         f"{' (' + e['fault'] + ')' if e['fault'] else ''} | {ratio} |")  # fmt: skip
    return [*lines, ""]


def _platform_section(result: dict[str, Any]) -> list[str]:
    """The floor under the loop's miss figures: how often the machine took a CPU from a thread spinning alone."""
    entries = result.get("platform") or []
    if not entries:
        return []
    lines = ["## The machine's own interruptions (`python -m hil.bench.platform`)", "",
             "One thread pinned to each CPU in turn spins on the clock and counts every gap between two reads: "
             "nothing of ours runs meanwhile, so each gap is an interrupt, another task or the hypervisor (steal). "
             "A cycle that meets a gap longer than its slack misses its deadline whatever its own code costs.", "",
             "| CPU | spun s | gaps > 0.1 ms | > 1 ms | > 5 ms | longest ms | time lost % | steal ms |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for e in entries:
        lines.append(f"| {e['cpu']} | {e['seconds']:g} | {e['gaps']} | {e['gaps_over_1ms']} | {e['gaps_over_5ms']} | "
                     f"{e['max_gap_ms']:g} | {e['lost_pct']:g} | {_f(e['steal_ms'])} |")  # fmt: skip
    return [*lines, ""]


KEPT = "<!-- written by other benchmarks (each names its command); hil bench keeps what follows -->"


def kept_sections(path: Path) -> str:
    """What follows the KEPT marker in the current file (other benchmarks' sections), to write back after ours."""
    try:
        text = path.read_text()
    except OSError:
        return ""
    at = text.find(KEPT)
    return "" if at < 0 else "\n" + text[at:]


def markdown(result: dict[str, Any], command: str, closing_note: str) -> str:
    m, comp = result["machine"], result["components"]
    lines = ["# Benchmarks", "",
             "Written by `hil bench` (measured on this machine; rerun it to refresh). Benchmarks are not tests: the "
             "test suite asserts no timing.", "",
             f"- Command: `{command}` ({result['elapsed_s']:.0f} s)",
             f"- Machine: {m['cpu']}, {m['cores']} cores, Linux {m['kernel']}, Python {m['python']}, numpy "
             f"{m['numpy']}; load average {m['load_average']} at the start, {result['machine_end']['load_average']} "
             "at the end (a shared machine: figures are medians of repeated runs where stated, and noisy)", ""]

    lines += _platform_section(result)
    lines += ["## Control loop across processes", ""]
    if "not_measured" in result.get("loop_status", {}):
        lines += [f"Not measured: {result['loop_status']['not_measured']}", ""]
    else:
        lines += [f"firmware-sim and `hil run` as two processes on python-can `udp_multicast` inside a private network "
                  f"namespace (nothing leaves the machine), the rig's frame rate = the control rate, "
                  f"{result['loop_seconds']:g} s armed per run, median of {result['loop_repeats']} run(s) per rate. "
                  "Latency: kernel receive time of the newest feedback frame → the command sent. Compute: drain, "
                  "cycle, send and publish of one cycle.", "",
                  "Bare loop: the same deadline grid with no work in it, on the cycle thread's CPU and priority, "
                  "beside the rig, just before the service in each run (`python -m hil.service.pacing`): its misses "
                  "are the machine's.", "",
                  "| rate Hz | achieved Hz | misses % (runs) | bare loop misses % | latency p50 / p99 / max µs | "
                  "compute p50 / p99 µs | state |", "|---|---|---|---|---|---|---|"]  # fmt: skip
        for e in result["loop"]:
            if "error" in e:
                lines.append(f"| {e['rate_hz']:g} | failed: {e['error'][-200:]!r} | | | | | |")
                continue
            lat, cpu = e["latency_us"], e["compute_us"]
            lines.append(f"| {e['rate_hz']:g} | {_f(e['achieved_hz'])} | {_f(e['deadline_miss_pct'], 3)} "
                         f"({', '.join(_f(x, 2) for x in e['deadline_miss_pct_runs'])}) | "
                         f"{_f(_get(e, 'bare', 'miss_pct'), 3)} | "
                         f"{_f(lat['p50'])} / {_f(lat['p99'])} / {_f(lat['max'])} | {_f(cpu['p50'])} / "
                         f"{_f(cpu['p99'])} | {e['state']}{' (' + e['fault'] + ')' if e['fault'] else ''} |")
        claims = [e["realtime"] for e in result["loop"] if e.get("realtime")]
        if claims:
            c = claims[0]
            got = (f"CPU(s) {c['cpus']}, SCHED_FIFO priority {c['priority']}" if c["policy"] == "fifo"
                   else f"CPU(s) {c['cpus']}, normal scheduling")  # fmt: skip
            refused = "; ".join(sorted({r for c in claims for r in c["refused"]}))
            lines += ["", f"Service cycle thread: {got}" + (f" (refused: {refused})" if refused else "") + "."]
        rigs = [e["rig_realtime"] for e in result["loop"] if e.get("rig_realtime")]
        if rigs:
            c, refused = rigs[0], "; ".join(sorted({r for c in rigs for r in c["refused"]}))
            share = ", ".join(f"{e['rate_hz']:g} Hz {e['rig_realtime']['cpu_pct']:g} %" for e in result["loop"]
                              if "cpu_pct" in (e.get("rig_realtime") or {}))  # fmt: skip
            lines += ["", f"Simulated rig process: CPU(s) {c['cpus']}, "
                      + (f"SCHED_FIFO priority {c['priority']}" if c["policy"] == "fifo" else "normal scheduling")
                      + (f" (refused: {refused})" if refused else "")
                      + (f"; its share of that CPU while the service ran: {share}" if share else "") + "."]
        mr = result["max_rate"]
        lines += ["", f"Highest rate whose deadline misses exceed the bare loop's by < {mr['miss_margin_pct']:g} % "
                  f"(and ≥ 99 % of the cycles, no fault): **{_f(mr['max_rate_hz'], 0)} Hz**"
                  + (f" (first failing: {_f(mr['first_failing_hz'], 0)} Hz)" if mr["first_failing_hz"] else "")
                  + (f"; bisection runs: {mr['refined']}" if mr["refined"] else ""), ""]  # fmt: skip
        lines += _feedback_section(result)
        lines += ["### Where a cycle's time goes (p50 / p99 µs per stage)", ""]
        ran = [e for e in result["loop"] if "error" not in e]
        stages = list(ran[0]["stages_us"]) if ran else []
        lines += ["| stage | " + " | ".join(f"{e['rate_hz']:g} Hz" for e in ran) + " |", "|---|" + "---|" * len(ran)]
        for s in stages:
            lines.append(f"| {s} | " + " | ".join(
                f"{_f(_get(e, 'stages_us', s, 'p50'))} / {_f(_get(e, 'stages_us', s, 'p99'))}" for e in ran) + " |")
        lines.append("| own frames received per cycle (udp_multicast echo, unknown_id) | " + " | ".join(
            _f((e.get("own_frames_received") or 0) / max(e["cycles"], 1), 2) for e in ran) + " |")
        lines.append("")

    inf, dp, plant = comp["inference"], comp["dp"], comp["plant"]
    mcap, zen, can = comp["mcap"], comp["zenoh"], result["can"]
    loop_1k = next((e for e in result.get("loop", []) if e["rate_hz"] == 1000.0 and "error" not in e), None)
    lines += ["## Figures beside the anchors", "", "| figure | measured | anchor |", "|---|---|---|"]
    lines += [
        f"| control rate | {_f(_get(result, 'max_rate', 'max_rate_hz'), 0)} Hz highest whose misses exceed the bare "
        "loop's by < 0.1 % | "
        f"paper: {PAPER_RATE_HZ:g} Hz; ros2_control default: {ROS2_CONTROL_DEFAULT_HZ:g} Hz; aim: 1,000 Hz |",
        f"| CAN bus | {can['frames_per_cycle']} frames per cycle ({', '.join(can['per_cycle_frames'])}) + "
        f"{can['fixed_frames_per_s']:g} frames/s heartbeat and status: {can['load_at_1khz_pct']:g} % of the bus at "
        f"1 kHz | classic CAN 1 Mbit/s ≈ {can['bus_frames_per_s']:,} frames/s → at most "
        f"{can['max_rate_hz']:,} Hz |",
        f"| frame in → command out p99 (1 kHz) | {_f(_get(loop_1k or {}, 'latency_us', 'p99'))} µs | "
        "aim ≤ 1,000 µs (300 µs) |",
        f"| compute per cycle p50 / p99 (1 kHz) | {_f(_get(loop_1k or {}, 'compute_us', 'p50'))} / "
        f"{_f(_get(loop_1k or {}, 'compute_us', 'p99'))} µs | aim p99 ≤ 300 µs |",
    ]  # fmt: skip
    if "not_measured" in inf:
        lines.append(f"| single-sample inference | not measured: {inf['not_measured']} | — |")
    else:
        lines += [
            f"| inference, shipped (`EiknnSolver.step`, compiled) | exact {_f(inf['step_exact']['median_us'], 2)} µs, "
            f"network {_f(inf['step_network']['median_us'], 2)} µs median | torch eager "
            f"{_f(inf['torch_eager']['median_us'], 2)} µs, numpy {_f(inf['numpy_predict']['median_us'], 2)} µs "
            "(same weights) |",
            f"| label generation / training (recorded when the shipped model was made) | "
            f"{inf['label_generation']['seconds']:g} s for {inf['label_generation']['trajectories']} trajectories "
            f"({inf['label_generation']['samples']} samples) / {_f(inf['training_s'])} s, "
            f"{inf['training_epochs']} epochs | — |",
        ]  # fmt: skip
    if "not_measured" in dp:
        lines.append(f"| DP per trajectory | not measured: {dp['not_measured']} | — |")
    else:
        sizes = [k.split("_")[2] for k in dp if k.startswith("n_theta_") and k.endswith("_s") and "cpu" not in k]
        lines.append("| DP per 2 s trajectory (N = 125) | " + ", ".join(
            f"N_θ {n}: {_f(dp[f'n_theta_{n}_s'], 3)} s" for n in sizes) + f" ({dp['threads']:g} threads) | — |")
        if "planner_line_s_per_s" in dp:
            line, gait = _f(dp["planner_line_s_per_s"], 3), _f(dp["planner_gait_cyclic_s_per_s"], 3)
            lines.append(f"| DP planner (`control.planner = \"dp\"`), planning time per second of path | S1T1 line "
                         f"{line} s, gait (cyclic) {gait} s | — |")  # fmt: skip
    if "not_measured" not in plant:
        lines.append(f"| plant real-time factor | plant {_f(plant['plant_realtime_factor'])}×, whole rig "
                     f"{_f(plant['rig_realtime_factor'])}× ({plant['rig_us_per_1ms_period']:.0f} µs per 1 ms) | "
                     "> 1 is real time |")  # fmt: skip
    if "not_measured" not in mcap:
        lines.append(f"| MCAP write per cycle (7 records) | submit p50 {_f(mcap['submit_p50_us'], 2)} µs, p99 "
                     f"{_f(mcap['submit_p99_us'], 2)} µs per record on the cycle's thread → ≈ "
                     f"{_f(7 * mcap['submit_p50_us'], 1)} µs per cycle; {mcap['bytes_per_message']:.0f} B per record "
                     "on disk (writer thread) | — |")  # fmt: skip
    if "not_measured" not in zen:
        lines.append(f"| Zenoh publish per message | submit p50 {_f(zen['submit_p50_us'], 2)} µs, p99 "
                     f"{_f(zen['submit_p99_us'], 2)} µs (latest-value hand-off; the put runs on the publisher thread) "
                     "| — |")  # fmt: skip
    lines.append("")
    lines += ["## Parts in isolation", "", "| part | figures |", "|---|---|"]
    for name, figures in comp.items():
        flat = {k: v for k, v in figures.items() if not isinstance(v, dict)}
        lines.append(f"| {name} | " + ", ".join(f"{k} {_f(v, 2)}" for k, v in flat.items()) + " |")
    lines += ["", "## Verdict and closing note", "", closing_note, ""]
    return "\n".join(lines)
