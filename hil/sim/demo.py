"""`hil demo`: the main job on an embedded default — the simulated rig and the service together on a virtual CAN
bus, a Table-8 line (or the gait), MCAP written, Zenoh telemetry on loopback. Prints tracking, energy accounted vs the
rig's ground truth, rate and deadline misses, and where the log is.
"""

from __future__ import annotations

import argparse
import gc
import json
import signal
import sys
import threading
from dataclasses import replace
from pathlib import Path
from typing import Any

from firmware_sim.firmware import FirmwareConfig
from firmware_sim.plant import PlantConfig
from hil.cli import UsageError
from hil.cycle.controller import Controller
from hil.dp.planner import PlanError, PlannedSolver
from hil.leg.params import LEG
from hil.leg_option import add_leg_option, leg_of
from hil.service.closed_loop import ClosedLoopResult, run_lockstep, run_realtime
from hil.service.config import DEFAULT_CONFIG, Config, ConfigError, load_config, with_leg
from hil.service.mcap_log import LogSetupError, McapLogger
from hil.service.path_energy import energy_line
from hil.service.telemetry import TelemetryPublisher, TelemetrySetupError
from hil.service.warmup import CompileWatch, warm_up

# The rig's plant and the service share one interpreter in the demo (the service alone, across processes:
# BENCHMARKS.md). Measured on the 2-core build machine with telemetry on, 4 s runs: 100 Hz missed 0 deadlines of 400
# in 4 runs of 4; 200 Hz missed 11-89 of about 760 (1.5-12 %), its cycles started late by the other threads' turns
DEMO_RATE = 100.0
# The longest pause of rig or service the demo rides through: they share one interpreter, so either can be held up
# for tens of milliseconds by the other, a collection or the machine's load. Feedback may be this old before it is
# stale, the rig's firmware waits this long for a command, and the following-error limit is at least what such a
# pause builds at the HDU speed limit (0.1 m/s x 50 ms = 5 mm; quiet demos peak at 0.2-0.6 mm). A lab rig keeps the
# configured limits: `hil run` has no such allowance.
DEMO_PAUSE_S = 0.05
# The simulated sensors sample at twice the control rate here (at most the firmware's 1 kHz): at 1 kHz the 200 Hz
# service filtered five frames a cycle, read and filter 2.0 of its 2.7 ms p50 on a slowed build machine, against
# 1.0 of 1.6 ms at 400 Hz (hil/bench/stages.py with the rig's rate set), and the rig built five times the frames
FEEDBACK_PER_CYCLE = 2.0
# The rig's plant at 50 µs steps, not 20 µs: it took 0.41 ms of CPU per simulated ms on a slowed machine, and the
# demo's figures are the same to the last digit shown (S1T1, lockstep: peak 0.217 / 0.427 % of travel, accounted
# 9.560 J against 9.554 J of truth at 20, 50 and 100 µs); still 3x below the RK4 stability limit
DEMO_PLANT = PlantConfig(step=5e-5)
GAIT_PERIOD = 4.0  # s per step of the swing gait (hil.trajectory.swing_gait's default, within the HDU limits)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, default=6.0, help="how long to run (default 6 s)")
    parser.add_argument("--rate", type=float, default=DEMO_RATE,
                        help=f"control rate, Hz (default {DEMO_RATE:g}: what rig and service sustain in one process)")
    parser.add_argument("--trajectory", choices=("table8", "gait", "excite"), default="table8",
                        help="the path: a Table-8 line (default), the gait, or the excite path for hil identify "
                             "(trajectory.duration long, 60 s by default: give --seconds past it)")
    parser.add_argument("--config", type=Path, default=None, help="start from this TOML instead of the default")
    parser.add_argument("--log-dir", type=Path, default=Path("logs/demo"), help="MCAP folder (default logs/demo)")
    parser.add_argument("--port", type=int, default=None, help="Zenoh listen port on 127.0.0.1 (default 7447)")
    parser.add_argument("--no-telemetry", action="store_true", help="do not open a Zenoh session")
    parser.add_argument("--lockstep", action="store_true", help="simulated time instead of real time (deterministic)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the text summary")
    parser.add_argument("--wait-arm", action="store_true",
                        help="start inactive and wait for `hil ctl arm` (the lab workflow; README tutorial)")
    parser.add_argument("--planner", choices=("network", "dp"), default=None,
                        help="who picks the hip angle: the network (default) or the DP planned over the known path")
    add_leg_option(parser, "--rig-leg", "the simulated rig's leg")
    add_leg_option(parser, "--model-leg", "the leg the service believes (else the config's [model] leg)")


