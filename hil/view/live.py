"""Live source of `hil view`: the service's telemetry from Zenoh, subscribe only.

One subscriber on `<prefix>/**` at an explicit endpoint, scouting off (as `hil monitor`): the service publishes to
it as to any other subscriber, so a view adds no work to the control cycle and any number of views may run. The
path the service follows is sent only when it changes (`/path`), so a view started later asks for it: a `get` on
`<prefix>/path` (the service's queryable answers its latest record) at start and then every PATH_ASK_S until it has
one; a `/path` put that arrives meanwhile wins over an answer. The Zenoh callbacks only queue the bytes (never
block inside a Zenoh callback); the view's thread converts and serves.
"""

from __future__ import annotations

import json
import queue
import sys
import threading
import time
from typing import Any

from hil.cli import UsageError
from hil.service.path_publisher import PATH
from hil.service.telemetry import TelemetrySettings, open_session
from hil.view.picture import LegPicture
from hil.view.server import ViewServer

_POLL_S = 0.2  # how often the loop looks at the stop flag while no sample comes
PATH_ASK_S = 1.0  # s between gets of the path while the view has none (the service not up yet, or not reached)

Sample = tuple[str, bytes, bool]  # key, payload, whether it answers the view's get (not a put)


def _ask_path(session: Any, key: str, samples: queue.SimpleQueue[Sample]) -> None:
    def on_reply(reply: Any) -> None:
        if reply.ok is not None:
            samples.put((str(reply.ok.key_expr), reply.ok.payload.to_bytes(), True))

    session.get(key, on_reply, timeout=PATH_ASK_S)


def run_live(server: ViewServer, settings: TelemetrySettings, endpoint: str, timeout: float | None,
             stop: threading.Event) -> int:  # fmt: skip
    """Serve the telemetry until ``stop``. With ``timeout``: no Zenoh peer at the endpoint within it is the user's
    input (UsageError: exit 2, as `hil ctl`), no telemetry for that long from a reached one a runtime failure (1)."""
    session = open_session(settings)  # raises TelemetrySetupError with what to do
    samples: queue.SimpleQueue[Sample] = queue.SimpleQueue()
    prefix_len = len(settings.key_prefix)
    path_key = settings.key_prefix + PATH
    picture = LegPicture()
    try:
        subscriber = session.declare_subscriber(
            f"{settings.key_prefix}/**", lambda s: samples.put((str(s.key_expr), s.payload.to_bytes(), False)))
        try:
            print(f"hil view: serving {server.url}; waiting for telemetry from {endpoint} "
                  f"({settings.key_prefix}/**)", file=sys.stderr, flush=True)
            started = last = time.monotonic()
            asked = -PATH_ASK_S
            received = 0
            while not stop.is_set():
                if picture.path is None and time.monotonic() - asked >= PATH_ASK_S:
                    asked = time.monotonic()
                    _ask_path(session, path_key, samples)
                try:
                    key, payload, answer = samples.get(timeout=_POLL_S)
                except queue.Empty:
                    if timeout is not None and time.monotonic() - last > timeout:
                        if received == 0 and not session.info.peers_zid() + session.info.routers_zid():
                            raise UsageError(f"no Zenoh peer at {endpoint} within {time.monotonic() - started:.0f} s "
                                             "(--timeout); is the service (hil run, hil demo) running with telemetry "
                                             "on, listening there? check --connect") from None
                        print(f"hil view: no telemetry from {endpoint} for {timeout:g} s; is the service running "
                              f"with telemetry enabled under the prefix {settings.key_prefix}?", file=sys.stderr)
                        return 1
                    continue
                channel = key[prefix_len:]
                if answer and (channel != PATH or picture.path is not None):
                    continue  # a put of the path came first: it is newer than any answer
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
                server.publish(picture.update(channel, record, payload, stamp), stamp)
            return 0
        finally:
            subscriber.undeclare()
    finally:
        session.close()  # always: a callback subscriber's thread would keep the process alive
