"""Access control of the control interface: with the shipped TLS + ACL example (hil/config/zenoh-tls-acl.json5), a
monitor's certificate lets it subscribe to the telemetry but not command: its `hil ctl arm` is denied and the state
does not change, while the operator's certificate reaches the service. Real Zenoh sessions on loopback with mutual
TLS; the service is the real runner on a virtual bus (no rig: it stays starting, which every command can see)."""

from __future__ import annotations

import json
import shutil
import threading
from pathlib import Path

import can
import pytest
from test_telemetry import REPO, _free_port, _make_certificates

from hil import cli
from hil.service.closed_loop import build_controller
from hil.service.config import load_config
from hil.service.runner import Service
from hil.service.telemetry import TelemetryPublisher, TelemetrySettings


def _client_file(folder: Path, name: str, port: int) -> Path:
    """A client's copy of the example: its own certificate, connecting to the service."""
    tls = {"root_ca_certificate": str(folder / "ca.pem"), "enable_mtls": True,
           "connect_private_key": str(folder / f"{name}.key"), "connect_certificate": str(folder / f"{name}.pem")}
    path = folder / f"{name}.json5"
    path.write_text(json.dumps({"mode": "peer", "listen": {"endpoints": []},
                                "connect": {"endpoints": [f"tls/127.0.0.1:{port}"]},
                                "transport": {"link": {"tls": tls}}}))  # fmt: skip
    return path


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI to make throw-away certificates")
def test_only_the_operator_may_command_a_monitor_arm_is_denied_and_changes_nothing(tmp_path: Path, capsys) -> None:
    _make_certificates(tmp_path)
    port = _free_port()
    text = (REPO / "hil" / "config" / "zenoh-tls-acl.json5").read_text()
    service_file = tmp_path / "service.json5"
    service_file.write_text(text.replace("/etc/eiknn-hil/tls", str(tmp_path)).replace(":7447", f":{port}"))
    config = load_config()
    controller = build_controller(config)
    channel = f"acl-{port}"
    bus = can.Bus(interface="virtual", channel=channel)
    service = Service(controller, bus, None, TelemetryPublisher(TelemetrySettings(config_file=service_file)))
    loop = threading.Thread(target=service.run, daemon=True)
    loop.start()
    monitor, operator = _client_file(tmp_path, "monitor", port), _client_file(tmp_path, "operator", port)
    try:
        assert cli.main(["ctl", "--config", str(operator), "--json", "status"]) == 0
        before = json.loads(capsys.readouterr().out)["status"]
        assert cli.main(["ctl", "--config", str(monitor), "--wait", "2", "arm"]) == 2
        assert "access control" in capsys.readouterr().err
        assert not controller.lifecycle.armed
        assert cli.main(["ctl", "--config", str(operator), "--json", "status"]) == 0
        after = json.loads(capsys.readouterr().out)["status"]
        assert after["state"] == before["state"] == "starting" and after["armed_by"] is None
        # the operator's arm reaches the service: refused there, by the rules (no feedback), not by the ACL
        assert cli.main(["ctl", "--config", str(operator), "arm"]) == 1
        assert "starting" in capsys.readouterr().err
        # and the monitor still watches
        assert cli.main(["monitor", "--config", str(monitor), "--count", "1", "--timeout", "20"]) == 0
    finally:
        service.request_stop()
        loop.join(10)
        bus.shutdown()
