"""The verdict of ops/rig-scenario: reads what the scenario left in its folder, checks it, prints the figures.

    python ops/rig_check.py check OUT    # in the VM, after the run: exit 0 when every check passed

The evidence: the service's --summary-json and stderr log, the MCAP file (read back: that is the validity check),
the telemetry lines the subscriber printed, firmware-sim's truth file and log, and the scenario's own times
(scenario.env: link down/up, exit statuses). :func:`assess` is pure: evidence in, figures and problems out.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

# The tracking bound, judged so that the guest's speed barely enters it: the peak distance of the measured foot from
# the path its setpoint has gone along so far (the polyline of the desired positions up to that cycle), in % of the
# path's peak-to-peak length, while active and tracking. The VM rig runs the loop at ~5-10 Hz over real CAN with the
# plant in slow motion (0.17-0.9x real time under TCG, varying within a run), so the leg lags its setpoint along the
# path by construction, by more the slower the guest: the time-aligned error (reported, per axis) was 4.7 % / 3.9 %
# of travel at f 0.45 and 14.3 % at f 0.46 in a slower hour, past a bound scaled by the run's mean factor (11.8 %).
# Behind its setpoint on the path is where a slowed rig is; off the path is a fault on any rig. How far behind is the
# lifecycle's (following_error, 50 mm in rig.toml: a fault); that the leg gets there, the settle at each path's start.
# What a slowed rig still adds off the path is the settle's transient at each start (the integrator wound up by the
# lag): with the scenario's 12 s passes on the simulated rig in slow motion (tests/test_rig_check.py) at most 1.65 /
# 2.93 / 4.1 % at 1 / 0.5 / 0.25x; in the guest at 0.17x (5.35 Hz, host load 7-9) 5.42 and 8.33 %, and 20-27 %
# time-aligned. So the bound is 5 % down to half speed and widens as 0.5 / f below it, at most 3x (15 % at 1/6).
# Precision is checked on the host (lockstep and real-time closed-loop tests: <= 1 % at 1 kHz, <= 8 % at 5 Hz).
PATH_BOUND_PCT = 5.0
FULL_SPEED_FACTOR = 0.5  # the rig's real-time factor down to which the bound holds as stated


def path_bound_pct(realtime_factor: float | None) -> float:
    """The path bound at the rig's measured real-time factor (None: as stated)."""
    if realtime_factor is None or not realtime_factor > 0:
        return PATH_BOUND_PCT
    return PATH_BOUND_PCT * min(3.0, max(1.0, FULL_SPEED_FACTOR / realtime_factor))


MIN_RATE_HZ = 5.0  # the paper's rate: the achieved control rate must not fall below it
MIN_TRACKED_S = 10.0  # at least this much of the trajectory followed before the link goes down
SAFE_STATE_WITHIN_S = 2.0  # link down → fault (can_error) in the log, at most ...
# ... or within this many of the run's own cycles (period + compute p99), when those are longer: the fault comes in
# the first cycle that touches the socket, and a guest at 0.2x real time ran cycles of 0.66 s (p99; 2.09 s, a run
# of 2026-12-22 at host load 7-9)
SAFE_STATE_CYCLES = 4
RECOVERY_WITHIN_S = 5.0  # link up → inactive, at most
SERVICE_DOWN_LINE = "valves held at null until the interface is back"
SERVICE_BACK_LINE = "returning to inactive"
BROKEN_RUN_REASON = "no such CAN device"
# The operation (ops/rig-scenario step 4): hil ctl arm; one pass, then the hold at its end; hil ctl load back.csv
# while holding (staged); hil ctl arm starts it.
CTL_CLIENT = "hil ctl"  # how hil ctl names itself in a command's client (hil.service.ctl.client_name)
CTL_STEPS = ("arm", "load", "start")  # the scenario's hil ctl calls (ctl-NAME.json, ctl_NAME_rc); start is an arm
SECOND_PATH = "back"  # the loaded path's name in the service's replies: the CSV's file stem (back.csv)
# what /events must hold, accepted, in this order: (command, state after); a load accepted while active means the
# leg held at the end of the pass (a moving leg refuses it, hil/service/control/core.py)
EXPECTED_COMMANDS = [("arm", "active"), ("load", "active"), ("arm", "active")]
RETRIED_REFUSAL = "fresh feedback"  # the one refusal the scenario tries again (the first arm, on a starved rig)
HOLD_TOLERANCE_M = 1e-3  # the held setpoint is the first path's end, which is where the second path starts
MIN_HOLD_CYCLES = 5  # held between the holding status and the start: at least this many cycles (the load is seconds)
MIN_SECOND_PATH_PROGRESS = 0.5  # of the second path's length, its setpoint, before the link goes down (the scenario:
# at least 7 of its 12 s tracked, 0.65 of the way with its quintic timing, more by the status poll's delay)


