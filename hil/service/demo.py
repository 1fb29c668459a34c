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

from hil.cli import UsageError
from hil.service.closed_loop import ClosedLoopResult, run_lockstep, run_realtime
from hil.service.config import DEFAULT_CONFIG, Config, ConfigError, load_config
from hil.service.mcap_log import LogSetupError, McapLogger
from hil.service.telemetry import TelemetryPublisher, TelemetrySetupError

# The rig's plant and the service share one interpreter in the demo; measured on the 2-core build machine, 200 Hz
# holds with few deadline misses where 1 kHz does not (the service alone, across processes: BENCHMARKS.md).
DEMO_RATE = 200.0
GAIT_PERIOD = 4.0  # s per step of the swing gait (hil.trajectory.swing_gait's default, within the HDU limits)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, default=6.0, help="how long to run (default 6 s)")
    parser.add_argument("--rate", type=float, default=DEMO_RATE,
                        help=f"control rate, Hz (default {DEMO_RATE:g}: what rig and service sustain in one process)")
    parser.add_argument("--trajectory", choices=("table8", "gait"), default="table8")
    parser.add_argument("--config", type=Path, default=None, help="start from this TOML instead of the default")
    parser.add_argument("--log-dir", type=Path, default=Path("logs/demo"), help="MCAP folder (default logs/demo)")
    parser.add_argument("--port", type=int, default=None, help="Zenoh listen port on 127.0.0.1 (default 7447)")
    parser.add_argument("--no-telemetry", action="store_true", help="do not open a Zenoh session")
    parser.add_argument("--lockstep", action="store_true", help="simulated time instead of real time (deterministic)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the text summary")
    parser.add_argument("--wait-arm", action="store_true",
                        help="start inactive and wait for `hil ctl arm` (the lab workflow; README tutorial)")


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
    control = replace(config.control, arm=not args.wait_arm, rate_hz=args.rate)
    # Rig and service share one interpreter here (the virtual bus does not cross processes), so either can be held
    # up for tens of milliseconds by the other or by the machine's load: the demo tolerates 50 ms without feedback
    # (a lab rig keeps the configured 5 ms; `hil run` has no such allowance).
    estimator = replace(config.estimator, max_age_s=max(config.estimator.max_age_s, 0.05, 2.5 / control.rate_hz))
    trajectory = replace(config.trajectory, kind=args.trajectory, loop=args.trajectory == "gait")
    if args.trajectory == "gait":
        trajectory = replace(trajectory, duration=GAIT_PERIOD)
    logging = replace(config.logging, dir=args.log_dir)
    telemetry = config.telemetry
    if args.port is not None:
        if not 1 <= args.port <= 65535:
            raise UsageError(f"--port {args.port}: allowed 1..65535")
        telemetry = replace(telemetry, listen=(f"tcp/127.0.0.1:{args.port}",))
    telemetry = replace(telemetry, enabled=telemetry.enabled and not args.no_telemetry)
    return replace(config, control=control, estimator=estimator, trajectory=trajectory, logging=logging,
                   telemetry=telemetry)  # fmt: skip


def main(args: argparse.Namespace) -> int:
    from firmware_sim.firmware import FirmwareConfig

    config = demo_config(args)
    # the rig's own command timeout: a few control periods, and never below 50 ms here: rig and service share one
    # interpreter in the demo, so a long pause of one (a collection, the machine's load) must not trip the other
    firmware = FirmwareConfig(command_timeout=max(0.05, 5.0 / config.control.rate_hz))
    logger = McapLogger(config.logging, metadata={"job": "hil demo", "rate_hz": config.control.rate_hz})
    telemetry = TelemetryPublisher(config.telemetry) if config.telemetry.enabled else None
    try:
        gc.freeze()  # what start-up allocated is never collected: a collection in the loop costs milliseconds
        sys.setswitchinterval(0.0005)  # the rig thread and the cycle take turns at most 0.5 ms apart
        if args.lockstep and args.wait_arm:  # paced to the wall clock, commands from hil ctl (control.paced)
            result = _paced(config, args.seconds, firmware, logger, telemetry)
        elif args.lockstep:
            result, _, _ = run_lockstep(config, args.seconds, firmware=firmware, logger=logger, telemetry=telemetry)
        else:
            result, _, _ = run_realtime(config, args.seconds, firmware=firmware, logger=logger, telemetry=telemetry,
                                        arm=config.control.arm)  # fmt: skip
    except (LogSetupError, TelemetrySetupError) as exc:
        print(f"hil demo: error: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(result.as_dict(), default=str))
    else:
        print(format_result(result))
    return 0 if result.fault is None else 1


def _paced(config: Config, seconds: float, firmware: Any, logger: McapLogger,
           telemetry: TelemetryPublisher | None) -> ClosedLoopResult:  # fmt: skip
    from hil.service.closed_loop import build_controller
    from hil.service.control.paced import PacedControl

    assert telemetry is not None
    controller = build_controller(config)
    paced, stop = PacedControl(controller, telemetry), threading.Event()
    handler = lambda *_: stop.set()  # noqa: E731 - SIGTERM/SIGINT end the run after the cycle in progress
    old = {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        result, _, _ = run_lockstep(config, seconds, firmware=firmware, logger=logger, telemetry=telemetry,
                                    arm=False, on_cycle=paced, controller=controller, stop=stop)  # fmt: skip
    finally:
        paced.stop()
        for s, h in old.items():
            signal.signal(s, h)
    return result


def format_result(r: ClosedLoopResult) -> str:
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
        f"  frames sent {r.frames['sent']}, received {r.frames['received']}, rejected "
        f"{sum(v for k, v in r.rejected.items() if k not in ('accepted', 'counter_skips', 'lost_frames', 'resyncs'))}",
        f"  state at the end: {r.state}" + (f" (fault: {r.fault})" if r.fault else ""),
        f"  log: {r.mcap}",
    ]
    if r.timing:
        t = r.timing
        lines.insert(2, f"  compute p50 {t['compute_us']['p50']:.0f} us, p99 {t['compute_us']['p99']:.0f} us; "
                        f"frame-in -> command-out p50 {t['latency_us']['p50']:.0f} us, "
                        f"p99 {t['latency_us']['p99']:.0f} us")  # fmt: skip
    return "\n".join(lines)
