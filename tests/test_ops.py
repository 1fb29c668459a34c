"""Deployment pieces: the systemd unit, the lab-PC configuration, and the sd_notify protocol the unit relies on."""

from __future__ import annotations

import configparser
import socket
import threading
from pathlib import Path

import can
import pytest

from hil.service.closed_loop import build_controller
from hil.service.config import Config, load_config
from hil.service.runner import Notifier, Service

ROOT = Path(__file__).resolve().parent.parent


def test_lab_pc_configuration_loads_and_stays_on_loopback() -> None:
    config = load_config(ROOT / "ops" / "hil.toml")
    assert config.bus.interface == "socketcan" and config.bus.channel == "can0"
    assert config.control.arm is False  # arming is the operator's explicit act
    # the rate the lab-PC class holds, as the shipped default; a PC that cannot hold it refuses to arm (never overruns)
    assert config.control.rate_hz == load_config().control.rate_hz == 200.0
    assert config.control.allow_overrun is False
    assert all(e.startswith("tcp/127.0.0.1:") for e in config.telemetry.listen)
    assert config.telemetry.connect == ()


def test_systemd_unit_is_a_notify_service_with_a_watchdog() -> None:
    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.optionxform = str  # keys are case-sensitive
    unit.read(ROOT / "ops" / "eiknn-hil.service")
    service = unit["Service"]
    assert service["Type"] == "notify" and service["WatchdogSec"]
    assert service["Restart"] == "on-failure" and service["User"] == "eiknn"
    assert "hil run --config /etc/eiknn-hil/hil.toml" in service["ExecStart"]
    assert (ROOT / "ops" / "can-up").exists()


@pytest.fixture
def notify_socket(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(5.0)
    monkeypatch.setenv("NOTIFY_SOCKET", str(path))
    monkeypatch.setenv("WATCHDOG_USEC", "200000")  # 0.2 s: the cycle pings every 0.1 s
    yield sock
    sock.close()


def test_service_tells_systemd_ready_watchdog_and_stopping(notify_socket: socket.socket) -> None:
    controller = build_controller(Config())
    bus = can.Bus(interface="virtual", channel="notify-test")
    service = Service(controller, bus, notifier=Notifier())
    assert service.notifier.watchdog_s == pytest.approx(0.1)
    thread = threading.Thread(target=service.run, kwargs={"duration": 0.5})
    thread.start()
    messages = []
    try:
        while "STOPPING=1" not in messages:
            messages.append(notify_socket.recv(256).decode())
    finally:
        thread.join(5.0)
        bus.shutdown()
    assert messages[0] == "READY=1"
    assert messages.count("WATCHDOG=1") >= 3  # 0.5 s at one ping per 0.1 s, sent from the cycle
    assert messages[-1] == "STOPPING=1"
