"""`hil ctl`: operate the running service over Zenoh (docs/control.md).

    hil ctl [--connect EP] [--json] status | arm | disarm | rearm | stream | load FILE.csv | load --kind K ...
            | target X Y
    (--connect, --prefix, --config, --json and --wait may also follow the command: hil ctl status --json)

Exit status: 0 the service accepted, 1 it refused (the reason on one line), 2 bad input, or no service at the
endpoint (said within a few seconds). The default endpoint is the service's shipped one, tcp/127.0.0.1:7447, with
scouting off.
"""

from __future__ import annotations

import argparse
import getpass
import json
import os
import socket
import sys
import time
from pathlib import Path
from typing import Any

from hil.cli import UsageError, example_epilog
from hil.service.control.schemas import KINDS

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_PREFIX = "eiknn/leg"
REPLY_TIMEOUT = 30.0  # s for the reply once the service is found (a load is validated before it answers: slow CPUs)
POLL = 0.02  # s between looks at the session while waiting for the service (bounded by --wait)


class NoServiceError(Exception):
    """Nothing answers at the endpoint; exit 2 with the message."""


# ctl's commands: what each does (`hil ctl --help`) and the example its own --help ends with
COMMANDS: dict[str, tuple[str, str]] = {
    "status": ("state, fault, path, mode, who armed it", "hil ctl status --json"),
    "arm": ("start commanding (from inactive with fresh feedback; from holding: start the path)", "hil ctl arm"),
    "disarm": ("stop commanding: valves at null", "hil ctl disarm"),
    "rearm": ("clear a latched fault (then arm)", "hil ctl rearm && hil ctl arm"),
    "stream": ("follow streamed foot targets (<prefix>/target)", "hil ctl stream && hil ctl arm"),
    "load": ("load a path: a CSV file (t,x,y) or --kind with its parameters", "hil ctl load --kind gait --loop"),
    "target": ("send one streamed foot target (the service must be in stream mode)", "hil ctl target 0.12 -0.66"),
}


def add_common(parser: argparse.ArgumentParser, defaults: bool) -> None:
    """The options of every command, accepted before its name (defaults=True: `hil ctl --json status`) and after it
    (defaults=False: `hil ctl status --json`); after it, no default may overwrite what was given before."""

    def default(value: Any) -> Any:
        return value if defaults else argparse.SUPPRESS

    parser.add_argument("--connect", default=default(DEFAULT_ENDPOINT), metavar="ENDPOINT",
                        help=f"Zenoh endpoint of the service (default {DEFAULT_ENDPOINT})")
    parser.add_argument("--prefix", default=default(DEFAULT_PREFIX),
                        help=f"the service's key prefix (default {DEFAULT_PREFIX})")
    parser.add_argument("--config", type=Path, default=default(None), metavar="FILE",
                        help="Zenoh JSON5 config (TLS client certificate); it then defines the endpoints")
    parser.add_argument("--json", action="store_true", default=default(False), help="print the service's reply as JSON")
    parser.add_argument("--wait", type=float, default=default(3.0), metavar="S",
                        help="how long to look for the service before exit 2 (default 3 s)")  # fmt: skip


