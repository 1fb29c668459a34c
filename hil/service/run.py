"""`hil run --config FILE`: the controller service on a CAN bus (the systemd unit's ExecStart)."""

from __future__ import annotations

import argparse
import gc
import json
import logging
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import can

from hil.bus import BusOpenError, open_bus
from hil.cli import UsageError
from hil.service.config import ConfigError, load_config

if TYPE_CHECKING:
    from hil.cycle.controller import Controller

log = logging.getLogger("hil.service")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, default=None, help="TOML configuration (default: the shipped one)")
    parser.add_argument("--arm", action="store_true", help="activate once the sensors are ready (else inactive)")
    parser.add_argument("--seconds", type=float, default=None, help="stop after this long (default: until SIGTERM)")
    parser.add_argument("--interface", default=None, help="override bus.interface (e.g. socketcan, virtual)")
    parser.add_argument("--channel", default=None, help="override bus.channel (e.g. can0, vcan0)")
    parser.add_argument("--summary-json", type=Path, default=None, help="write the run's figures here at exit")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))


def check_reachable(controller: Controller) -> None:
    """Refuse, before anything moves, a trajectory the cycle could not follow: a point the leg cannot reach within
    its limits (the cycle would start and fault, output_invalid, there) or HDU speeds and accelerations beyond the
    limits at the control rate (a following-error fault). The same check as ``hil ctl load``, with the cycle's
    solver and the preview it gives it."""
    from hil.service.control.paths import check_planned
    from hil.trajectory import TrajectoryError

    try:
        check_planned(controller.trajectory, controller.solver, controller.leg)
    except TrajectoryError as exc:
        raise UsageError(f"[trajectory] kind {controller.config.trajectory.kind!r}, {exc}") from None


def main(args: argparse.Namespace) -> int:
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s",
                        stream=sys.stderr)  # fmt: skip
    try:
        config = load_config(args.config)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    if args.seconds is not None and not args.seconds > 0:
        raise UsageError(f"--seconds {args.seconds}: must be positive")
    bus_settings = config.bus
    if args.interface is not None:
        bus_settings = replace(bus_settings, interface=args.interface)
    if args.channel is not None:
        bus_settings = replace(bus_settings, channel=args.channel)
    config = replace(config, bus=bus_settings, control=replace(config.control, arm=config.control.arm or args.arm))
    b = config.bus

    def bus_open() -> can.BusABC:
        try:
            return open_bus(b.interface, b.channel, bitrate=b.bitrate, receive_own_messages=b.receive_own_messages)
        except BusOpenError as exc:
            raise UsageError(str(exc)) from None

    # a wrong interface or channel is said first, before the controller is built (its model, its path checks, the
    # energy comparison's child process) and the warm-up: a second here, minutes in the VM guest; closed again:
    # frames must not queue up in the socket while the kernels load
    bus_open().shutdown()
    # the service's stack (numba, filterpy, the model, MCAP) only now: its imports are the start's longest part
    # (40 s of the VM guest's 63, docs/rig.md), and none of it is needed to say that the bus is wrong
    from hil.eiknn import ModelFileError
    from hil.service.closed_loop import build_controller
    from hil.service.mcap_log import LogSetupError, McapLogger
    from hil.service.rate_check import RateCheck
    from hil.service.runner import Service
    from hil.service.telemetry import TelemetryPublisher, TelemetrySetupError
    from hil.service.warmup import CompileWatch, warm_up
    from hil.trajectory import TrajectoryError

    try:
        controller = build_controller(config)
    except (ModelFileError, TrajectoryError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    check_reachable(controller)
    # every kernel compiled or loaded now, before READY and before any arm: a compile in the loop stalls it for
    # seconds (a stale-feedback fault on the first run after setup)
    warm = warm_up(config)
    log.info("numba kernels ready in %.1f s (%d compiled, the rest from %s)", warm.seconds, len(warm.compiled),
             warm.cache)  # fmt: skip
    bus = bus_open()
    logger = McapLogger(config.logging, metadata={"config": str(config.source), "rate_hz": config.control.rate_hz,
                                                  "leg": config.leg.digest(), "leg_file": str(config.model.leg)})
    telemetry = TelemetryPublisher(config.telemetry) if config.telemetry.enabled else None
    # the first second of cycles (inactive, valves at null) measures whether the rate holds here; an arm asked for
    # now waits for it, and a rate that does not hold refuses it unless control.allow_overrun (hil.service.rate_check)
    rate_check = RateCheck(config.control.rate_hz, config.control.allow_overrun, arm_requested=config.control.arm)
    service = Service(controller, bus, logger, telemetry, rate_check=rate_check)
    log.info("running on %s:%s at %g Hz, mode %s, %s", config.bus.interface, config.bus.channel,
             config.control.rate_hz, config.control.mode,
             ("armed" if config.control.allow_overrun else "armed once the rate holds") if config.control.arm
             else "not armed")  # fmt: skip
    gc.freeze()  # start-up objects are never collected: keeps collections in the loop short
    # the logger and publisher threads hand the interpreter back to the cycle within 0.5 ms, not the default 5 ms
    sys.setswitchinterval(0.0005)
    try:
        with service.signals(), CompileWatch() as compiles:
            service.run(duration=args.seconds)
    except (LogSetupError, TelemetrySetupError) as exc:
        log.error("%s", exc)
        return 1
    finally:
        bus.shutdown()
    summary = {"cycles": service.timing.cycles, "stop_reason": service.stop_reason,
               "state_before_stop": (controller.state_before_stop or controller.lifecycle.state).value,
               "fault": controller.lifecycle.fault.value if controller.lifecycle.fault else None,
               "frames": {"sent": service.sent_frames, "received": service.received_frames},
               "bus_errors": service.bus_errors, "rejected": controller.receiver.counters.as_dict(),
               "timing": service.timing.summary(), "energy_model_P_J": controller.accounting.totals.model_p,
               "energy_drawn_J": controller.accounting.totals.drawn_total,
               "kernels": {**warm.as_dict(), "compiled_while_running": len(compiles.compiled)},
               "mcap": [str(p) for p in logger.stats().files],
               "realtime": service.realtime.as_dict() if service.realtime is not None else None,
               "rate_check": rate_check.as_dict()}  # fmt: skip
    log.info("stopped (%s) after %d cycles; log %s", service.stop_reason, service.timing.cycles,
             ", ".join(summary["mcap"]) or "disabled")  # fmt: skip
    if args.summary_json is not None:
        args.summary_json.write_text(json.dumps(summary, indent=1, default=str))
    return 0
