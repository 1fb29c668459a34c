"""`/path` beside the cycle: the path it follows, logged and published when it changes, answered to latecomers.

The cycle (or the lockstep loop) calls :meth:`PathPublisher.changed` on the few cycles whose output carries a
:class:`~hil.cycle.path_record.PathChange`: it keeps the latest and wakes this module's thread, nothing else. The
thread builds the record (hil.cycle.path_record), submits it to the MCAP log and to the telemetry publisher (its
`<prefix>/path` key, as every channel), and keeps its JSON: a queryable on `<prefix>/path` answers a `get` with it,
so a view started after the service (or after the last change) still gets the path. Changes closer together than
one telemetry period (a stream's targets) are published as the latest of them.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from typing import Any

import zenoh

from hil.cycle.path_record import PathChange, path_record
from hil.service import schemas
from hil.service.mcap_log import McapLogger
from hil.service.telemetry import TelemetryPublisher, TelemetrySettings

log = logging.getLogger(__name__)

PATH = "/path"


class PathPublisher:
    def __init__(self, key_prefix: str, logger: McapLogger | None, telemetry: TelemetryPublisher | None,
                 rate_hz: float = 20.0) -> None:  # fmt: skip
        self.key = key_prefix + PATH
        self._logger, self._telemetry = logger, telemetry
        self._interval = 1.0 / rate_hz
        self._lock = threading.Lock()
        self._pending: tuple[PathChange, int] | None = None
        self._wake = threading.Event()
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._queryable: Any = None
        self.payload: bytes | None = None  # the latest record's JSON, as a get is answered
        self.published = 0

    @classmethod
    def beside(cls, logger: McapLogger | None, telemetry: TelemetryPublisher | None) -> PathPublisher:
        """The publisher of a run with this logger and telemetry (either may be None or disabled)."""
        settings = telemetry.settings if telemetry is not None and telemetry.settings.enabled else None
        if settings is None:
            return cls(TelemetrySettings().key_prefix, logger, None)  # the telemetry's own default prefix
        return cls(settings.key_prefix, logger, telemetry, settings.rate_hz)

    # ---- cycle side --------------------------------------------------------------------------------------------
    def changed(self, change: PathChange, log_time_ns: int) -> None:
        """The path changed at this cycle (logged at ``log_time_ns``); never blocks."""
        with self._lock:
            self._pending = (change, log_time_ns)
        self._wake.set()

    # ---- lifecycle ---------------------------------------------------------------------------------------------
    def start(self, session: zenoh.Session | None) -> None:
        """Answer gets on ``session`` (None: log only) and start the thread."""
        if self._thread is not None:
            return
        if session is not None:
            self._queryable = session.declare_queryable(self.key, self._answer)
        self._thread = threading.Thread(target=self._run, name="path-publisher", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        """Publish a pending change, stop answering. Before the logger and the telemetry stop."""
        self._stopping.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout)
        if self._queryable is not None:
            with contextlib.suppress(zenoh.ZError):  # the session closed first: its entities went with it
                self._queryable.undeclare()
            self._queryable = None

    # ---- thread ------------------------------------------------------------------------------------------------
    def _run(self) -> None:
        while True:
            self._wake.wait()
            self._wake.clear()
            with self._lock:
                pending, self._pending = self._pending, None
            if pending is not None:
                self._publish(*pending)
            if self._stopping.is_set():
                with self._lock:
                    if self._pending is None:
                        return
                continue
            self._stopping.wait(self._interval)  # the changes meanwhile are published as their latest

    def _publish(self, change: PathChange, log_time_ns: int) -> None:
        try:
            record = path_record(change)
            self.payload = schemas.encode(record)
        except Exception:  # a defect here must not end the thread: the path is shown, not needed by the cycle
            log.exception("/path record of cycle %d failed", change.cycle)
            return
        if self._logger is not None:
            self._logger.submit(PATH, log_time_ns, record)
        if self._telemetry is not None:
            self._telemetry.submit(PATH, record)
        self.published += 1

    def _answer(self, query: zenoh.Query) -> None:
        """A get on `<prefix>/path` (Zenoh's callback thread): the latest record's bytes, or no reply before one."""
        try:
            payload = self.payload
            if payload is not None:
                query.reply(self.key, payload, encoding=zenoh.Encoding.APPLICATION_JSON)
        finally:
            query.drop()
