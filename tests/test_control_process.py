"""The lab workflow across processes: `hil demo --wait-arm` (rig and service) operated by `hil ctl` processes over
Zenoh on loopback; the demo's MCAP read back. No sleeps: every wait polls with a deadline."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from host_speed import scaled, slowdown

from hil.service.mcap_log import read_log

# 20 s of slow motion: still moving when the second load comes
F_CSV = "t,x,y\n0,0.10,-0.65\n10,0.16,-0.65\n20,0.10,-0.65\n"
G_CSV = "t,x,y\n0,0.16,-0.62\n4,0.10,-0.62\n"
OUTSIDE_CSV = "t,x,y\n0,0.10,-0.65\n4,1.10,-0.65\n"  # 1.1 m forward: beyond the leg's reach


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ctl(endpoint: str, *args: str, wait: float = 3.0) -> tuple[int, dict[str, Any] | None, str]:
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "ctl", "--connect", endpoint, "--wait", str(wait),
                           "--json", *args], capture_output=True, text=True, timeout=60)  # fmt: skip
    reply = json.loads(proc.stdout) if proc.stdout.strip() else None
    return proc.returncode, reply, proc.stderr


def poll_status(endpoint: str, until: Any, timeout: float, demo: subprocess.Popen[str]) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    last: Any = None
    while time.monotonic() < deadline:
        assert demo.poll() is None, f"the demo ended early: {demo.communicate()}"
        rc, reply, err = ctl(endpoint, "status", wait=1.0)
        last = (rc, reply, err)
        if rc == 0 and reply is not None and until(reply["status"]):
            return reply["status"]
    raise AssertionError(f"status never matched within {timeout} s; last: {last}")


@contextmanager
def demo_waiting_for_arm(tmp_path: Path, seconds: float = 45) -> Iterator[tuple[str, subprocess.Popen[str]]]:
    """`hil demo --wait-arm` on the simulated clock, paced to the wall clock (the machine's load cannot starve the
    rig; the real-time loop with hil ctl: tests/test_control_access.py, the VM rig scenario); its endpoint. At the
    end of the block SIGINT ends it, as its --seconds would, and it must exit 0; its MCAP is in tmp_path/logs.
    ``seconds`` is for the build machine idle: the block's hil ctl calls are processes whose start is CPU time, so the
    demo runs as much longer as the host is slower now (tests/host_speed.py), rather than end under them."""
    port = free_port()
    seconds = scaled(seconds, slowdown())
    demo = subprocess.Popen([sys.executable, "-m", "hil.cli", "demo", "--wait-arm", "--lockstep", "--seconds",
                             f"{seconds:g}", "--port", str(port), "--rate", "100", "--log-dir", str(tmp_path / "logs")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    out = err = ""
    try:
        yield f"tcp/127.0.0.1:{port}", demo
        demo.send_signal(signal.SIGINT)
        out, err = demo.communicate(timeout=60)
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.communicate()
    assert demo.returncode == 0, (out, err)


def test_lab_workflow_wait_arm_load_arm_refusals_disarm_and_the_log(tmp_path: Path) -> None:
    for name, text in (("F", F_CSV), ("G", G_CSV), ("outside", OUTSIDE_CSV)):
        (tmp_path / f"{name}.csv").write_text(text)
    with demo_waiting_for_arm(tmp_path) as (endpoint, demo):
        status = poll_status(endpoint, lambda s: s["state"] == "inactive", 60, demo)
        assert status["armed_by"] is None and status["mode"] == "trajectory"

        rc, reply, err = ctl(endpoint, "load", str(tmp_path / "F.csv"))
        assert rc == 0 and reply["ok"] and reply["status"]["trajectory"] == "F", (rc, reply, err)
        assert poll_status(endpoint, lambda s: True, 10, demo)["trajectory"] == "F"

        rc, reply, err = ctl(endpoint, "arm")
        assert rc == 0 and reply["state"] == "active", (rc, reply, err)
        status = poll_status(endpoint, lambda s: s["state"] == "active", 5, demo)
        assert "hil ctl" in status["armed_by"]

        rc, reply, err = ctl(endpoint, "load", str(tmp_path / "G.csv"))  # while moving
        assert rc == 1 and not reply["ok"] and "moving" in reply["reason"], (rc, reply, err)
        assert len(err.strip().splitlines()) == 1 and "moving" in err

        rc, reply, err = ctl(endpoint, "load", str(tmp_path / "outside.csv"))
        assert rc != 0 and not reply["ok"] and "workspace" in reply["reason"], (rc, reply, err)
        status = poll_status(endpoint, lambda s: True, 10, demo)
        assert status["state"] == "active" and status["trajectory"] == "F"  # unchanged

        rc, reply, err = ctl(endpoint, "disarm")
        assert rc == 0 and reply["state"] == "inactive" and reply["status"]["armed_by"] is None, (rc, reply, err)
    (log,) = sorted((tmp_path / "logs").glob("*.mcap"))
    commands = [r for _, r in read_log(log)["/events"] if r.get("kind") == "command"]
    assert [(r["command"], r["ok"]) for r in commands] == [
        ("load", True), ("arm", True), ("load", False), ("load", False), ("disarm", True)]
    assert all("hil ctl" in r["client"] for r in commands)
    assert "moving" in commands[2]["reason"] and "workspace" in commands[3]["reason"]


def test_no_service_at_the_endpoint_is_exit_2_within_a_few_seconds() -> None:
    slow = slowdown()
    start = time.monotonic()
    rc, reply, err = ctl(f"tcp/127.0.0.1:{free_port()}", "status")
    assert rc == 2 and reply is None and "no Zenoh peer" in err
    took = time.monotonic() - start
    print(f"no service: exit 2 after {took:.1f} s (host slowdown {slow:.2f})")
    assert took < 3 + scaled(12, slow)  # --wait 3 s (wall clock) plus the interpreter's start (CPU)
    rc, _, err = ctl("nonsense", "arm")
    assert rc == 2 and "endpoint" in err


def test_ctl_flags_before_or_after_the_command_print_the_same(tmp_path: Path) -> None:
    """`hil ctl status --json` and `hil ctl --json status` (and --connect on either side): one reply, printed alike.
    The JSON differs only in the cycle counter, which runs on between the two queries."""

    def run(*args: str) -> tuple[int, str, str]:
        proc = subprocess.run([sys.executable, "-m", "hil.cli", *args], capture_output=True, text=True, timeout=60)
        return proc.returncode, proc.stdout, proc.stderr

    def without_cycle(text: str) -> dict[str, Any]:
        reply = json.loads(text)
        del reply["status"]["cycle"]
        return reply

    with demo_waiting_for_arm(tmp_path, seconds=30) as (endpoint, demo):
        poll_status(endpoint, lambda s: s["state"] == "inactive", 60, demo)
        after = run("ctl", "status", "--json", "--connect", endpoint, "--wait", "10")
        before = run("ctl", "--json", "--connect", endpoint, "--wait", "10", "status")
        outside = run("--json", "--connect", endpoint, "ctl", "status", "--wait", "10")  # hil's own, before ctl
        assert after[0] == before[0] == outside[0] == 0, (after, before, outside)
        assert without_cycle(after[1]) == without_cycle(before[1]) == without_cycle(outside[1])
        assert without_cycle(after[1])["state"] == "inactive" and after[2] == before[2] == ""
        text_after = run("ctl", "status", "--connect", endpoint, "--wait", "10")
        text_before = run("ctl", "--connect", endpoint, "status", "--wait", "10")
        assert text_after == text_before and text_after[1].startswith("status: accepted; state inactive"), text_after