def demo_config(args: argparse.Namespace) -> Config:
    try:
        config = load_config(args.config) if args.config else load_config(DEFAULT_CONFIG)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    if not args.seconds > 0:
        raise UsageError(f"--seconds {args.seconds}: must be positive")
    if not 5 <= args.rate <= 5000:
        raise UsageError(f"--rate {args.rate}: allowed 5..5000 Hz")
    if args.wait_arm and args.no_telemetry:
        raise UsageError("--wait-arm takes its arm from hil ctl over Zenoh: not with --no-telemetry")
    control = replace(config.control, arm=not args.wait_arm, rate_hz=args.rate,
                      planner=args.planner or config.control.planner)  # fmt: skip
    trajectory = replace(config.trajectory, kind=args.trajectory, loop=args.trajectory == "gait")
    if args.trajectory == "gait":
        trajectory = replace(trajectory, duration=GAIT_PERIOD)
    elif args.trajectory == "excite":  # the configuration's length if it runs the excite path, else its default
        trajectory = replace(trajectory, duration=config.trajectory.duration if config.trajectory.kind == "excite"
                             else None)
    logging = replace(config.logging, dir=args.log_dir)
    if args.model_leg is not None:
        config = with_leg(config, leg_of(args.model_leg, "--model-leg"), args.model_leg)
    telemetry = config.telemetry
    if args.port is not None:
        if not 1 <= args.port <= 65535:
            raise UsageError(f"--port {args.port}: allowed 1..65535")
        telemetry = replace(telemetry, listen=(f"tcp/127.0.0.1:{args.port}",))
    telemetry = replace(telemetry, enabled=telemetry.enabled and not args.no_telemetry)
    return ride_through_pauses(replace(config, control=control, trajectory=trajectory, logging=logging,
                                       telemetry=telemetry))  # fmt: skip


def ride_through_pauses(config: Config) -> Config:
    """The service's limits for a rig in the same interpreter (the virtual bus does not cross processes): feedback
    may be DEMO_PAUSE_S old before it is stale, and the following-error limit is what such a pause builds at the HDU
    speed limit, each at least as configured."""
    c, e = config.control, config.estimator
    estimator = replace(e, max_age_s=max(e.max_age_s, DEMO_PAUSE_S, 2.5 / c.rate_hz))
    control = replace(c, following_error=max(c.following_error, config.leg.limits.v_max * DEMO_PAUSE_S))
    return replace(config, control=control, estimator=estimator)


def demo_firmware(rate_hz: float) -> FirmwareConfig:
    """The demo rig's firmware for a control rate: its frames at FEEDBACK_PER_CYCLE per cycle, and its command
    timeout a few control periods, never below DEMO_PAUSE_S."""
    frames_hz = min(FirmwareConfig().rate, max(FEEDBACK_PER_CYCLE * rate_hz, 5.0))
    return FirmwareConfig(rate=frames_hz, command_timeout=max(DEMO_PAUSE_S, 5.0 / rate_hz))


def demo_plant(args: argparse.Namespace) -> PlantConfig:
    """The demo rig's plant: DEMO_PLANT on the leg of --rig-leg (the nominal one without)."""
    return replace(DEMO_PLANT, leg=leg_of(args.rig_leg, "--rig-leg"))


def main(args: argparse.Namespace) -> int:
    config = demo_config(args)
    plant = demo_plant(args)
    firmware = demo_firmware(config.control.rate_hz)
    # the rig's and the service's kernels compiled (first run after setup) or loaded before the leg is armed
    warm = warm_up(config)
    logger = McapLogger(config.logging, metadata={"job": "hil demo", "rate_hz": config.control.rate_hz,
                                                  "leg": config.leg.digest(), "rig_leg": plant.leg.digest()})
    telemetry = TelemetryPublisher(config.telemetry) if config.telemetry.enabled else None
    try:
        gc.freeze()  # what start-up allocated is never collected: a collection in the loop costs milliseconds
        sys.setswitchinterval(0.0005)  # the rig thread and the cycle take turns at most 0.5 ms apart
        with CompileWatch() as compiles:
            if args.lockstep and args.wait_arm:  # paced to the wall clock, commands from hil ctl (control.paced)
                result, ctl = _paced(config, args.seconds, firmware, logger, telemetry, plant)
            elif args.lockstep:
                result, ctl, _ = run_lockstep(config, args.seconds, firmware=firmware, logger=logger,
                                              telemetry=telemetry, plant=plant)  # fmt: skip
            else:
                result, ctl, _ = run_realtime(config, args.seconds, firmware=firmware, logger=logger,
                                              telemetry=telemetry, arm=config.control.arm,
                                              plant=plant)  # fmt: skip
    except (LogSetupError, TelemetrySetupError) as exc:
        print(f"hil demo: error: {exc}", file=sys.stderr)
        return 1
    except PlanError as exc:
        raise UsageError(str(exc)) from None
    planner = planner_summary(ctl)
    kernels = {**warm.as_dict(), "compiled_while_running": len(compiles.compiled)}
    legs = {"rig": plant.leg.digest(), "service": config.leg.digest(), "nominal": LEG.digest(),
            "model": ctl.leg_check.model_digest if ctl.leg_check is not None else None}
    if args.json:
        print(json.dumps({**result.as_dict(), "planner": planner, "kernels": kernels, "leg": legs}, default=str))
    else:
        print(format_result(result, planner))
        if legs["rig"] != legs["nominal"] or legs["service"] != legs["nominal"]:
            print(f"  leg: rig {legs['rig']}, service {legs['service']} (nominal {legs['nominal']})")
        print(f"  numba kernels: {kernels['compiled']} compiled before arming ({warm.seconds:.1f} s), "
              f"{kernels['compiled_while_running']} while running")
    return 0 if result.fault is None else 1


