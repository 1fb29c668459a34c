"""Replay source of `hil view LOG.mcap`: a finished or crashed log played through the same server as live.

The log holds every cycle; the live view sees the telemetry publisher's decimation of it. `decimated` applies the
same rule (hil.service.telemetry): per period of log time, the latest record of each periodic channel and every
/events record, so a replay shows what the live view showed. The batches are then paced by log time (at `speed`
times real time) and go through the same `LegPicture.update` as live samples, stamped with the wall clock when
they are sent. Crashed files are read up to their last complete chunk (hil.service.mcap_log.read_log).
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from hil.service import schemas
from hil.service.telemetry import EVENTS
from hil.view.picture import LegPicture
from hil.view.server import ViewServer

Record = tuple[int, str, dict[str, Any]]


def in_log_order(log: dict[str, list[tuple[int, dict[str, Any]]]]) -> list[Record]:
    """Every record of every channel, ordered by log time (stable within a channel)."""
    records = [(t, channel, record) for channel, items in log.items() for t, record in items]
    records.sort(key=lambda r: r[0])
    return records


def decimated(records: list[Record], rate_hz: float) -> Iterator[tuple[int, list[tuple[str, dict[str, Any]]]]]:
    """(log time of the batch's end, [(channel, record), ...]) per period of 1/rate_hz: events first, then the
    latest record of each periodic channel, as the telemetry publisher sends them."""
    if not records:
        return
    period = int(1e9 / rate_hz)
    end = records[0][0] + period
    events: list[tuple[str, dict[str, Any]]] = []
    latest: dict[str, dict[str, Any]] = {}
    for t, channel, record in records:
        if t >= end:
            if events or latest:
                yield end, [*events, *latest.items()]
                events, latest = [], {}
            end += ((t - end) // period + 1) * period  # skip empty periods: a quiet log has nothing to send
        if channel == EVENTS:
            events.append((channel, record))
        elif channel in schemas.CHANNELS:
            latest[channel] = record
    if events or latest:
        yield end, [*events, *latest.items()]


def play(server: ViewServer, log: dict[str, list[tuple[int, dict[str, Any]]]], paths: list[Path], speed: float,
         rate_hz: float, stop: threading.Event, exit_at_end: bool) -> int:  # fmt: skip
    records = in_log_order(log)
    span = (records[-1][0] - records[0][0]) / 1e9
    names = ", ".join(map(str, paths))
    print(f"hil view: serving {server.url}; {names}: {len(records)} records over {span:.1f} s; playback starts "
          "when a Foxglove client subscribes", file=sys.stderr, flush=True)
    if not server.wait_for_client(stop):
        return 0
    picture = LegPicture()
    start_wall, start_log = time.monotonic(), records[0][0]
    batches = 0
    for t_end, batch in decimated(records, rate_hz):
        delay = start_wall + (t_end - start_log) / 1e9 / speed - time.monotonic()
        if stop.wait(max(0.0, delay)):
            return 0
        stamp = time.time_ns()
        for channel, record in batch:
            server.publish(picture.update(channel, record, schemas.encode(record), stamp), stamp)
        batches += 1
    print(f"hil view: end of the log ({batches} batches at {rate_hz:g} Hz played at {speed:g}x)"
          + ("" if exit_at_end else "; serving the last picture until Ctrl-C"), file=sys.stderr, flush=True)
    if not exit_at_end:
        stop.wait()
    return 0