def path_errors(desired: np.ndarray, actual: np.ndarray) -> np.ndarray:
    """For each cycle (rows in time order, (n, 2) m), the distance of the measured foot from the path the setpoint
    has gone along up to that cycle: the nearest point of the polyline desired[0..i] (NaN where actual is)."""
    a, b = desired[:-1], desired[1:]  # the segments, in order
    ab = b - a
    out = np.full(len(actual), np.nan)
    for i, p in enumerate(actual):
        if not np.all(np.isfinite(p)):
            continue
        if i == 0:
            out[i] = float(np.linalg.norm(p - desired[0]))
            continue
        sa, sab = a[:i], ab[:i]
        den = np.einsum("ij,ij->i", sab, sab)
        u = np.clip(np.einsum("ij,ij->i", p - sa, sab) / np.where(den > 0, den, 1.0), 0.0, 1.0)
        out[i] = float(np.min(np.linalg.norm(sa + u[:, None] * sab - p, axis=1)))
    return out


def path_error(tracked: list[tuple[float, dict[str, Any]]]) -> tuple[float, float]:
    """The peak path error of these records, in mm and in % of the path's length (the diagonal of its peak-to-peak
    extent: a line's length)."""
    if not tracked:
        return float("nan"), float("nan")
    desired = _errors(tracked)[0]
    peak = float(np.nanmax(path_errors(desired, _actual(tracked))))
    length = float(np.linalg.norm(np.ptp(desired, axis=0)))
    return round(peak * 1e3, 2), round(100.0 * peak / length, 2) if length > 0 else float("nan")


Log = dict[str, list[tuple[int, dict[str, Any]]]]


@dataclass
class Evidence:
    """Everything the scenario left behind, parsed; missing pieces stay empty and become problems."""

    env: dict[str, str] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)
    truth: dict[str, Any] = field(default_factory=dict)
    log: Log = field(default_factory=dict)
    mcap_files: list[str] = field(default_factory=list)
    mcap_finished: bool = False
    mcap_error: str = ""
    schema_problems: list[str] = field(default_factory=list)
    telemetry: list[tuple[str, dict[str, Any]]] = field(default_factory=list)
    service_log: str = ""
    firmware_log: str = ""
    broken_log: str = ""
    second_path: np.ndarray | None = None  # back.csv, (t, x, y) rows: the path the scenario loaded with hil ctl
    ctl: dict[str, dict[str, Any]] = field(default_factory=dict)  # CTL_STEPS → hil ctl's JSON reply (ctl-NAME.json)


def _float(env: dict[str, str], key: str) -> float:
    try:
        return float(env[key])
    except (KeyError, ValueError):
        return float("nan")


def _first_after(records: list[tuple[float, dict[str, Any]]], t: float, state: str) -> float | None:
    return next((when for when, r in records if when >= t and r.get("state") == state), None)


def _seconds(ev: Evidence, channel: str) -> list[tuple[float, dict[str, Any]]]:
    return [(t / 1e9, r) for t, r in ev.log.get(channel, [])]


def _state_by_cycle(ev: Evidence) -> dict[int, Any]:
    return {r["cycle"]: r.get("state") for _, r in ev.log.get("/health", [])}


