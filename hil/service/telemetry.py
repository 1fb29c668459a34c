"""Zenoh telemetry beside the control cycle, never blocking it.

The cycle calls `TelemetryPublisher.submit(channel, record)` with a channel of `hil.service.schemas.CHANNELS`
("/state", "/energy", ...), or `submit_records` with a cycle's records (hil.cycle.cycle_records: the dictionaries of
the cycles this thread publishes are built here, the others never). Decimation is done here, not by the caller:
periodic channels keep only their latest record (one slot per channel, a newer record replaces an unpublished one
and is counted as superseded), and a background thread publishes the slots at `rate_hz`. `/events` records are
queued (bounded; a full queue drops and counts) and every one is published. Each channel is published as JSON on the
key `<key_prefix><channel>`, e.g. `eiknn/leg/state`, with `CongestionControl.DROP`, so a slow or absent subscriber
never holds the thread back.

Network: multicast and gossip scouting are always off, and the endpoints are explicit (`tcp/127.0.0.1:7447` by
default): nothing leaves the machine unless the operator names an endpoint. With `config_file` (JSON5, e.g. TLS and
access control, see hil/config/zenoh-tls-acl.json5) the file defines mode and endpoints; `listen`/`connect` here
are then ignored.
"""

from __future__ import annotations

import collections
import contextlib
import json
import logging
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from hil.cycle.cycle_records import RecordsLostError
from hil.service import schemas

log = logging.getLogger(__name__)

EVENTS = "/events"  # published one by one, never decimated


@dataclass(frozen=True)
class TelemetrySettings:
    enabled: bool = True
    rate_hz: float = 20.0  # publication rate of the periodic channels (decimation of the 1-2 kHz cycle)
    key_prefix: str = "eiknn/leg"
    mode: str = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    config_file: Path | None = None  # JSON5 Zenoh configuration (TLS, access control); defines mode and endpoints
    queue_size: int = 1024  # /events waiting for the publisher thread
    control: bool = True  # answer control commands on this session (hil.service.control; docs/control.md)

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"telemetry rate_hz must be positive, got {self.rate_hz}")
        if self.mode not in ("peer", "client", "router"):
            raise ValueError(f"telemetry mode {self.mode!r}: use peer, client or router")
        if not self.key_prefix or self.key_prefix.endswith("/") or "*" in self.key_prefix:
            raise ValueError(f"telemetry key_prefix {self.key_prefix!r}: a key expression like eiknn/leg, "
                             "without wildcards or a trailing /")
        if self.queue_size <= 0:
            raise ValueError(f"telemetry queue_size must be positive, got {self.queue_size}")


@dataclass(frozen=True)
class TelemetryStats:
    enabled: bool
    published: int  # puts handed to Zenoh
    superseded: int  # periodic records replaced by a newer one before publication (decimation, by design)
    dropped: int  # /events lost: queue full or publisher stopped
    rejected: int  # records for an unknown channel or not JSON-serialisable
    errors: int  # puts that Zenoh refused
    last_error: str | None


class TelemetrySetupError(Exception):
    """The Zenoh session could not be opened; the message says what to do."""


def config_entries(settings: TelemetrySettings) -> list[tuple[str, str]]:
    """The (key, JSON5 value) pairs inserted into the Zenoh configuration. Values are JSON5 literals."""
    entries = [("scouting/multicast/enabled", "false"), ("scouting/gossip/enabled", "false")]
    if settings.config_file is None:
        entries += [("mode", json.dumps(settings.mode)),
                    ("listen/endpoints", json.dumps(list(settings.listen))),
                    ("connect/endpoints", json.dumps(list(settings.connect))),
                    # an absent peer must never make open() wait for it
                    ("connect/exit_on_failure", "false"), ("listen/exit_on_failure", "true")]
    return entries


def zenoh_config(settings: TelemetrySettings) -> zenoh.Config:
    if settings.config_file is not None:
        try:
            config = zenoh.Config.from_file(str(settings.config_file))
        except zenoh.ZError as exc:
            raise TelemetrySetupError(f"Zenoh config {settings.config_file}: {exc}; fix the JSON5 file "
                                      "(see hil/config/zenoh-tls-acl.json5)") from exc
    else:
        config = zenoh.Config()
    for key, value in config_entries(settings):
        config.insert_json5(key, value)
    return config


def open_session(settings: TelemetrySettings) -> zenoh.Session:
    """Open a Zenoh session for `settings`, or raise TelemetrySetupError with what to do."""
    config = zenoh_config(settings)
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        where = settings.config_file or f"listen {list(settings.listen)}, connect {list(settings.connect)}"
        raise TelemetrySetupError(f"Zenoh session ({where}): {exc}; is another process listening on that port? "
                                  "choose other endpoints or disable telemetry") from exc


