"""Zenoh telemetry against real sessions on 127.0.0.1: a subscriber in another process (the docs example as it is),
an unreachable peer, the TLS + access-control example config, and `hil monitor`."""

from __future__ import annotations

import json
import queue
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from host_speed import scaled, slowdown

from hil import cli
from hil.service import schemas
from hil.service.monitor import render, summary_line
from hil.service.telemetry import (
    TelemetryPublisher,
    TelemetrySettings,
    TelemetrySetupError,
    config_entries,
)

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "telemetry.md"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _doc_example() -> str:
    text = DOC.read_text()
    start = text.index("```python", text.index("<!-- subscriber-example")) + len("```python\n")
    return text[start:text.index("```", start)]


def _lines(stream: object) -> queue.SimpleQueue[str]:
    lines: queue.SimpleQueue[str] = queue.SimpleQueue()
    threading.Thread(target=lambda: [lines.put(line) for line in stream], daemon=True).start()  # type: ignore[attr-defined]
    return lines


@pytest.fixture
def publisher() -> Iterator[tuple[TelemetryPublisher, str]]:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    pub = TelemetryPublisher(TelemetrySettings(listen=(endpoint,), rate_hz=50))
    pub.start()
    try:
        yield pub, endpoint
    finally:
        pub.stop()


def _feed_until(pub: TelemetryPublisher, done: threading.Event, channels: tuple[str, ...]) -> None:
    """Submit like a cycle (fresh records) until `done`, so a late subscriber still gets samples."""
    cycle = 0
    while not done.wait(0.005) and cycle < 4000:
        for ch in channels:
            pub.submit(ch, {**schemas.EXAMPLES[ch], "cycle": cycle})
        cycle += 1


def test_the_documented_subscriber_receives_state_health_energy_in_another_process(publisher, tmp_path) -> None:
    pub, endpoint = publisher
    script = tmp_path / "subscriber.py"
    script.write_text(_doc_example())
    assert len(_doc_example().strip().splitlines()) <= 12
    child = subprocess.Popen([sys.executable, str(script), endpoint], stdout=subprocess.PIPE, text=True)
    done = threading.Event()
    feeder = threading.Thread(target=_feed_until, args=(pub, done, ("/state", "/health", "/energy")))
    feeder.start()
    got: dict[str, dict] = {}
    try:
        lines = _lines(child.stdout)
        deadline = time.monotonic() + 30
        while len(got) < 3 and time.monotonic() < deadline:
            try:
                key, _, payload = lines.get(timeout=1).partition(" ")
            except queue.Empty:
                continue
            # the example prints the Python repr of the decoded JSON; the key is what matters here
            got[key] = {"line": payload}
    finally:
        done.set()
        feeder.join()
        child.kill()
        child.wait(10)
    assert set(got) == {"eiknn/leg/state", "eiknn/leg/health", "eiknn/leg/energy"}
    assert "'s_filt'" in got["eiknn/leg/state"]["line"] and "'e_fric'" in got["eiknn/leg/energy"]["line"]


def test_payloads_follow_the_schemas(publisher) -> None:
    pub, endpoint = publisher
    config = zenoh.Config()
    for key, value in config_entries(TelemetrySettings(listen=(), connect=(endpoint,))):
        config.insert_json5(key, value)
    received: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
    with zenoh.open(config) as session, session.declare_subscriber(
            "eiknn/leg/**", lambda s: received.put((str(s.key_expr), s.payload.to_bytes()))):
        done = threading.Event()
        feeder = threading.Thread(target=_feed_until, args=(pub, done, tuple(schemas.CHANNELS)))
        feeder.start()
        seen: dict[str, dict] = {}
        try:
            deadline = time.monotonic() + 30
            while len(seen) < len(schemas.CHANNELS) and time.monotonic() < deadline:
                with_timeout = received.get(timeout=30)
                seen[with_timeout[0]] = json.loads(with_timeout[1])
        finally:
            done.set()
            feeder.join()
    assert set(seen) == {"eiknn/leg" + ch for ch in schemas.CHANNELS}
    for channel in schemas.CHANNELS:
        assert schemas.problems(channel, seen["eiknn/leg" + channel]) == []


def test_unreachable_peer_submit_stays_non_blocking_and_stop_is_prompt() -> None:
    pub = TelemetryPublisher(TelemetrySettings(listen=(f"tcp/127.0.0.1:{_free_port()}",),
                                               connect=(f"tcp/127.0.0.1:{_free_port()}",), queue_size=8))
    pub.start()
    for i in range(20_000):  # a cycle's worth of submits with nobody listening and the connect peer absent
        assert pub.submit("/state", {**schemas.EXAMPLES["/state"], "cycle": i})
    accepted_events = sum(pub.submit("/events", dict(schemas.EXAMPLES["/events"])) for _ in range(100))
    assert not pub.submit("/nonsense", {})
    stopped = threading.Event()
    limit = scaled(1.0, slowdown())  # 1 s on the build machine idle, times the host's slowdown now
    threading.Thread(target=lambda: (pub.stop(), stopped.set()), daemon=True).start()
    assert stopped.wait(limit), f"stop() did not return within {limit:.1f} s"
    stats = pub.stats()
    assert stats.dropped == 100 - accepted_events > 0  # the event queue of 8 overflowed, counted
    assert stats.rejected == 1
    assert stats.superseded >= 19_000  # decimation: most periodic records were replaced before publication
    assert not pub.submit("/events", {})  # after stop: dropped, counted, no exception
    assert pub.stats().dropped == stats.dropped + 1


