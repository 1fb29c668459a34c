"""The Foxglove WebSocket server of `hil view` (foxglove-sdk): one context, its channels, `publish`.

Channels: `/tf` (foxglove.FrameTransforms), `/scene` (foxglove.SceneUpdate), `/foot_error` (JSON), and one JSON
channel per service channel (`/state`, `/command`, `/energy`, ...) with the service's own JSON schema
(`hil.service.schemas`), so Foxglove's plot and state panels read the records by their documented field names.
Messages nobody subscribes to cost the SDK nothing beyond the call; a slow client loses the oldest data messages
(the SDK's per-client backlog), never the view's pace.
"""

from __future__ import annotations

import threading
from typing import Any

import foxglove
from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
from foxglove.websocket import ServerListener

from hil.service import schemas
from hil.view.picture import FOOT_ERROR, FOOT_ERROR_SCHEMA, SCENE, TF


class ServerStartError(Exception):
    """The WebSocket server could not listen (a port in use, an address not of this machine: the user's input, exit
    2); the message says what to do."""


class _Subscribed(ServerListener):
    """Sets an event when a client subscribes to any channel (a replay waits for it: unsent is lost)."""

    def __init__(self) -> None:
        self.event = threading.Event()  # the other callbacks: the protocol's, which do nothing

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.event.set()


class ViewServer:
    def __init__(self, host: str, port: int, name: str) -> None:
        self.context = foxglove.Context()
        self._listener = _Subscribed()
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port, context=self.context,
                                                 server_listener=self._listener)  # fmt: skip
        except RuntimeError as exc:
            why = str(exc).removeprefix("FoxgloveError: ")
            if "in use" in why:
                raise ServerStartError(f"Foxglove server on {host}:{port}: port {port} is in use (another hil view "
                                       "or a Foxglove bridge?); stop it or pick another with --port") from None
            raise ServerStartError(f"Foxglove server on {host}:{port}: {why}; use --host 127.0.0.1 or an address "
                                   "of this machine") from None
        self.url = f"ws://{host}:{self._server.port}"
        self._channels: dict[str, Any] = {
            TF: FrameTransformsChannel(TF, context=self.context),
            SCENE: SceneUpdateChannel(SCENE, context=self.context),
            FOOT_ERROR: foxglove.Channel(FOOT_ERROR, schema=FOOT_ERROR_SCHEMA, context=self.context),
        }
        for channel in schemas.CHANNELS:
            schema = foxglove.Schema(name=schemas.CHANNELS[channel]["title"], encoding=schemas.SCHEMA_ENCODING,
                                     data=schemas.schema_bytes(channel))  # fmt: skip
            self._channels[channel] = foxglove.Channel(channel, schema=schema,
                                                       message_encoding=schemas.MESSAGE_ENCODING,
                                                       context=self.context)  # fmt: skip

    @property
    def port(self) -> int:
        return self._server.port

    def wait_for_client(self, stop: threading.Event) -> bool:
        """Block until a client subscribes to a channel (True) or ``stop`` is set (False)."""
        while not self._listener.event.wait(0.1):
            if stop.is_set():
                return False
        return True

    def publish(self, messages: list[tuple[str, Any]], stamp_ns: int) -> None:
        for topic, message in messages:
            channel = self._channels.get(topic)
            if channel is None:  # a channel this version of the view does not know: nothing to show it with
                continue
            if isinstance(message, dict):
                message = schemas.encode(message)
            channel.log(message, log_time=stamp_ns)

    def stop(self) -> None:
        self._server.stop()
