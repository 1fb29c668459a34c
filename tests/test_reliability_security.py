"""Reliability: nothing of the service is reachable from outside the machine by default.

The shipped configuration's Zenoh session is opened for real and the sockets it created in this process are read
from /proc (socket inodes of our file descriptors, looked up in /proc/self/net/*): every listening TCP socket is on
127.0.0.1, and there is no UDP socket at all (multicast scouting would open one on 7446; gossip needs none but is off
in the configuration too). The TLS + access-control example (hil/config/zenoh-tls-acl.json5) is opened, with
certificates made for the test, by
tests/test_telemetry.py::test_tls_acl_example_config_admits_the_monitor_and_denies_others.
"""

from __future__ import annotations

import os
import socket
from dataclasses import replace
from pathlib import Path

import pytest

from hil.service.config import load_config
from hil.service.telemetry import TelemetryPublisher, config_entries

REPO = Path(__file__).resolve().parent.parent
TCP_LISTEN = "0A"


def socket_inodes() -> set[str]:
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue  # closed meanwhile
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    return inodes


def sockets_by_inode() -> dict[str, tuple[str, str, str]]:
    """inode -> (protocol, local address as in /proc, state) for every inet socket of the namespace."""
    found = {}
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        with open(f"/proc/self/net/{proto}") as f:
            for line in f.readlines()[1:]:
                cols = line.split()
                found[cols[9]] = (proto, cols[1], cols[3])
    return found


def address(proto: str, local: str) -> tuple[str, int]:
    host, port = local.split(":")
    raw = bytes.fromhex(host)
    if proto.endswith("6"):
        words = b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4))
        return socket.inet_ntop(socket.AF_INET6, words), int(port, 16)
    return socket.inet_ntop(socket.AF_INET, raw[::-1]), int(port, 16)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_shipped_zenoh_configuration_listens_on_loopback_only_without_scouting() -> None:
    shipped = load_config().telemetry
    assert shipped.enabled and shipped.config_file is None and shipped.connect == ()
    assert all(ep.startswith("tcp/127.0.0.1:") for ep in shipped.listen), shipped.listen
    entries = dict(config_entries(shipped))
    assert entries["scouting/multicast/enabled"] == "false" and entries["scouting/gossip/enabled"] == "false"
    # the shipped host, a free port: a parallel CI job may hold 7447
    settings = replace(shipped, listen=tuple(ep.rsplit(":", 1)[0] + f":{free_port()}" for ep in shipped.listen))
    before = socket_inodes()
    publisher = TelemetryPublisher(settings)
    publisher.start()
    try:
        new = socket_inodes() - before
        table = sockets_by_inode()
        opened = [(table[i][0], *address(*table[i][:2]), table[i][2]) for i in new if i in table]
    finally:
        publisher.stop()
    print("sockets opened by the Zenoh session:", opened)
    listening = [s for s in opened if s[0].startswith("tcp") and s[3] == TCP_LISTEN]
    assert listening, "the session must listen on its configured endpoint"
    assert all(host == "127.0.0.1" for _, host, _, _ in listening), listening
    assert [s for s in opened if s[0].startswith("udp")] == []  # no scouting socket (multicast 7446)
    port = int(settings.listen[0].rsplit(":", 1)[1])
    assert {p for _, _, p, _ in listening} == {port}


@pytest.mark.parametrize("key", ["scouting/multicast/enabled", "scouting/gossip/enabled"])
def test_scouting_stays_off_even_with_an_operator_zenoh_file(key: str) -> None:
    settings = replace(load_config().telemetry, config_file=REPO / "hil" / "config" / "zenoh-tls-acl.json5")
    assert dict(config_entries(settings))[key] == "false"
    text = settings.config_file.read_text()
    assert "tls/127.0.0.1:7447" in text and "0.0.0.0" not in text and "[::]" not in text


def test_the_socket_inspection_sees_udp_and_listening_sockets() -> None:
    """Control for the test above: a UDP socket and a listening TCP socket of this process are found (loopback)."""
    before = socket_inodes()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp, socket.socket() as tcp:
        udp.bind(("127.0.0.1", 0))
        tcp.bind(("127.0.0.1", 0))
        tcp.listen()
        table = sockets_by_inode()
        opened = {(table[i][0], *address(*table[i][:2]), table[i][2]) for i in socket_inodes() - before}
        assert ("udp", "127.0.0.1", udp.getsockname()[1], "07") in opened
        assert ("tcp", "127.0.0.1", tcp.getsockname()[1], TCP_LISTEN) in opened
