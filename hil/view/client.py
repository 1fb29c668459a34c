"""A minimal Foxglove WebSocket client (subprotocol `foxglove.sdk.v1`): checks and benchmarks of `hil view`.

Speaks the protocol as the Foxglove app does: reads `serverInfo` and `advertise` (JSON text frames), sends a JSON
`subscribe`, and reads binary message data (opcode 1, u32 subscription id, u64 log time in ns, payload). Payloads
are decoded with the schema the server advertised: protobuf from its FileDescriptorSet (the SDK's own schemas such
as foxglove.FrameTransforms), JSON as JSON. Needs the test extra (`websockets`, `protobuf`).

`python -m hil.view.client ws://127.0.0.1:8765 --seconds 10` prints what each topic delivered and at what rate.
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import json
import struct
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 1  # opcode of a binary server message carrying a subscribed channel's message
_HEADER = struct.Struct("<BIQ")  # opcode, subscription id, log time (ns)


@dataclass(frozen=True)
class Received:
    topic: str
    log_time: int  # ns, as the server stamped it
    message: Any  # a protobuf message, or the JSON value


def _protobuf_class(schema_name: str, schema_b64: str) -> Any:
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


class FoxgloveClient:
    def __init__(self, url: str, timeout: float = 10.0) -> None:
        self._stack = contextlib.ExitStack()  # websockets 17: a connection is used as a context manager
        self._ws: ClientConnection = self._stack.enter_context(
            connect(url, subprotocols=[SUBPROTOCOL], open_timeout=timeout, max_size=None))
        self.channels: dict[int, dict[str, Any]] = {}
        self.closed = False
        self._subscriptions: dict[int, dict[str, Any]] = {}
        self._decoders: dict[int, Any] = {}
        self.server_info = self._text(timeout)
        if self.server_info.get("op") != "serverInfo":
            raise ConnectionError(f"{url}: expected serverInfo first, got {self.server_info.get('op')}")

    def _text(self, timeout: float) -> dict[str, Any]:
        while True:
            frame = self._ws.recv(timeout=timeout)
            if isinstance(frame, str):
                return json.loads(frame)

    def _handle_text(self, op: dict[str, Any]) -> None:
        if op.get("op") == "advertise":
            for channel in op["channels"]:
                self.channels[int(channel["id"])] = channel

    def subscribe(self, topics: list[str] | None = None, timeout: float = 10.0) -> None:
        """Subscribe to ``topics`` (None: all of the first advertisement) once the server has advertised each
        (raises TimeoutError otherwise)."""
        deadline = time.monotonic() + timeout
        while not self.channels or not set(topics or ()) <= {c["topic"] for c in self.channels.values()}:
            self._handle_text(self._text(max(0.01, deadline - time.monotonic())))
        subscriptions = []
        for channel_id, channel in self.channels.items():
            if topics is None or channel["topic"] in topics:
                sid = len(self._subscriptions) + 1
                self._subscriptions[sid] = channel
                if channel["encoding"] == "protobuf":
                    self._decoders[sid] = _protobuf_class(channel["schemaName"], channel["schema"])
                subscriptions.append({"id": sid, "channelId": channel_id})
        self._ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))

    def receive(self, timeout: float) -> Received | None:
        """The next message of a subscribed channel, or None after ``timeout`` seconds without one or once the
        server has closed the connection (``closed``)."""
        if self.closed:
            return None
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                frame = self._ws.recv(timeout=left)
            except TimeoutError:
                return None
            except ConnectionClosed:  # the server stopped (a replay at its end): nothing more will come
                self.closed = True
                return None
            if isinstance(frame, str):
                self._handle_text(json.loads(frame))
                continue
            opcode, sid, log_time = _HEADER.unpack_from(frame)
            if opcode != MESSAGE_DATA or sid not in self._subscriptions:
                continue
            payload = frame[_HEADER.size:]
            decoder = self._decoders.get(sid)
            message = decoder.FromString(payload) if decoder is not None else json.loads(payload)
            return Received(self._subscriptions[sid]["topic"], log_time, message)
        return None

    def close(self) -> None:
        self._stack.close()

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m hil.view.client", description=__doc__.splitlines()[0])
    parser.add_argument("url", nargs="?", default="ws://127.0.0.1:8765")
    parser.add_argument("--seconds", type=float, default=10.0, help="how long to receive (default 10 s)")
    args = parser.parse_args()
    counts: Counter[str] = Counter()
    with FoxgloveClient(args.url) as client:
        client.subscribe()
        end = time.monotonic() + args.seconds
        while (left := end - time.monotonic()) > 0:
            if (got := client.receive(left)) is not None:
                counts[got.topic] += 1
    for topic, n in sorted(counts.items()):
        print(f"{topic:<12} {n:6d} messages  {n / args.seconds:6.1f} Hz")


if __name__ == "__main__":
    main()
