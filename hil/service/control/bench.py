"""Benchmark: streamed target in → valve command out, in real time (`python -m hil.service.control.bench`).

The service and the simulated rig run as `hil demo` runs them (one process, virtual CAN bus, Zenoh on loopback); a
second Zenoh session in this process switches the service to stream mode, arms it, and streams targets at 50 Hz
along a line. The service measures each target from its arrival (its Zenoh callback) to the end of the send of the
first valve command computed with it, and reports the figures in `hil ctl status` (targets.latency_us), read here
at the end. A target waits for the next cycle boundary, so the latency is up to one period plus the cycle's
compute; the Zenoh hop before the callback (loopback TCP) is not in it.
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
import threading
import time
from dataclasses import replace
from types import SimpleNamespace
from typing import Any

import numpy as np


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _operate(endpoint: str, seconds: float, rate_hz: float, out: dict[str, Any]) -> None:
    from hil.service.ctl import NoServiceError, request
    from hil.service.schemas import encode
    from hil.service.telemetry import TelemetrySettings, open_session

    args = SimpleNamespace(prefix="eiknn/leg", wait=30.0, connect=endpoint)
    host, port = endpoint.removeprefix("tcp/").rsplit(":", 1)
    deadline = time.monotonic() + 120
    while True:  # connect once the service listens: a session opened before retries its link only slowly
        try:
            socket.create_connection((host, int(port)), timeout=1.0).close()
            break
        except OSError:
            if time.monotonic() > deadline:
                out["error"] = f"the service never listened on {endpoint}"
                return
            time.sleep(0.1)
    session = open_session(TelemetrySettings(listen=(), connect=(endpoint,)))
    try:
        deadline = time.monotonic() + 60
        while request(session, args, "status", {})["status"]["state"] != "inactive":
            if time.monotonic() > deadline:
                raise NoServiceError("the service never became inactive")
            time.sleep(0.05)
        for command in ("stream", "arm"):
            reply = request(session, args, command, {})
            if not reply["ok"]:
                raise NoServiceError(f"{command} refused: {reply['reason']}")
        while (status := request(session, args, "status", {})["status"])["phase"] != "track":
            if status["state"] != "active":
                raise NoServiceError(f"left active before tracking: {status['state']} {status['fault']}")
            time.sleep(0.05)
        publisher = session.declare_publisher("eiknn/leg/target")
        t_end = time.monotonic() + seconds
        i = 0
        while time.monotonic() < t_end:
            x = 0.10 + 0.03 * np.sin(2 * np.pi * i / 150)  # a 30 mm sway every 3 s
            publisher.put(encode({"x": float(x), "y": -0.66, "seq": i}))
            i += 1
            time.sleep(0.02)
        status = request(session, args, "status", {})["status"]
        out.update(rate_hz=rate_hz, targets=status["targets"], state=status["state"], fault=status["fault"],
                   sent=i)  # fmt: skip
        publisher.undeclare()
    except (NoServiceError, KeyError) as exc:  # the run failed (a fault under load): say so instead of figures
        out["error"] = str(exc)
    finally:
        session.close()


def measure(rate_hz: float, seconds: float) -> dict[str, Any]:
    from firmware_sim.firmware import FirmwareConfig
    from hil.service.closed_loop import run_realtime
    from hil.service.config import load_config
    from hil.service.telemetry import TelemetryPublisher

    port = _free_port()
    config = load_config()
    config = replace(config, control=replace(config.control, rate_hz=rate_hz),
                     estimator=replace(config.estimator, max_age_s=max(0.05, 2.5 / rate_hz)),
                     logging=replace(config.logging, enabled=False),
                     telemetry=replace(config.telemetry, listen=(f"tcp/127.0.0.1:{port}",)))  # fmt: skip
    out: dict[str, Any] = {}
    operator = threading.Thread(target=_operate, args=(f"tcp/127.0.0.1:{port}", seconds, rate_hz, out), daemon=True)
    operator.start()
    result, _, _ = run_realtime(config, seconds + 25, firmware=FirmwareConfig(command_timeout=max(0.05, 5 / rate_hz)),
                                telemetry=TelemetryPublisher(config.telemetry), arm=False)  # fmt: skip
    operator.join(5)
    out["cycle"] = {"achieved_hz": result.achieved_hz, "misses": result.deadline_misses,
                    "compute_us": result.timing.get("compute_us")}  # fmt: skip
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hil.service.control.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--rates", type=float, nargs="+", default=[200.0, 1000.0])
    parser.add_argument("--seconds", type=float, default=10.0, help="of streaming per rate")
    args = parser.parse_args(argv)
    rows = []
    for rate in args.rates:
        r = measure(rate, args.seconds)
        rows.append(r)
        lat = r.get("targets", {}).get("latency_us", {})
        print(f"{rate:6g} Hz: target-in -> command-out p50 {lat.get('p50', float('nan')):7.0f} us, "
              f"p99 {lat.get('p99', float('nan')):7.0f} us, max {lat.get('max', float('nan')):7.0f} us "
              f"({lat.get('n', 0)} of {r.get('sent', 0)} targets); period {1e6 / rate:.0f} us; achieved "
              f"{r['cycle']['achieved_hz']:.1f} Hz, state {r.get('state')} {r.get('fault') or ''}"
              + (f"; failed: {r['error']}" if "error" in r else ""), flush=True)
    print(json.dumps(rows, default=str), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