def test_port_in_use_is_a_clear_setup_error(publisher) -> None:
    _, endpoint = publisher
    with pytest.raises(TelemetrySetupError, match="another process"):
        TelemetryPublisher(TelemetrySettings(listen=(endpoint,))).start()


def test_docs_carry_the_schema_tables() -> None:
    assert schemas.markdown() in DOC.read_text(), "regenerate the tables: python -m hil.service.schemas"


def _make_certificates(folder: Path) -> None:
    def run(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=folder, check=True, capture_output=True)

    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem", "-days", "2",
        "-subj", "/CN=eiknn-lab-ca")
    (folder / "ext.cnf").write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    for name in ("service", "monitor", "intruder", "operator"):
        run("req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key", "-out", f"{name}.csr",
            "-subj", f"/CN=eiknn-{name}")
        run("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
            "-out", f"{name}.pem", "-days", "2", "-extfile", "ext.cnf")


def _tls_client(folder: Path, name: str, port: int) -> zenoh.Session:
    config = zenoh.Config()
    tls = "transport/link/tls/"
    for key, value in [*config_entries(TelemetrySettings(listen=(), connect=(f"tls/127.0.0.1:{port}",))),
                       (tls + "root_ca_certificate", json.dumps(str(folder / "ca.pem"))),
                       (tls + "connect_private_key", json.dumps(str(folder / f"{name}.key"))),
                       (tls + "connect_certificate", json.dumps(str(folder / f"{name}.pem"))),
                       (tls + "enable_mtls", "true")]:
        config.insert_json5(key, value)
    return zenoh.open(config)


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI to make throw-away certificates")
def test_tls_acl_example_config_admits_the_monitor_and_denies_others(tmp_path: Path) -> None:
    _make_certificates(tmp_path)
    port = _free_port()
    text = (REPO / "hil" / "config" / "zenoh-tls-acl.json5").read_text()
    assert "/etc/eiknn-hil/tls" in text and "tls/127.0.0.1:7447" in text
    config_file = tmp_path / "service.json5"  # the example, with this test's certificates and port
    config_file.write_text(text.replace("/etc/eiknn-hil/tls", str(tmp_path)).replace(":7447", f":{port}"))
    pub = TelemetryPublisher(TelemetrySettings(config_file=config_file, rate_hz=50))
    pub.start()
    counts = {"monitor": 0, "intruder": 0}
    try:
        with _tls_client(tmp_path, "monitor", port) as monitor, _tls_client(tmp_path, "intruder", port) as intruder:
            subs = {"monitor": monitor.declare_subscriber("eiknn/leg/**"),
                    "intruder": intruder.declare_subscriber("eiknn/leg/**")}
            assert intruder.info.peers_zid(), "the intruder's certificate is valid: TLS admits it, ACL filters it"
            deadline = time.monotonic() + 20
            while counts["monitor"] < 20 and time.monotonic() < deadline:
                pub.submit("/state", dict(schemas.EXAMPLES["/state"]))
                time.sleep(0.005)
                for name, sub in subs.items():
                    while sub.try_recv() is not None:
                        counts[name] += 1
    finally:
        pub.stop()
    assert counts["monitor"] >= 20
    assert counts["intruder"] == 0


def test_monitor_prints_samples(publisher, capsys) -> None:
    pub, endpoint = publisher
    done = threading.Event()
    feeder = threading.Thread(target=_feed_until, args=(pub, done, ("/state", "/energy")))
    feeder.start()
    try:
        assert cli.main(["monitor", "--connect", endpoint, "--count", "4", "--json", "--timeout", "30"]) == 0
        raw = capsys.readouterr().out.splitlines()
        assert cli.main(["monitor", "--connect", endpoint, "--once", "--timeout", "30"]) == 0
        human = capsys.readouterr().out.splitlines()
    finally:
        done.set()
        feeder.join()
    assert len(raw) == 4
    for line in raw:
        key, payload = line.split(" ", 1)
        assert schemas.problems(key.removeprefix("eiknn/leg"), json.loads(payload)) == []
    assert len(human) == 1 and human[0].split()[0] in ("state", "energy")


def test_monitor_without_service_times_out_with_a_message(capsys) -> None:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    assert cli.main(["monitor", "--connect", endpoint, "--count", "1", "--timeout", "0.5"]) == 1
    assert "no telemetry" in capsys.readouterr().err
    assert cli.main(["monitor", "--connect", "nonsense", "--once"]) == 2


def test_monitor_view_formats_every_channel() -> None:
    lines = render(dict(schemas.EXAMPLES), "tcp/127.0.0.1:7447", 8)
    assert len(lines) == 2 + len(schemas.CHANNELS)
    assert "s [mm] 21.1 34.9 30.1" in summary_line("/state", schemas.EXAMPLES["/state"])
    assert "error 0.28 mm" in summary_line("/foot", schemas.EXAMPLES["/foot"])
    assert "loss [J] 3.30 3.65 0.48" in summary_line("/energy", schemas.EXAMPLES["/energy"])


def test_wait_for_subscribers_reports_whether_a_route_exists(publisher) -> None:
    pub, endpoint = publisher
    assert not pub.wait_for_subscribers(("/state",), timeout=0.2)  # nobody has subscribed
    assert not TelemetryPublisher(TelemetrySettings()).wait_for_subscribers(("/state",), timeout=0.0)  # not started
    config = zenoh.Config()
    for key, value in config_entries(TelemetrySettings(listen=(), connect=(endpoint,))):
        config.insert_json5(key, value)
    with zenoh.open(config) as session, session.declare_subscriber("eiknn/leg/state", lambda s: None):
        assert pub.wait_for_subscribers(("/state",), timeout=30)
        assert not pub.wait_for_subscribers(("/energy",), timeout=0.2)  # routed per key, not per session
