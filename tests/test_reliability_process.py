"""Reliability: the service process under SIGTERM and SIGKILL, and with its log folder full.

- SIGTERM to `hil run` → exit 0 within 1 s (times the host's measured slowdown, tests/host_speed.py), the MCAP
  file finished, its last /command a null command, the Zenoh session closed (an open session keeps a non-daemon
  thread: the process could not exit at all).
- In process: a stop requested from another thread while the leg is moving → the last VALVE_CMD on the bus (seen
  by a second virtual bus) is the null command.
- SIGKILL during logging → the next start recovers the file with every message older than max_loss_s (1 s).
- The log folder on a full tmpfs → the cycle keeps running; /health says logging is degraded and counts drops.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

import can
import numpy as np
import pytest
from host_speed import scaled, slowdown

from firmware_sim.firmware import FirmwareConfig, Rig
from firmware_sim.main import run as run_rig_realtime
from hil.codec import CODEC, ValveCommand
from hil.cycle.controller import CycleOutput
from hil.leg.drive import joint_angle
from hil.leg.params import LEG
from hil.service.closed_loop import HOME_DISPLACEMENT, build_controller
from hil.service.config import Config, load_config
from hil.service.mcap_log import LogSettings, McapLogger, is_finished, read_log
from hil.service.runner import Service

REPO = Path(__file__).resolve().parent.parent
HIL = [str(Path(sys.executable).with_name("hil")), "run"]  # the installed command
VALVE_CMD = CODEC.layout(ValveCommand).frame_id


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_config(folder: Path, log_dir: Path, port: int) -> Path:
    path = folder / "service.toml"
    path.write_text(f"""
[bus]
interface = "virtual"
channel = "rel-{uuid.uuid4().hex[:8]}"

[logging]
dir = "{log_dir}"

