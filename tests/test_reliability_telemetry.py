"""Reliability: telemetry trouble never reaches the control cycle.

The service runs in real time (1 kHz, virtual bus) with its Zenoh publisher in four conditions: a subscriber that
keeps up (the reference), no subscriber at all, a subscriber whose callback is slow (another process, 50 ms per
sample), and a configured peer that is unreachable (a closed port). The conditions are measured in interleaved
blocks (one round = one block of each condition, the order rotated from round to round so that no condition always
comes first: without it the reference, first in every round, read up to 30 % slower than its repeat), so load
changes on the machine hit all of them alike. The figure is, per round, the ratio of each condition's p99 compute
time (drain + step + send + publish) to the reference's in the same round; its median over the rounds (the median,
because a burst of foreign load can land on any single block and move its p99 by a factor of 3) must stay within
10 % plus the noise floor. A second reference block per round (an A/A comparison) measures that floor: two identical
conditions differed by 1-29 % here even on an idle machine (a p99 of ~750 cycles rests on ~8 of them), so the bound
is 1.10 plus that difference, and the test skips only when the difference passes 25 % (nothing useful can be
resolved then). The conditions measured 0.55-0.8 of the reference (a subscriber that keeps up costs the publisher
most); a publisher that blocked the cycle would read several times it.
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
ROUNDS = 7
BLOCK_S = 0.8  # s at 1 kHz: ~750 cycles, so a p99 rests on ~8 samples rather than ~2
MIN_CYCLES = 500  # per condition and round, after the start-up transient: a p99 of fewer says little
MAX_BLOCKS = 4
MAX_NOISE = 0.25  # A/A difference of the median p99 ratio beyond which the test skips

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
                proc.wait(timeout=2)
            except subprocess.TimeoutExpired:  # the slow one may still be sleeping through its backlog
                proc.kill()
                proc.wait()


def settings_for(condition: str, endpoints: dict[str, str]) -> TelemetrySettings:
    own = (f"tcp/127.0.0.1:{free_port()}",)
    connect = {"reference": (endpoints["fast"],), "reference again": (endpoints["fast"],), "absent": (),
               "slow": (endpoints["slow"],),
               "unreachable": (f"tcp/127.0.0.1:{free_port()}",)}[condition]  # nothing listens on that port
    return TelemetrySettings(rate_hz=100.0, key_prefix=PREFIX, listen=own, connect=connect)


def block(condition: str, endpoints: dict[str, str]) -> tuple[list[float], int]:
    """Compute times (µs) of at least MIN_CYCLES cycles under the condition, and the messages published. A
    block that a burst of foreign load left with fewer cycles is run again (one CI run had under 50 in 0.3 s)."""
    times: list[float] = []
    published = 0
    for _ in range(MAX_BLOCKS):
        bus = can.Bus(interface="virtual", channel=f"rel-{uuid.uuid4().hex[:8]}")
        publisher = TelemetryPublisher(settings_for(condition, endpoints))
        service = Service(build_controller(Config()), bus, None, publisher)
        try:
            service.run(duration=BLOCK_S)
        finally:
            bus.shutdown()
        times += service.timing.compute_us[50:]  # skip the start-up transient
        published += publisher.stats().published
        if len(times) >= MIN_CYCLES:
            return times, published
    pytest.skip(f"machine too loaded: {len(times)} cycles of '{condition}' in {MAX_BLOCKS} blocks of {BLOCK_S} s "
                f"at 1 kHz (p99 needs {MIN_CYCLES})")


@pytest.mark.quiet  # p99 ratios: the machine to itself (tests/conftest.py)
def test_absent_slow_or_unreachable_subscribers_leave_the_cycle_p99_unchanged(subscribers: dict[str, str]) -> None:
    conditions = ("reference", "absent", "reference again", "slow", "unreachable")
    rounds: list[dict[str, float]] = []
    published: dict[str, int] = dict.fromkeys(conditions, 0)
    for r in range(ROUNDS):
        p99 = {}
        for condition in conditions[r % len(conditions) :] + conditions[: r % len(conditions)]:
            times, n = block(condition, subscribers)
            p99[condition] = float(np.percentile(times, 99))
            published[condition] += n
        rounds.append(p99)
    ratios = {c: float(np.median([r[c] / r["reference"] for r in rounds])) for c in conditions}
    print("p99 compute us, median over rounds:", {c: round(float(np.median([r[c] for r in rounds])), 1)
                                                  for c in conditions},
          "median ratio:", {c: round(v, 3) for c, v in ratios.items()})  # fmt: skip
    assert all(published[c] > 0 for c in conditions)  # the publisher really ran in every condition
    noise = abs(ratios["reference again"] - 1.0)
    if noise > MAX_NOISE:
        pytest.skip(f"machine too loaded to resolve anything: two identical reference conditions differ by "
                    f"{100 * noise:.0f} % (median p99 ratio {ratios['reference again']:.3f})")
    for condition in ("absent", "slow", "unreachable"):
        assert ratios[condition] <= 1.10 + noise, (condition, ratios)