def _tracked(ev: Evidence) -> list[tuple[float, dict[str, Any]]]:
    """The /foot records of cycles that were active and following the trajectory, before the link went down."""
    down_at, state_by_cycle = _float(ev.env, "link_down_at"), _state_by_cycle(ev)
    return [(t, r) for t, r in _seconds(ev, "/foot")
            if r.get("tracking") and state_by_cycle.get(r["cycle"]) == "active" and t < down_at]


def safe_state_within_s(ev: Evidence) -> float:
    """How soon after the link goes down the fault must be in the log: SAFE_STATE_WITHIN_S, or SAFE_STATE_CYCLES of
    the run's own cycles (period + compute p99 from the service's summary) when those are longer."""
    rate = _float(ev.env, "rate_hz")
    p99_s = ev.summary.get("timing", {}).get("compute_us", {}).get("p99", float("nan")) / 1e6
    cycle_s = 1.0 / rate + p99_s if rate > 0 else float("nan")
    return max(SAFE_STATE_WITHIN_S, SAFE_STATE_CYCLES * cycle_s) if np.isfinite(cycle_s) else SAFE_STATE_WITHIN_S


def _realtime_factor(ev: Evidence) -> Any:
    return ev.truth.get("loop", {}).get("realtime_factor")


def _actual(tracked: list[tuple[float, dict[str, Any]]]) -> np.ndarray:
    return np.array([[np.nan if v is None else v for v in r["actual"]] for _, r in tracked],
                    dtype=float).reshape(-1, 2)  # fmt: skip


def _errors(tracked: list[tuple[float, dict[str, Any]]]) -> tuple[np.ndarray, np.ndarray]:
    """Desired foot positions and |actual − desired| per axis, (n, 2) each (NaN where the measurement is missing)."""
    desired = np.array([r["desired"] for _, r in tracked], dtype=float).reshape(-1, 2)
    return desired, np.abs(_actual(tracked) - desired)


