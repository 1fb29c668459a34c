"""`hil view [LOG.mcap ...]`: serve the leg to Foxglove (ws://127.0.0.1:8765), live from Zenoh or from a log.

Live: subscribes to the service's telemetry (`--connect`, `--prefix`; one view per leg) and serves it until Ctrl-C
or SIGTERM. With LOG.mcap: plays the log (finished or crashed) from the first client's subscription at `--speed`
times real time, decimated to the telemetry rate as live. Open ops/foxglove/eiknn-leg.json in Foxglove.
"""

from __future__ import annotations

import argparse
import signal
import threading
from pathlib import Path

from hil.cli import UsageError
from hil.service.telemetry import TelemetrySettings

_DEFAULTS = TelemetrySettings()


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("logs", nargs="*", type=Path, metavar="LOG.mcap",
                        help="play these log files (one run) instead of the live telemetry")
    parser.add_argument("--connect", default=_DEFAULTS.listen[0], metavar="ENDPOINT",
                        help="Zenoh endpoint of the service (default %(default)s)")
    parser.add_argument("--prefix", default=_DEFAULTS.key_prefix,
                        help="key prefix of the leg's telemetry (default %(default)s); one view per leg")
    parser.add_argument("--config", type=Path, metavar="FILE",
                        help="Zenoh JSON5 config (TLS client certificates); it then defines the endpoints")
    parser.add_argument("--host", default="127.0.0.1", help="address the Foxglove server listens on "
                                                            "(default %(default)s: this machine only)")
    parser.add_argument("--port", type=int, default=8765, help="its port (default %(default)s, Foxglove's; 0: any)")
    parser.add_argument("--timeout", type=float, metavar="S",
                        help="live: give up when no telemetry arrives for S seconds: exit 2 when no Zenoh peer was "
                             "reached at --connect, 1 when the service went quiet (default: wait for it)")
    parser.add_argument("--speed", type=float, default=1.0, metavar="X",
                        help="log: play at X times real time (default 1)")
    parser.add_argument("--rate", type=float, default=_DEFAULTS.rate_hz, metavar="HZ",
                        help="log: records per channel per second, as the telemetry publishes (default %(default)g)")
    parser.add_argument("--exit-at-end", action="store_true",
                        help="log: exit when it has been played (default: keep serving the last picture)")


def _check(args: argparse.Namespace) -> None:
    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port {args.port}: allowed 0..65535")
    if not args.speed > 0:
        raise UsageError(f"--speed {args.speed:g}: must be positive (1 is real time)")
    if not args.rate > 0:
        raise UsageError(f"--rate {args.rate:g}: must be positive")
    if args.timeout is not None and not args.timeout > 0:
        raise UsageError(f"--timeout {args.timeout:g}: must be positive seconds")


def main(args: argparse.Namespace) -> int:
    import zenoh

    from hil.service.log_records import load
    from hil.service.telemetry import TelemetrySetupError
    from hil.view.live import run_live
    from hil.view.replay import play
    from hil.view.server import ServerStartError, ViewServer

    _check(args)
    log = None
    if args.logs:
        log = load(args.logs)  # UsageError: missing, not MCAP
        if not any(log.values()):
            raise UsageError(f"{', '.join(map(str, args.logs))}: no complete chunk with messages (a crash in the "
                             "first second of a run leaves nothing to read)")
    else:
        try:
            settings = TelemetrySettings(mode="peer", listen=(), connect=(args.connect,), config_file=args.config,
                                         key_prefix=args.prefix)  # fmt: skip
        except ValueError as exc:
            raise UsageError(str(exc)) from exc
    try:
        server = ViewServer(args.host, args.port, name=f"eiknn-hil view {args.prefix}")
    except ServerStartError as exc:
        raise UsageError(str(exc)) from None
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        if log is not None:
            return play(server, log, args.logs, args.speed, args.rate, stop, args.exit_at_end)
        try:
            return run_live(server, settings, args.connect, args.timeout, stop)
        except TelemetrySetupError as exc:
            raise UsageError(str(exc)) from exc
        except zenoh.ZError as exc:
            raise UsageError(f"--connect {args.connect}: not a Zenoh endpoint ({str(exc).split(':')[0]}); an "
                             "endpoint looks like tcp/127.0.0.1:7447") from exc
    finally:
        server.stop()
        for s, handler in previous.items():
            signal.signal(s, handler)