[telemetry]
listen = ["tcp/127.0.0.1:{port}"]
""")
    return path


def wait_for(predicate: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.02)


def start_service(tmp_path: Path) -> tuple[subprocess.Popen[str], Path, list[str]]:
    log_dir = tmp_path / "logs"
    config = write_config(tmp_path, log_dir, free_port())
    proc = subprocess.Popen([*HIL, "--config", str(config), "--seconds", "30"], cwd=REPO, stderr=subprocess.PIPE,
                            stdout=subprocess.DEVNULL, text=True)  # fmt: skip
    lines: list[str] = []
    ready = threading.Event()

    def read() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            lines.append(line)
            if "running on" in line:
                ready.set()

    threading.Thread(target=read, daemon=True).start()
    if not ready.wait(120):
        proc.kill()
        raise AssertionError("hil run never said 'running on':\n" + "".join(lines))
    wait_for(lambda: any(log_dir.glob("*.mcap")), 30, "the MCAP file")
    return proc, log_dir, lines


def test_sigterm_gives_a_null_command_a_finished_log_and_exits_within_one_second(tmp_path: Path) -> None:
    proc, log_dir, lines = start_service(tmp_path)
    try:
        # its first second of cycles has run: the start-up rate check's verdict (hil.service.rate_check) is logged
        wait_for(lambda: any("control.rate_hz = " in line for line in lines), 60, "the rate check's verdict")
        slow = slowdown()  # the exit's work (finish the log, close Zenoh) is CPU time: 1 s on the build machine idle
        sent = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=30)
        exit_s = time.monotonic() - sent
    finally:
        proc.kill()
    assert rc == 0, "".join(lines)
    print(f"SIGTERM to exit: {exit_s:.3f} s (host slowdown {slow:.2f})")
    assert exit_s <= scaled(1.0, slow), f"took {exit_s:.3f} s at a host slowdown of {slow:.2f}"
    (path,) = log_dir.glob("*.mcap")
    assert is_finished(path)
    log = read_log(path)
    last = log["/command"][-1][1]
    assert last["enabled"] is False and last["u"] == [0.0, 0.0, 0.0]
    assert any("signal SIGTERM" in rec["text"] for _, rec in log["/events"])
    assert any("stopped (signal SIGTERM)" in line for line in lines)


@pytest.fixture
def moving_service() -> Iterator[tuple[Service, can.BusABC, threading.Thread]]:
    """The service armed and moving the simulated rig in real time, and a third bus that records everything."""
    channel = f"rel-{uuid.uuid4().hex[:8]}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(3)]
    bus_ctrl, bus_rig, watch = buses
    # tolerant of a loaded 2-core CI machine (this test is about the last frame, not about real-time margins)
    config = replace(Config(), estimator=replace(Config().estimator, max_age_s=0.2),
                     control=replace(Config().control, stale_periods=100))  # fmt: skip
    controller = build_controller(config)
    controller.arm()
    rig = Rig(joint_angle(HOME_DISPLACEMENT + LEG.limits.L0), FirmwareConfig(command_timeout=0.5))
    stop_rig = threading.Event()
    rig_thread = threading.Thread(target=run_rig_realtime, args=(rig, bus_rig, None, stop_rig), daemon=True)
    rig_thread.start()
    try:
        yield Service(controller, bus_ctrl), watch, rig_thread
    finally:
        stop_rig.set()
        rig_thread.join(5)
        for bus in buses:
            bus.shutdown()


def test_stop_from_another_thread_leaves_the_null_command_last_on_the_bus(
        moving_service: tuple[Service, can.BusABC, threading.Thread]) -> None:
    service, watch, _ = moving_service
    moving = threading.Event()

    def on_cycle(out: CycleOutput) -> None:
        if out.records["/command"]["enabled"] and any(abs(u) > 0.05 for u in out.records["/command"]["u"]):
            moving.set()

    stopper = threading.Thread(target=lambda: moving.wait(60) and service.request_stop("test stop"))
    stopper.start()
    service.run(duration=60, on_cycle=on_cycle)
    stopper.join()
    assert service.controller.lifecycle.fault is None, service.controller.lifecycle.fault
    assert moving.is_set() and service.stop_reason == "test stop"
    commands = []
    while (msg := watch.recv(timeout=0.0)) is not None:
        if msg.arbitration_id == VALVE_CMD:
            commands.append(CODEC.decode(msg.arbitration_id, bytes(msg.data)))
    assert any(c.enable for c in commands)
    assert not commands[-1].enable and commands[-1].u == (0.0, 0.0, 0.0)


def test_sigkill_during_logging_is_recovered_at_the_next_start(tmp_path: Path) -> None:
    proc, log_dir, _ = start_service(tmp_path)
    max_loss = load_config(tmp_path / "service.toml").logging.max_loss_s
    try:
        (path,) = log_dir.glob("*.mcap")
        # let a few chunks close (one per max_loss_s of log time), so the crash is mid-file, not before the first
        wait_for(lambda: path.stat().st_size > 20_000, 60, "a few closed chunks")
        time.sleep(0.5)  # not a synchronisation: the kill lands in the middle of an open chunk
        killed_ns = time.time_ns()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        proc.kill()
    assert not is_finished(path)
    logger = McapLogger(LogSettings(dir=log_dir), run_id="next")
    logger.start()  # what the next `hil run` does first
    logger.stop()
    (recovery,) = logger.stats().recovered
    assert recovery.recovered is not None and is_finished(recovery.recovered)
    log = read_log(recovery.recovered)
    health = log["/health"]
    cycles = [rec["cycle"] for _, rec in health]
    assert cycles == list(range(len(cycles)))  # nothing missing before the torn end
    lost_s = (killed_ns - health[-1][0]) / 1e9
    print(f"recovered {recovery.messages} messages; newest is {lost_s:.3f} s older than the kill")
    assert lost_s <= max_loss, lost_s  # every message older than max_loss_s (1 s) was kept


@pytest.mark.filterwarnings("error::pytest.PytestUnhandledThreadExceptionWarning")
def test_full_log_folder_keeps_the_cycle_running_and_health_says_logging_degraded(tmp_path: Path) -> None:
    full = tmp_path / "full"
    full.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(full)], capture_output=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({mounted.stderr.decode().strip()}); needs root (CI runs as root)")
    try:
        channel = f"rel-{uuid.uuid4().hex[:8]}"
        bus = can.Bus(interface="virtual", channel=channel)
        controller = build_controller(Config())
        logger = McapLogger(LogSettings(dir=full, compression="none", max_loss_s=0.05, fsync=False), run_id="full")
        service = Service(controller, bus, logger)
        health: list[dict] = []

        def on_cycle(out: CycleOutput) -> None:
            health.append(out.records["/health"])
            degraded_at = next((i for i, h in enumerate(health) if "logging" in h["degraded_causes"]), None)
            if degraded_at is not None and len(health) - degraded_at >= 500:
                service.request_stop("enough cycles after the disk filled")

        try:
            service.run(duration=30, on_cycle=on_cycle)
        finally:
            bus.shutdown()
    finally:
        subprocess.run(["umount", "-l", str(full)], check=False)
    stats = logger.stats()
    assert stats.degraded and "ENOSPC" in (stats.reason or "")
    assert service.stop_reason == "enough cycles after the disk filled"  # 500 cycles ran after the failure
    degraded = [h for h in health if h["degraded"]]
    assert degraded and all(h["degraded_causes"] == ["logging"] for h in degraded)
    assert degraded[-1]["log_dropped"] > 0 and np.diff([h["log_dropped"] for h in degraded]).min() >= 0
    print(f"cycles before degraded: {len(health) - len(degraded)}, after: {len(degraded)}, "
          f"dropped: {degraded[-1]['log_dropped']}")
    assert os.path.ismount(full) is False