def assess(ev: Evidence) -> tuple[dict[str, Any], list[str]]:
    """Figures of the run and the list of failed checks (empty: passed)."""
    problems: list[str] = []
    fig: dict[str, Any] = {}
    env = ev.env
    rate = _float(env, "rate_hz")
    fig["configured_rate_hz"] = rate

    # the deliberately broken run
    broken_rc = env.get("broken_rc", "?")
    fig["broken_run"] = f"exit {broken_rc}: " + (ev.broken_log.strip().splitlines() or ["(no message)"])[-1]
    if broken_rc in ("0", "?") or BROKEN_RUN_REASON not in ev.broken_log:
        problems.append(f"hil run --channel vcan9 should exit non-zero saying '{BROKEN_RUN_REASON}'; "
                        f"got {fig['broken_run']}")  # fmt: skip
    for who in ("service", "firmware"):
        if env.get(f"{who}_rc") != "0":
            problems.append(f"{who} process exit status {env.get(f'{who}_rc', '?')} (expected 0 after SIGTERM)")

    # the MCAP file: readable, finished, records valid
    fig["mcap"] = ", ".join(ev.mcap_files) or "none"
    if ev.mcap_error:
        problems.append(f"MCAP log unreadable: {ev.mcap_error}")
    elif len(ev.mcap_files) != 1 or not ev.mcap_finished:
        problems.append(f"expected one finished MCAP file, got {fig['mcap']} (finished: {ev.mcap_finished})")
    problems += [f"MCAP record invalid: {p}" for p in ev.schema_problems]

    health = [(t / 1e9, r) for t, r in ev.log.get("/health", [])]
    states = [r.get("state") for _, r in health]
    if "active" not in states:
        problems.append(f"the service never reached active (states seen: {sorted(set(states)) or 'none'})")

    # control rate achieved: cycles per second of log time, start to stop
    if len(health) >= 2:
        span = health[-1][0] - health[0][0]
        cycles = health[-1][1]["cycle"] - health[0][1]["cycle"]
        fig["achieved_rate_hz"] = cycles / span if span > 0 else float("nan")
    else:
        fig["achieved_rate_hz"] = float("nan")
    timing = ev.summary.get("timing", {})
    fig["overruns"] = timing.get("overruns")
    fig["cycles"] = ev.summary.get("cycles")
    fig["rate_check"] = ev.summary.get("rate_check")  # hil run's start-up verdict (rig.toml allows the overrun)
    fig["compute_ms_p50_p99"] = [round(timing.get("compute_us", {}).get(q, float("nan")) / 1e3, 2)
                                 for q in ("p50", "p99")]  # fmt: skip
    if not fig["achieved_rate_hz"] >= MIN_RATE_HZ:
        problems.append(f"achieved control rate {fig['achieved_rate_hz']:.2f} Hz is below {MIN_RATE_HZ:g} Hz")

    # tracking: cycles that were active and following the trajectory, before the link went down
    down_at, up_at = _float(env, "link_down_at"), _float(env, "link_up_at")
    tracked = _tracked(ev)
    if tracked:
        desired, error = _errors(tracked)
        travel = np.ptp(desired, axis=0)  # the trajectory's peak-to-peak travel over the tracked passes
        peak = np.nanmax(error, axis=0)
        fig["tracked_s"] = tracked[-1][0] - tracked[0][0]
        fig["travel_mm"] = [round(float(v) * 1e3, 1) for v in travel]
        fig["peak_error_mm"] = [round(float(v) * 1e3, 2) for v in peak]
        fig["peak_error_pct"] = [round(float(100 * p / t), 2) if t > 0 else float("nan")
                                 for p, t in zip(peak, travel, strict=True)]
        fig["rms_error_mm"] = round(float(np.sqrt(np.nanmean(np.sum(error**2, axis=1)))) * 1e3, 2)
        if not fig["tracked_s"] >= MIN_TRACKED_S:
            problems.append(f"tracked only {fig['tracked_s']:.1f} s of the trajectory (at least {MIN_TRACKED_S:g} s)")
        fig["path_error_mm"], fig["path_error_pct"] = path_error(tracked)
        fig["path_bound_pct"] = round(path_bound_pct(_realtime_factor(ev)), 2)
        if not fig["path_error_pct"] <= fig["path_bound_pct"]:
            problems.append(f"the foot left its path: {fig['path_error_mm']:g} mm from the path its setpoint had gone "
                            f"along, {fig['path_error_pct']:g} % of its length (at most {fig['path_bound_pct']:g} % at "
                            f"real-time factor {_realtime_factor(ev)})")
        if np.isnan(error).any():
            problems.append("the measured foot position is missing in some tracked cycles")
    else:
        problems.append("no cycle was active and tracking the trajectory before the link went down")

    # frames and checksums, both directions
    frames = ev.summary.get("frames", {})
    loop = ev.truth.get("loop", {})
    rig_rejected = ev.truth.get("firmware", {}).get("receiver", {})
    rejected = ev.summary.get("rejected", {})
    fig["frames_service"] = {"sent": frames.get("sent"), "received": frames.get("received")}
    fig["frames_firmware"] = {"sent": loop.get("frames_sent"), "handled": loop.get("frames_handled")}
    fig["bad_checksum"] = {"service": rejected.get("bad_checksum"), "firmware": rig_rejected.get("bad_checksum")}
    fig["rejected_service"] = {k: v for k, v in rejected.items() if v}
    fig["rig_realtime_factor"] = loop.get("realtime_factor")
    fig["bus_errors"] = {"service": ev.summary.get("bus_errors"), "firmware": loop.get("bus_errors")}
    if not (frames.get("sent") and frames.get("received") and loop.get("frames_sent") and loop.get("frames_handled")):
        problems.append(f"frames not exchanged both ways: service {fig['frames_service']}, "
                        f"firmware {fig['frames_firmware']}")  # fmt: skip
    # the rig's leg is not the service's (ops/rig-scenario's rig-leg.toml; rig.toml names no [model] leg, so the
    # service believes the nominal one): the tracking above was judged on a leg that differs from the model
    from hil.leg.params import LEG

    fig["rig_leg"] = ev.truth.get("leg")
    if fig["rig_leg"] in (None, LEG.digest()):
        problems.append(f"firmware-sim did not run rig-leg.toml's leg (firmware-sim --leg): its truth names "
                        f"{fig['rig_leg']}, the service's own is {LEG.digest()}")  # fmt: skip
    if fig["bad_checksum"] != {"service": 0, "firmware": 0}:
        problems.append(f"checksum errors: {fig['bad_checksum']} (expected zero on both sides)")

    # telemetry received by the subscriber process
    keys = sorted({k.rsplit("/", 1)[-1] for k, _ in ev.telemetry})
    fig["telemetry_messages"] = len(ev.telemetry)
    fig["telemetry_channels"] = keys
    telemetry_states = {r.get("state") for k, r in ev.telemetry if k.endswith("/health")}
    fig["telemetry_states"] = sorted(s for s in telemetry_states if s)
    if not {"health", "state", "foot"} <= set(keys):
        problems.append(f"the subscriber did not receive /health, /state and /foot (got {keys or 'nothing'})")

    # the link down: safe state with a clear line, back to inactive when the link is up
    fault_at = next((t for t, r in health if t >= down_at and r.get("state") == "fault"), None)
    fault = next((r for t, r in health if t >= down_at and r.get("state") == "fault"), {})
    inactive_at = _first_after(health, up_at, "inactive") if fault_at is not None else None
    fig["link_down_to_fault_s"] = None if fault_at is None else round(fault_at - down_at, 3)
    fig["link_up_to_inactive_s"] = None if inactive_at is None else round(inactive_at - up_at, 3)
    fig["fault"] = f"{fault.get('fault')} ({fault.get('fault_detail')})" if fault else None
    # the socket reports the outage (can_error) in the first cycle that touches it; a cycle in between sees only the
    # feedback missing (stale_feedback): both are the outage, and both hold the valves at null
    if fault_at is None or fault.get("fault") not in ("can_error", "stale_feedback"):
        problems.append(f"no can_error fault in the log after the link went down (first fault: {fig['fault']})")
    elif fault_at - down_at > safe_state_within_s(ev):
        problems.append(f"safe state {fault_at - down_at:.2f} s after the link went down (> "
                        f"{safe_state_within_s(ev):.2f} s)")
    if fault_at is not None and inactive_at is None:
        problems.append("the service did not return to inactive after the link came back")
    elif inactive_at is not None and inactive_at - up_at > RECOVERY_WITHIN_S:
        problems.append(f"inactive only {inactive_at - up_at:.2f} s after the link came back "
                        f"(> {RECOVERY_WITHIN_S:g} s)")
    commanded_while_down = [r for t, r in ev.log.get("/command", []) if down_at + safe_state_within_s(ev) <= t / 1e9
                            and r.get("enabled")]  # fmt: skip
    if commanded_while_down:
        problems.append(f"{len(commanded_while_down)} enabled valve commands after the link went down")
    down_line = next((ln for ln in ev.service_log.splitlines() if SERVICE_DOWN_LINE in ln), None)
    back_line = next((ln for ln in ev.service_log.splitlines() if SERVICE_BACK_LINE in ln), None)
    fig["service_down_line"] = down_line.split(": ", 1)[-1] if down_line else None
    fig["service_back_line"] = back_line.split(": ", 1)[-1] if back_line else None
    if down_line is None or back_line is None:
        problems.append(f"the service log lacks the line '{SERVICE_DOWN_LINE}' or '{SERVICE_BACK_LINE}'")
    if "interface back" not in ev.firmware_log:
        problems.append("firmware-sim did not report the interface back (its log: firmware.log)")

    problems += operation_problems(ev, fig)
    return fig, problems


