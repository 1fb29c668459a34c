"""`hil monitor`: show the service's live telemetry from Zenoh in the terminal.

Subscribes to `<prefix>/**` at an explicit endpoint (no scouting). Live view: refreshing lines (plain ANSI).
Print mode for scripts and tests: `--count N` (or `--once`) prints N samples, one line each, and exits;
`--json` prints the raw payloads.
"""

from __future__ import annotations

import argparse
import json
import queue
import sys
import time
from pathlib import Path
from typing import Any

from hil.cli import UsageError

_CLEAR = "\x1b[H\x1b[2J"
_REDRAW_S = 0.1


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--connect", default="tcp/127.0.0.1:7447", metavar="ENDPOINT",
                        help="Zenoh endpoint of the service (default %(default)s)")
    parser.add_argument("--prefix", default="eiknn/leg", help="key prefix of the telemetry (default %(default)s)")
    parser.add_argument("--config", type=Path, metavar="FILE",
                        help="Zenoh JSON5 config (TLS client certificates); it then defines the endpoints")
    parser.add_argument("--count", type=int, metavar="N", help="print N samples, one per line, then exit")
    parser.add_argument("--once", action="store_true", help="print one sample and exit (same as --count 1)")
    parser.add_argument("--json", action="store_true", help="print the raw JSON payloads")
    parser.add_argument("--timeout", type=float, metavar="S",
                        help="give up (exit 1) when no sample arrives for S seconds")


def _fmt(values: Any, scale: float = 1.0, digits: int = 1) -> str:
    if not isinstance(values, list):
        return "-"
    return " ".join("-" if v is None else f"{v * scale:.{digits}f}" for v in values)


def summary_line(channel: str, record: dict[str, Any]) -> str:
    """One line a person reads: the channel's essentials with units."""
    if channel == "/state":
        return (f"state    s [mm] {_fmt(record.get('s_filt'), 1e3)}  v [mm/s] {_fmt(record.get('v_filt'), 1e3)}  "
                f"p1 [bar] {_fmt(record.get('p1'), 1e-5)}  p2 [bar] {_fmt(record.get('p2'), 1e-5)}")
    if channel == "/energy":
        loss = [sum(x) for x in zip(*(record.get(k) or [0.0] * 3 for k in ("e_valve", "e_pipe", "e_fric")),
                                    strict=True)]
        return (f"energy   loss [J] {_fmt(loss, 1, 2)}  hydraulic [J] {_fmt(record.get('e_hyd_meas'), 1, 1)}  "
                f"fric [W] {_fmt(record.get('p_fric'), 1, 2)}")
    if channel == "/health":
        rejected = sum((record.get("rejected") or {}).values())
        return (f"health   {record.get('state')}  fault {record.get('fault') or '-'}  rejected {rejected}  "
                f"log dropped {record.get('log_dropped', 0)}  telemetry dropped {record.get('telemetry_dropped', 0)}")
    if channel == "/timing":
        return (f"timing   period {record.get('period_us', 0):.0f} us  jitter {record.get('jitter_us', 0):.0f} us  "
                f"compute {record.get('compute_us', 0):.0f} us  overruns {record.get('overruns', 0)}")
    if channel == "/foot":
        d, a = record.get("desired") or [0.0, 0.0], record.get("actual") or [0.0, 0.0]
        err = ((d[0] - a[0]) ** 2 + (d[1] - a[1]) ** 2) ** 0.5 if None not in (*d, *a) else float("nan")
        return f"foot     desired [mm] {_fmt(d, 1e3)}  actual [mm] {_fmt(a, 1e3)}  error {err * 1e3:.2f} mm"
    if channel == "/setpoint":
        return f"setpoint theta [rad] {_fmt(record.get('theta'), 1, 3)}  s_ref [mm] {_fmt(record.get('s_ref'), 1e3)}"
    if channel == "/command":
        return f"command  u [V] {_fmt(record.get('u'), 1, 2)}  enabled {record.get('enabled')}"
    if channel == "/path":
        if record.get("mode") == "stream":
            return f"path     stream, target [mm] {_fmt(record.get('target'), 1e3)}"
        start = record.get("t_start")
        return (f"path     {record.get('name')}: {len(record.get('points') or [])} points over "
                f"{record.get('duration', 0):.2f} s{' looped' if record.get('loop') else ''}, "
                + ("not followed yet" if start is None else f"followed since t = {start:.2f} s"))
    if channel == "/events":
        return f"event    {record.get('kind')}: {record.get('text')}"
    return f"{channel.lstrip('/'):<8} {json.dumps(record)}"


def render(latest: dict[str, dict[str, Any]], endpoint: str, received: int) -> list[str]:
    """The live view: one line per channel seen so far, in the schema order."""
    from hil.service import schemas

    lines = [f"eiknn-hil telemetry from {endpoint}  ({received} samples)", ""]
    lines += [summary_line(ch, latest[ch]) for ch in schemas.CHANNELS if ch in latest and ch != "/events"]
    if "/events" in latest:
        lines.append(summary_line("/events", latest["/events"]))
    return lines


def main(args: argparse.Namespace) -> int:
    import zenoh

    from hil.service.telemetry import TelemetrySettings, TelemetrySetupError, open_session

    count = 1 if args.once else args.count
    if count is not None and count < 1:
        raise UsageError("--count must be at least 1")
    try:
        settings = TelemetrySettings(mode="peer", listen=(), connect=(args.connect,), config_file=args.config,
                                     key_prefix=args.prefix)
        session = open_session(settings)
    except (ValueError, TelemetrySetupError) as exc:
        raise UsageError(str(exc)) from exc
    except zenoh.ZError as exc:
        raise UsageError(f"--connect {args.connect}: {exc}; an endpoint looks like tcp/127.0.0.1:7447") from exc
    samples: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
    prefix_len = len(args.prefix)
    try:
        # never block inside a Zenoh callback: hand the bytes over and return
        subscriber = session.declare_subscriber(
            f"{args.prefix}/**", lambda s: samples.put((str(s.key_expr), s.payload.to_bytes())))
        try:
            return _show(samples, prefix_len, count, args)
        finally:
            subscriber.undeclare()
    finally:
        session.close()  # always: a callback subscriber's thread would keep the process alive


def _show(samples: queue.SimpleQueue[tuple[str, bytes]], prefix_len: int, count: int | None,
          args: argparse.Namespace) -> int:
    latest: dict[str, dict[str, Any]] = {}
    received = 0
    last_draw = 0.0
    while count is None or received < count:
        try:
            key, payload = samples.get(timeout=args.timeout if args.timeout else _REDRAW_S)
        except queue.Empty:
            if args.timeout:
                print(f"hil monitor: no telemetry from {args.connect} for {args.timeout:g} s; is the service "
                      "running with telemetry enabled and listening there?", file=sys.stderr)
                return 1
            continue
        received += 1
        channel = key[prefix_len:]
        if count is not None:
            if args.json:
                print(key, payload.decode(errors="replace"), flush=True)
            else:
                print(summary_line(channel, json.loads(payload)), flush=True)
            continue
        latest[channel] = json.loads(payload)
        if time.monotonic() - last_draw >= _REDRAW_S:
            last_draw = time.monotonic()
            body = ([f"{k} {json.dumps(v)}" for k, v in latest.items()] if args.json
                    else render(latest, args.connect, received))
            sys.stdout.write(_CLEAR + "\n".join(body) + "\n")
            sys.stdout.flush()
    return 0