def _paced(config: Config, seconds: float, firmware: FirmwareConfig, logger: McapLogger,
           telemetry: TelemetryPublisher | None,
           plant: PlantConfig) -> tuple[ClosedLoopResult, Controller]:  # fmt: skip
    from hil.service.closed_loop import build_controller
    from hil.service.control.paced import PacedControl

    assert telemetry is not None
    controller = build_controller(config)
    paced, stop = PacedControl(controller, telemetry), threading.Event()
    handler = lambda *_: stop.set()  # noqa: E731 - SIGTERM/SIGINT end the run after the cycle in progress
    old = {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        result, _, _ = run_lockstep(config, seconds, firmware=firmware, logger=logger, telemetry=telemetry,
                                    arm=False, on_cycle=paced, controller=controller, stop=stop,
                                    plant=plant)  # fmt: skip
    finally:
        paced.stop()
        for s, h in old.items():
            signal.signal(s, h)
    return result, controller


def planner_summary(controller: Controller) -> dict[str, Any]:
    """Who picked the hip angle, and for the DP planner what planning the path cost."""
    solver = controller.solver
    if not isinstance(solver, PlannedSolver):
        return {"kind": "network", "mode": controller.config.control.mode}
    plan = solver.plan
    return {"kind": "dp", "plan_s": plan.seconds, "path_s": float(plan.t[-1] - plan.t[0]),
            "plan_s_per_s": plan.seconds_per_second, "cyclic": plan.cyclic, "n_theta": plan.n_theta,
            "n_nodes": plan.n_nodes, "node_cost_J": plan.cost_J}  # fmt: skip


def _pct(accounted: float, truth: float) -> str:
    return f"{100.0 * (accounted - truth) / truth:+.2f} %" if truth else "no ground truth"


def format_result(r: ClosedLoopResult, planner: dict[str, Any] | None = None) -> str:
    e = r.energy_J
    acc, truth = e["accounted_model_P"], e["ground_truth"]
    diff = 100.0 * (acc - truth) / truth if truth else float("nan")
    lines = [
        f"hil demo ({r.mode}): {r.cycles} cycles at {r.rate_hz:g} Hz, achieved {r.achieved_hz:.1f} Hz, "
        f"{r.deadline_misses} deadline misses",
        f"  tracking ({r.tracked_cycles} cycles): peak foot error x {r.peak_error_pct['x']:.3f} % "
        f"({1e3 * r.peak_error_m['x']:.2f} mm), y {r.peak_error_pct['y']:.3f} % ({1e3 * r.peak_error_m['y']:.2f} mm)"
        " of travel",
        f"  energy model P ({e.get('window')}): accounted {acc:.3f} J, rig ground truth {truth:.3f} J ({diff:+.2f} %)",
        f"  energy drawn from supply ({e.get('window')}): accounted {e['accounted_drawn']:.1f} J, rig ground truth "
        f"{e['ground_truth_drawn']:.1f} J ({_pct(e['accounted_drawn'], e['ground_truth_drawn'])})",
        f"  frames sent {r.frames['sent']}, received {r.frames['received']}, rejected "
        f"{sum(v for k, v in r.rejected.items() if k not in ('accepted', 'counter_skips', 'lost_frames', 'resyncs'))}",
        f"  state at the end: {r.state}" + (f" (fault: {r.fault})" if r.fault else ""),
        f"  log: {r.mcap}",
    ]
    if "path_model_P" in e:  # the IK methods on the same foot path over the same window (hil.service.path_energy)
        t0, t1 = e["path_window_s"]
        ours = "dp_planner" if "dp_planner" in e["path_model_P"] else "eiknn_exact"
        lines.insert(4, f"  path energy (model P, same foot path, t = {t0:.2f}..{t1:.2f} s of it): "
                        f"{energy_line(e['path_model_P'], ours)}")  # fmt: skip
    if r.timing:
        t = r.timing
        lines.insert(2, f"  compute p50 {t['compute_us']['p50']:.0f} us, p99 {t['compute_us']['p99']:.0f} us; "
                        f"frame-in -> command-out p50 {t['latency_us']['p50']:.0f} us, "
                        f"p99 {t['latency_us']['p99']:.0f} us")  # fmt: skip
    if planner is not None and planner["kind"] == "dp":
        lines.insert(1, f"  planner: DP over the known path ({'cyclic, ' if planner['cyclic'] else ''}"
                        f"{planner['path_s']:.2f} s of path planned in {planner['plan_s']:.2f} s), "
                        "followed through exact closure")  # fmt: skip
    return "\n".join(lines)