def operation_problems(ev: Evidence, fig: dict[str, Any]) -> list[str]:
    """The operation with hil ctl (ops/rig-scenario step 4): every call accepted, its reply and its /events record
    as the service's rules say (the load staged while the leg held, the start running the loaded path), the hold at
    the first path's end, and the second path followed within the tracking bound. Adds its figures to ``fig``."""
    problems: list[str] = []
    env = ev.env
    # the calls: exit status and reply
    rcs = {step: env.get(f"ctl_{step}_rc", "?") for step in CTL_STEPS}
    fig["hil_ctl_exit"] = rcs
    fig["arm_tries"] = env.get("ctl_arm_tries")
    expect = {"arm": ("active", "table8", False), "load": ("active", SECOND_PATH, True),
              "start": ("active", SECOND_PATH, False)}  # state after, path named, staged
    for step in CTL_STEPS:
        reply = ev.ctl.get(step, {})
        status = reply.get("status", {})
        got = (reply.get("state"), status.get("trajectory"), status.get("staged"))
        if rcs[step] != "0" or not reply.get("ok") or got != expect[step]:
            problems.append(f"hil ctl {step}: exit {rcs[step]}, ok {reply.get('ok')}, (state, path, staged) {got}; "
                            f"expected exit 0, ok, {expect[step]} (reason: {reply.get('reason')}; ctl.log)")
    if not ev.ctl.get("load", {}).get("status", {}).get("holding"):
        problems.append("hil ctl load's reply does not say the leg was holding (status.holding)")

    # the /events records of the commands, from hil ctl
    records = [r for _, r in ev.log.get("/events", []) if r.get("kind") == "command"]
    accepted = [(r.get("command"), r.get("to_state")) for r in records if r.get("ok")]
    refused = [(r.get("command"), r.get("reason")) for r in records if not r.get("ok")]
    fig["commands_logged"] = accepted
    fig["commands_refused"] = refused
    if accepted != EXPECTED_COMMANDS:
        problems.append(f"the MCAP /events should hold the accepted commands {EXPECTED_COMMANDS} (command, state "
                        f"after); got {accepted}")  # fmt: skip
    first_accepted = next((i for i, r in enumerate(records) if r.get("ok")), len(records))
    retried = [(r.get("command"), r.get("reason")) for r in records[:first_accepted]
               if r.get("command") == "arm" and RETRIED_REFUSAL in str(r.get("reason"))]
    if len(retried) != len(refused):
        problems.append(f"refused commands other than the first arm's '{RETRIED_REFUSAL}' retries: {refused}")
    clients = sorted({str(r.get("client")) for r in records})
    if not clients or not all(c.startswith(CTL_CLIENT) for c in clients):
        problems.append(f"the commands' client should be '{CTL_CLIENT} ...'; got {clients}")

    # the hold at the end of the first pass, which is where the second path starts
    second = ev.second_path
    if second is None or len(second) < 2:
        problems.append(f"the second path ({SECOND_PATH}.csv, given to hil ctl load) is missing or unreadable")
        return problems
    start, end = second[0, 1:], second[-1, 1:]
    holding_at, start_sent_at, started_at = (_float(env, k) for k in ("holding_at", "start_sent_at", "second_path_at"))
    state_by_cycle = _state_by_cycle(ev)
    window = [r for t, r in _seconds(ev, "/foot") if holding_at <= t <= start_sent_at]
    held = np.array([r["desired"] for r in window], dtype=float).reshape(-1, 2)
    off = float(np.max(np.linalg.norm(held - start, axis=1))) if len(held) else float("nan")
    fig["held_at_end_cycles"] = len(window)
    fig["held_off_mm"] = round(off * 1e3, 3)
    if (len(window) < MIN_HOLD_CYCLES or not off <= HOLD_TOLERANCE_M
            or not all(r.get("tracking") and state_by_cycle.get(r["cycle"]) == "active" for r in window)):
        problems.append(f"no hold at the end of the first pass: {len(window)} cycles between the holding status and "
                        f"the start (at least {MIN_HOLD_CYCLES}, each active and tracking), the setpoint up to "
                        f"{off * 1e3:.3g} mm from {SECOND_PATH}.csv's start (at most {HOLD_TOLERANCE_M * 1e3:g} mm)")

    # the second path: its setpoint went along it, and the leg followed within the tracking bound
    tracked = _tracked(ev)
    after = [(t, r) for t, r in tracked if t >= started_at]
    desired, error = _errors(after)
    length = float(np.linalg.norm(end - start))
    progress = (desired - start) @ (end - start) / length**2 if len(after) and length > 0 else np.zeros(0)
    fig["second_path_progress"] = round(float(progress.max()), 3) if len(progress) else None
    if not len(progress) or progress.max() < MIN_SECOND_PATH_PROGRESS:
        problems.append(f"the second path was not followed: its setpoint got {fig['second_path_progress']} of the "
                        f"way along {SECOND_PATH}.csv before the link went down (at least "
                        f"{MIN_SECOND_PATH_PROGRESS:g})")  # fmt: skip
        return problems
    travel = np.ptp(_errors(tracked)[0], axis=0)  # as the whole run's tracking figure: both passes' travel
    peak = np.nanmax(error, axis=0)
    fig["second_path_tracked_s"] = round(after[-1][0] - after[0][0], 2)
    fig["second_path_peak_error_pct"] = [round(float(100 * p / t), 2) if t > 0 else float("nan")
                                         for p, t in zip(peak, travel, strict=True)]  # fmt: skip
    fig["second_path_error_mm"], fig["second_path_error_pct"] = path_error(after)
    bound = path_bound_pct(_realtime_factor(ev))
    if not fig["second_path_error_pct"] <= bound:
        problems.append(f"on the second path the foot left its path: {fig['second_path_error_mm']:g} mm, "
                        f"{fig['second_path_error_pct']:g} % of its length (at most {bound:g} %)")
    return problems


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.3g}"
    return str(value)


