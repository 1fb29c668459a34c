"""Reliability: telemetry trouble never reaches the control cycle.

The service runs in real time (1 kHz, virtual bus) with its Zenoh publisher in four conditions: a subscriber that
keeps up (the reference), no subscriber at all, a subscriber whose callback is slow (another process, 50 ms per
sample), and a configured peer that is unreachable (a closed port). The conditions are measured in interleaved
blocks, so load changes on the machine hit all of them alike; the figure is the ratio of each condition's p99
compute time (drain + step + send + publish) to the reference's, which must stay within 10 %.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import textwrap
import uuid
from collections.abc import Iterator

import can
import numpy as np
import pytest

from hil.service.closed_loop import build_controller
from hil.service.config import Config
from hil.service.runner import Service
from hil.service.telemetry import TelemetryPublisher, TelemetrySettings

PREFIX = "eiknn/rel"
ROUNDS = 6
BLOCK_S = 0.4

SUBSCRIBER = textwrap.dedent("""
    import json, sys, time, zenoh
    endpoint, delay = sys.argv[1], float(sys.argv[2])
    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(sys.argv[3] + "/**", lambda sample: time.sleep(delay))
        print("ready", flush=True)
        sys.stdin.read()  # until the test closes our stdin
        sub.undeclare()
""")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def subscribers() -> Iterator[dict[str, str]]:
    """A fast and a slow subscriber process, each listening on its own loopback port."""
    procs, endpoints = [], {}
    try:
        for name, delay in (("fast", 0.0), ("slow", 0.05)):
            endpoint = f"tcp/127.0.0.1:{free_port()}"
            proc = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, endpoint, str(delay), PREFIX],
                                    stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)  # fmt: skip
            procs.append(proc)
            assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
            endpoints[name] = endpoint
        yield endpoints
    finally:
        for proc in procs:
            if proc.stdin is not None:
                proc.stdin.close()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()


def settings_for(condition: str, endpoints: dict[str, str]) -> TelemetrySettings:
    own = (f"tcp/127.0.0.1:{free_port()}",)
    connect = {"reference": (endpoints["fast"],), "absent": (), "slow": (endpoints["slow"],),
               "unreachable": (f"tcp/127.0.0.1:{free_port()}",)}[condition]  # nothing listens on that port
    return TelemetrySettings(rate_hz=100.0, key_prefix=PREFIX, listen=own, connect=connect)


def block(condition: str, endpoints: dict[str, str]) -> tuple[list[float], int]:
    bus = can.Bus(interface="virtual", channel=f"rel-{uuid.uuid4().hex[:8]}")
    publisher = TelemetryPublisher(settings_for(condition, endpoints))
    service = Service(build_controller(Config()), bus, None, publisher)
    try:
        service.run(duration=BLOCK_S)
    finally:
        bus.shutdown()
    return service.timing.compute_us[50:], publisher.stats().published  # skip the start-up transient


def test_absent_slow_or_unreachable_subscribers_leave_the_cycle_p99_unchanged(subscribers: dict[str, str]) -> None:
    conditions = ("reference", "absent", "slow", "unreachable")
    compute: dict[str, list[float]] = {c: [] for c in conditions}
    published: dict[str, int] = dict.fromkeys(conditions, 0)
    for _ in range(ROUNDS):
        for condition in conditions:
            times, n = block(condition, subscribers)
            compute[condition] += times
            published[condition] += n
    p99 = {c: float(np.percentile(compute[c], 99)) for c in conditions}
    ratios = {c: p99[c] / p99["reference"] for c in conditions}
    print("p99 compute us:", {c: round(v, 1) for c, v in p99.items()}, "ratio:", {c: round(v, 3) for c, v in
                                                                                 ratios.items()})  # fmt: skip
    assert all(published[c] > 0 for c in conditions)  # the publisher really ran in every condition
    for condition in ("absent", "slow", "unreachable"):
        assert ratios[condition] <= 1.10, (condition, ratios)