def configure(parser: argparse.ArgumentParser) -> None:
    add_common(parser, defaults=True)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    commands = {name: sub.add_parser(name, help=summary, description=summary, epilog=example_epilog(example),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
                for name, (summary, example) in COMMANDS.items()}  # fmt: skip
    for command in commands.values():
        add_common(command, defaults=False)
    load = commands["load"]
    load.add_argument("file", nargs="?", type=Path, metavar="FILE.csv")
    load.add_argument("--kind", choices=KINDS)
    load.add_argument("--start", type=float, nargs=2, metavar=("X", "Y"), help="table8: start foot position, m")
    load.add_argument("--end", type=float, nargs=2, metavar=("X", "Y"), help="table8: end foot position, m")
    load.add_argument("--duration", type=float, metavar="S",
                      help="table8: s per pass; gait: its period; excite: its length")
    load.add_argument("--seed", type=int, help="random: the seed")
    loop = load.add_mutually_exclusive_group()
    loop.add_argument("--loop", dest="loop", action="store_true", default=None, help="repeat the path")
    loop.add_argument("--once", dest="loop", action="store_false", help="run it once, then hold (default)")
    target = commands["target"]
    target.add_argument("x", type=float, help="foot x, m (forward from the hip)")
    target.add_argument("y", type=float, help="foot y, m (up from the hip)")
    target.add_argument("--t", type=float, default=None, metavar="S", help="be there S seconds from now")


def client_name() -> str:
    try:
        user = getpass.getuser()
    except (KeyError, OSError):
        user = "?"
    return f"hil ctl {user}@{socket.gethostname()} pid {os.getpid()}"


def load_request(args: argparse.Namespace) -> dict[str, Any]:
    """The load request from the command line (bad input: UsageError)."""
    request: dict[str, Any] = {}
    if (args.file is None) == (args.kind is None):
        raise UsageError(f"load: give a CSV file (t,x,y) or --kind {'|'.join(KINDS)}, not both")
    params = {k: v for k, v in (("start", args.start), ("end", args.end), ("duration", args.duration),
                                ("seed", args.seed)) if v is not None}  # fmt: skip
    if args.file is not None:
        if params:
            raise UsageError(f"load {args.file}: --{next(iter(params))} goes with --kind, not with a file")
        try:
            request["csv"] = args.file.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise UsageError(f"load {args.file}: cannot read it ({exc}); give a UTF-8 CSV with the header t,x,y") \
                from None
        request["name"] = args.file.stem
    else:
        request["kind"] = args.kind
        request["params"] = params
    if args.loop is not None:
        request["loop"] = args.loop
    return request


def open_client(args: argparse.Namespace) -> Any:
    import zenoh

    from hil.service.telemetry import TelemetrySettings, TelemetrySetupError, open_session

    try:
        settings = TelemetrySettings(mode="peer", listen=(), connect=(args.connect,), config_file=args.config,
                                     key_prefix=args.prefix)
        return open_session(settings)
    except (ValueError, TelemetrySetupError) as exc:
        raise UsageError(str(exc)) from None
    except zenoh.ZError as exc:
        raise UsageError(f"--connect {args.connect}: {exc}; an endpoint looks like {DEFAULT_ENDPOINT}") from None


def _matching(entity: Any) -> bool:
    status = entity.matching_status
    return bool(getattr(status, "matching", status))


def request(session: Any, args: argparse.Namespace, command: str, payload: dict[str, Any]) -> dict[str, Any]:
    """Send one command and return the service's reply (NoServiceError when none is found or none answers)."""
    key = f"{args.prefix}/control/{command}"
    deadline = time.monotonic() + args.wait
    querier = session.declare_querier(key, timeout=REPLY_TIMEOUT)
    try:
        # the queryable's declaration reaches this session shortly after the link is up: wait for it, bounded
        while not _matching(querier):
            if time.monotonic() >= deadline:
                peers = session.info.peers_zid() + session.info.routers_zid()
                if not peers:
                    raise NoServiceError(f"no Zenoh peer at {args.connect} within {args.wait:g} s; is the service "
                                    "(hil run, hil demo) running with telemetry on, listening there?")
                raise NoServiceError(f"a Zenoh node answers at {args.connect} but no service control interface "
                                f"({key}) within {args.wait:g} s: telemetry.control may be off, or access "
                                "control does not let this client see it")  # fmt: skip
            time.sleep(POLL)
        from hil.service.schemas import encode

        for reply in querier.get(payload=encode(payload)):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
            text = reply.err.payload.to_bytes().decode(errors="replace")
            raise NoServiceError(f"the service answered with an error: {text}")
    finally:
        querier.undeclare()
    raise NoServiceError(f"no reply from the service at {args.connect} within {REPLY_TIMEOUT:g} s (access control may "
                    "deny this client's commands)")


def send_target(session: Any, args: argparse.Namespace) -> dict[str, Any]:
    """Put one target, then read the status until the service counted it (received or rejected)."""
    from hil.service.schemas import encode

    before = request(session, args, "status", {"client": client_name()})
    counts = before["status"].get("targets", {})
    target: dict[str, Any] = {"x": args.x, "y": args.y}
    if args.t is not None:
        target["t"] = args.t
    deadline = time.monotonic() + args.wait
    session.put(f"{args.prefix}/target", encode(target))
    while True:
        status = request(session, args, "status", {"client": client_name()})
        now = status["status"].get("targets", {})
        if now.get("rejected", 0) > counts.get("rejected", 0):
            return {**status, "ok": False, "command": "target", "reason": now.get("last_rejection") or "rejected"}
        if now.get("received", 0) > counts.get("received", 0):
            return {**status, "ok": True, "command": "target", "reason": None}
        if time.monotonic() >= deadline:
            raise NoServiceError(f"the service did not count the target within {args.wait:g} s")
        time.sleep(POLL)


def describe(reply: dict[str, Any]) -> str:
    s = reply.get("status", {})
    line = f"{reply.get('command')}: {'accepted' if reply.get('ok') else 'refused'}; state {reply.get('state')}"
    if s.get("fault"):
        line += f" (fault {s['fault']}{': ' + s['fault_detail'] if s.get('fault_detail') else ''})"
    line += f", {s.get('mode')} {s.get('trajectory')!r}"
    if s.get("staged"):
        line += " (staged: arm starts it)"
    if s.get("phase") and s.get("state") == "active":
        line += f", {'holding at its end' if s.get('holding') else s['phase']}"
    if s.get("armed_by"):
        line += f", armed by {s['armed_by']}"
    plan = (s.get("plan") or {}) if reply.get("command") in ("status", "load") else {}  # what a path was given
    if plan.get("start_deg") is not None:
        line += f"; start hip {plan['start_deg']:.1f}° (searched)"
    if plan.get("trim"):
        line += f", trim on {plan['trim']['trim_nonzero']} of {plan['trim']['trim_segments']} segments " \
                f"({100 * plan['trim']['trim_saving']:.1f} % less model-P energy)"
    leg = s.get("leg") or {}
    if leg.get("file"):
        line += f"; leg {leg['file']} ({leg['digest']})"
    if leg.get("mismatch"):
        line += f"; warning: its model was trained on leg {leg['model_digest']}, not on the service's {leg['digest']}"
    rate = s.get("rate") if reply.get("command") == "status" else None  # hil run's start-up check of its cycle
    if rate and rate.get("holds") is False:
        would = f"{rate['would_hold_hz']:g} Hz would" if rate.get("would_hold_hz") else "no rate down to 5 Hz would"
        line += (f"; {rate['rate_hz']:g} Hz does not hold here (compute p99 {rate['compute_p99_us']:.0f} µs, misses "
                 f"{rate['miss_pct']:.2f} % against {rate['bare_miss_pct']:.2f} % bare; {would})")  # fmt: skip
    elif rate and rate.get("holds"):
        line += f"; {rate['rate_hz']:g} Hz holds (compute p99 {rate['compute_p99_us']:.0f} µs)"
    elif rate and rate.get("measuring"):
        line += f"; measuring whether {rate['rate_hz']:g} Hz holds here (its first second)"
    return line


def main(args: argparse.Namespace) -> int:
    payload = load_request(args) if args.command == "load" else {}
    payload["client"] = client_name()
    if not args.wait > 0:
        raise UsageError(f"--wait {args.wait}: must be positive")
    session = open_client(args)
    try:
        reply = send_target(session, args) if args.command == "target" else request(session, args, args.command,
                                                                                     payload)
    except NoServiceError as exc:
        print(f"hil ctl: {exc}", file=sys.stderr)
        return 2
    finally:
        session.close()
    if args.json:
        print(json.dumps(reply))
    else:
        print(describe(reply))
    if not reply.get("ok"):
        reason = " ".join(str(reply.get("reason") or "refused").split())
        print(f"hil ctl {args.command}: {'invalid' if reply.get('invalid') else 'refused'}: {reason}",
              file=sys.stderr)
        return 2 if reply.get("invalid") else 1
    return 0