def _rate_line(check: dict[str, Any] | None) -> str:
    if not check or check.get("holds") is None:
        return "not measured"
    verdict = "holds" if check["holds"] else (f"does not hold (would: {check.get('would_hold_hz')} Hz), "
                                              + ("armed anyway" if check.get("allow_overrun") else "not armed"))
    return (f"{check['rate_hz']:g} Hz {verdict}: compute p99 {check['compute_p99_us'] / 1e3:.1f} ms, misses "
            f"{check['miss_pct']:g} % against the bare loop's {check['bare_miss_pct']:g} % ({check['cycles']} cycles)")


def format_figures(fig: dict[str, Any]) -> str:
    rows = [
        ("control rate", f"{_fmt(fig.get('achieved_rate_hz'))} Hz achieved ({_fmt(fig.get('configured_rate_hz'))} Hz "
                         f"configured; {fig.get('cycles')} cycles, {fig.get('overruns')} overruns, compute p50/p99 "
                         f"{fig.get('compute_ms_p50_p99')} ms)"),
        ("rate check", _rate_line(fig.get("rate_check"))),
        ("rig", f"real-time factor {_fmt(fig.get('rig_realtime_factor'))} (simulated s per wall s; < 1 = slow motion)"),
        ("tracking", f"{_fmt(fig.get('tracked_s'))} s tracked; off its path at most {fig.get('path_error_mm')} mm = "
                     f"{fig.get('path_error_pct')} % of its length (bound "
                     f"{fig.get('path_bound_pct', PATH_BOUND_PCT):g} % at this real-time factor); behind its setpoint "
                     f"(the rig's slow motion) x, y {fig.get('peak_error_mm')} mm = {fig.get('peak_error_pct')} % of "
                     f"travel {fig.get('travel_mm')} mm; rms {fig.get('rms_error_mm')} mm"),
        ("frames", f"service {fig.get('frames_service')}, firmware {fig.get('frames_firmware')}"),
        ("checksum errors", f"{fig.get('bad_checksum')}; other rejections {fig.get('rejected_service') or 'none'}"),
        ("bus errors", str(fig.get("bus_errors"))),
        ("rig's leg", f"{fig.get('rig_leg')} (rig-leg.toml; the service runs the nominal leg)"),
        ("telemetry", f"{fig.get('telemetry_messages')} messages received by the subscriber; channels "
                      f"{fig.get('telemetry_channels')}; states {fig.get('telemetry_states')}"),
        ("link down", f"fault {fig.get('fault')} {fig.get('link_down_to_fault_s')} s after; log: "
                      f"{fig.get('service_down_line')}"),
        ("link up", f"inactive {fig.get('link_up_to_inactive_s')} s after; log: {fig.get('service_back_line')}"),
        ("broken run", str(fig.get("broken_run"))),
        ("mcap", str(fig.get("mcap"))),
        ("hil ctl", f"exit {fig.get('hil_ctl_exit')} (arm tries {fig.get('arm_tries')}); /events accepted "
                    f"{fig.get('commands_logged')}, refused {fig.get('commands_refused')}"),
        ("hold, 2nd path", f"held {fig.get('held_at_end_cycles')} cycles at the first path's end (setpoint within "
                           f"{fig.get('held_off_mm')} mm); second path {fig.get('second_path_progress')} of the way "
                           f"when the link went down, {fig.get('second_path_tracked_s')} s tracked, off its path "
                           f"{fig.get('second_path_error_pct')} % of its length, behind its setpoint "
                           f"{fig.get('second_path_peak_error_pct')} % of travel"),
    ]
    return "\n".join(f"  {name:<16} {text}" for name, text in rows)


