"""Live source of `hil view`: the service's telemetry from Zenoh, subscribe only.

One subscriber on `<prefix>/**` at an explicit endpoint, scouting off (as `hil monitor`): the service publishes to
it as to any other subscriber, so a view adds no work to the control cycle and any number of views may run. The
Zenoh callback only queues the bytes (never block inside a Zenoh callback); the view's thread converts and serves.
"""

from __future__ import annotations

import json
import queue
import sys
import threading
import time

from hil.service.telemetry import TelemetrySettings, open_session
from hil.view.picture import LegPicture
from hil.view.server import ViewServer

_POLL_S = 0.2  # how often the loop looks at the stop flag while no sample comes


def run_live(server: ViewServer, settings: TelemetrySettings, endpoint: str, timeout: float | None,
             stop: threading.Event) -> int:  # fmt: skip
    """Serve the telemetry until ``stop``; 1 when nothing arrives for ``timeout`` seconds (as hil monitor)."""
    session = open_session(settings)  # raises TelemetrySetupError with what to do
    samples: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
    prefix_len = len(settings.key_prefix)
    picture = LegPicture()
    try:
        subscriber = session.declare_subscriber(
            f"{settings.key_prefix}/**", lambda s: samples.put((str(s.key_expr), s.payload.to_bytes())))
        try:
            print(f"hil view: serving {server.url}; waiting for telemetry from {endpoint} "
                  f"({settings.key_prefix}/**)", file=sys.stderr, flush=True)
            last = time.monotonic()
            received = 0
            while not stop.is_set():
                try:
                    key, payload = samples.get(timeout=_POLL_S)
                except queue.Empty:
                    if timeout is not None and time.monotonic() - last > timeout:
                        print(f"hil view: no telemetry from {endpoint} for {timeout:g} s; is the service running "
                              "with telemetry enabled and listening there?", file=sys.stderr)
                        return 1
                    continue
                last = time.monotonic()
                if received == 0:
                    print(f"hil view: receiving telemetry from {endpoint}", file=sys.stderr, flush=True)
                received += 1
                try:
                    record = json.loads(payload)
                except ValueError:
                    continue  # not the service's JSON: another publisher under the prefix
                if not isinstance(record, dict):
                    continue
                stamp = time.time_ns()
                server.publish(picture.update(key[prefix_len:], record, payload, stamp), stamp)
            return 0
        finally:
            subscriber.undeclare()
    finally:
        session.close()  # always: a callback subscriber's thread would keep the process alive