class TelemetryPublisher:
    """Publishes cycle records on Zenoh at a decimated rate from a background thread."""

    def __init__(self, settings: TelemetrySettings) -> None:
        self.settings = settings
        self._lock = threading.Lock()
        self._latest: dict[str, dict[str, Any]] = {}
        self._latest_cycle: Mapping[str, dict[str, Any]] | None = None  # built here, at the publishing rate
        self._events: collections.deque[dict[str, Any]] = collections.deque()
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._session: zenoh.Session | None = None
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._accepting = False
        self._published = self._superseded = self._dropped = self._rejected = self._errors = 0
        self._last_error: str | None = None

    def key(self, channel: str) -> str:
        return self.settings.key_prefix + channel

    # ---- cycle side --------------------------------------------------------------------------------------------
    def submit(self, channel: str, record: dict[str, Any]) -> bool:
        """Hand over the latest record of `channel`; never blocks. False when it was dropped or rejected (counted).
        The record is not copied: hand over a fresh dict each time."""
        with self._lock:
            if not self._accepting:
                if self.settings.enabled and channel == EVENTS:  # periodic records are not losses: newer ones come
                    self._dropped += 1
                return False
            if channel == EVENTS:
                if len(self._events) >= self.settings.queue_size:
                    self._dropped += 1
                    return False
                self._events.append(record)
            elif channel in schemas.CHANNELS:
                self._superseded += channel in self._latest
                self._latest[channel] = record
            else:
                self._rejected += 1
                return False
            return True

    def submit_records(self, records: Mapping[str, dict[str, Any]]) -> bool:
        """Hand over a cycle's records (channel → record, hil.cycle.cycle_records.CycleRecords): the publisher
        thread builds the dictionaries of the latest cycle it publishes only; never blocks."""
        with self._lock:
            if not self._accepting:
                return False
            self._superseded += len(records) if self._latest_cycle is not None else 0
            self._latest_cycle = records
            return True

    def wait_for_subscribers(self, channels: tuple[str, ...], timeout: float) -> bool:
        """Wait until Zenoh routes each of `channels` to at least one subscriber; False on timeout or before
        start(). Puts with no route are dropped, so a short run started before a subscriber's declaration has
        arrived would publish to nobody."""
        deadline = time.monotonic() + timeout
        return all(channel in self._publishers and
                   _wait_matched(self._publishers[channel], max(0.0, deadline - time.monotonic()))
                   for channel in channels)  # fmt: skip

    @property
    def session(self) -> zenoh.Session | None:
        """The open session (None before start() and after stop()): the control interface shares it."""
        return self._session

    def stats(self) -> TelemetryStats:
        return TelemetryStats(self.settings.enabled, self._published, self._superseded, self._dropped,
                              self._rejected, self._errors, self._last_error)

    # ---- lifecycle ---------------------------------------------------------------------------------------------
    def start(self) -> None:
        """Open the session (raises TelemetrySetupError), declare the publishers and start the thread."""
        if not self.settings.enabled or self._thread is not None:
            return
        self._session = open_session(self.settings)
        for channel in schemas.CHANNELS:
            self._publishers[channel] = self._session.declare_publisher(
                self.key(channel), encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=zenoh.CongestionControl.DROP)
        self._accepting = True
        self._thread = threading.Thread(target=self._run, name="zenoh-telemetry", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 1.0) -> None:
        """Publish what is pending, close the session. Idempotent. Always close: a session left open (with a
        subscriber in the process) keeps a non-daemon Zenoh thread and the process would hang at exit."""
        with self._lock:
            self._accepting = False
        self._stopping.set()
        if self._thread is not None:
            self._thread.join(timeout)
        session, self._session = self._session, None
        if session is not None:
            for publisher in self._publishers.values():
                publisher.undeclare()
            self._publishers.clear()
            session.close()

    # ---- publisher thread --------------------------------------------------------------------------------------
    def _run(self) -> None:
        period = 1.0 / self.settings.rate_hz
        deadline = time.monotonic()
        while True:
            stopping = self._stopping.wait(max(0.0, deadline - time.monotonic()))
            deadline = max(deadline + period, time.monotonic())  # skip ahead after a stall, no burst
            with self._lock:
                latest, self._latest = self._latest, {}
                cycle, self._latest_cycle = self._latest_cycle, None
                events = list(self._events)
                self._events.clear()
            for record in events:
                self._put(EVENTS, record)
            if cycle is not None:
                # RecordsLostError: more than the record ring behind the cycle; a newer cycle comes
                with contextlib.suppress(RecordsLostError):
                    latest = {**{channel: cycle[channel] for channel in cycle}, **latest}
            for channel, record in latest.items():
                self._put(channel, record)
            if stopping:
                return

    def _put(self, channel: str, record: dict[str, Any]) -> None:
        try:
            payload = schemas.encode(record)
        except (TypeError, ValueError):
            self._rejected += 1
            return
        try:
            self._publishers[channel].put(payload)
            self._published += 1
        except zenoh.ZError as exc:
            self._errors += 1
            self._last_error = str(exc)
            if self._errors == 1 or self._errors % 1000 == 0:
                log.error("Zenoh put on %s failed %d times; latest: %s", self.key(channel), self._errors, exc)


def _wait_matched(publisher: zenoh.Publisher, timeout: float) -> bool:
    matched = threading.Event()
    listener = publisher.declare_matching_listener(lambda status: status.matching and matched.set())
    try:  # the status is read after the listener exists, so a match in between is not missed
        return publisher.matching_status.matching or matched.wait(timeout)
    finally:
        listener.undeclare()


def measure(n: int = 200_000) -> dict[str, float]:
    """Cost of `submit` on the calling thread with a live session and its thread publishing (a benchmark)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    publisher = TelemetryPublisher(TelemetrySettings(listen=(f"tcp/127.0.0.1:{port}",)))
    publisher.start()
    try:
        costs = []
        channels = ("/state", "/energy", "/foot", "/timing")
        for i in range(n):
            record = schemas.EXAMPLES[channels[i % 4]]
            start = time.perf_counter_ns()
            publisher.submit(channels[i % 4], record)
            costs.append(time.perf_counter_ns() - start)
    finally:
        publisher.stop()
    costs.sort()
    stats = publisher.stats()
    return {"submit_p50_us": costs[n // 2] / 1e3, "submit_p99_us": costs[int(n * 0.99)] / 1e3,
            "submit_p999_us": costs[int(n * 0.999)] / 1e3, "submit_max_us": costs[-1] / 1e3, "messages": n,
            "published": stats.published, "superseded": stats.superseded}


if __name__ == "__main__":
    for key, value in measure().items():
        print(f"{key}: {value:.3f}" if isinstance(value, float) else f"{key}: {value}")