# ---- I/O ------------------------------------------------------------------------------------------------------
def _read_text(path: Path) -> str:
    return path.read_text(errors="replace") if path.exists() else ""


def _read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def gather(out: Path) -> Evidence:
    from hil.service import schemas
    from hil.service.mcap_log import is_finished, read_log

    ev = Evidence()
    for line in _read_text(out / "scenario.env").splitlines():
        key, _, value = line.partition("=")
        ev.env[key.strip()] = value.strip()
    ev.summary = _read_json(out / "summary.json")
    ev.truth = _read_json(out / "truth.json")
    files = sorted((out / "logs").glob("*.mcap"))
    ev.mcap_files = [p.name for p in files]
    if files:
        try:
            ev.log = read_log(files[-1])
            ev.mcap_finished = is_finished(files[-1])
        except Exception as exc:  # any reader error is the verdict "invalid", with its text
            ev.mcap_error = f"{files[-1].name}: {type(exc).__name__}: {exc}"
        for channel, records in ev.log.items():
            if records and channel in schemas.CHANNELS:
                middle = records[len(records) // 2][1]
                ev.schema_problems += [f"{channel}: {p}" for p in schemas.problems(channel, middle)]
    for line in _read_text(out / "telemetry.jsonl").splitlines():
        key, _, payload = line.partition(" ")
        try:
            ev.telemetry.append((key, json.loads(payload)))
        except ValueError:
            continue
    ev.service_log = _read_text(out / "service.log")
    ev.firmware_log = _read_text(out / "firmware.log")
    ev.broken_log = _read_text(out / "broken.log")
    try:
        ev.second_path = np.loadtxt(out / f"{SECOND_PATH}.csv", delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError):
        ev.second_path = None
    ev.ctl = {step: _read_json(out / f"ctl-{step}.json") for step in CTL_STEPS}
    return ev


def main(argv: list[str]) -> int:
    if argv[:1] != ["check"] or len(argv) != 2:
        print("usage: rig_check.py check OUT", file=sys.stderr)
        return 2
    out = Path(argv[1])
    fig, problems = assess(gather(out))
    print("rig scenario figures (ops/rig-scenario, SocketCAN vcan0 in the QEMU guest):")
    print(format_figures(fig))
    (out / "figures.json").write_text(json.dumps({"figures": fig, "problems": problems}, indent=1, default=str))
    if problems:
        print("rig scenario FAILED:", file=sys.stderr)
        for p in problems:
            print(f"  - {p}", file=sys.stderr)
        return 1
    print("rig scenario passed")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
