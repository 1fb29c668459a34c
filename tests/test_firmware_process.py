"""The firmware-sim process shell: fault files, startup errors, the real-time loop, SIGTERM."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest

from firmware_sim.faults import FaultFileError, FaultSchedule, load_faults, parse_faults
from firmware_sim.firmware import FirmwareConfig, Rig
from firmware_sim.main import HOME, main, run
from hil.codec import CODEC, RollingCounter, ValveCommand
from hil.leg.drive import joint_angle

GOOD_TOML = """
[[faults]]
at_s = 0.5
until_s = 1.0
kind = "drop"
params = { rate = 0.2 }

[[faults]]
at_s = 2.0
kind = "counter_restart"
"""


def test_fault_files_load_from_toml_and_json(tmp_path: Path) -> None:
    toml = tmp_path / "f.toml"
    toml.write_text(GOOD_TOML)
    faults = load_faults(toml)
    assert [f.kind for f in faults] == ["drop", "counter_restart"]
    assert faults[0]["rate"] == 0.2 and faults[1].until_s == float("inf")
    js = tmp_path / "f.json"
    js.write_text(json.dumps([{"at_s": 0, "until_s": 1, "kind": "stuck_sensor", "params": {"hdu": 2, "signal": "p1"}}]))
    assert load_faults(js)[0]["signal"] == "p1"
    schedule = FaultSchedule(faults)
    assert schedule.any_active(0.7, "drop") and not schedule.any_active(1.0, "drop")
    assert schedule.fire(1.9, "counter_restart") == [] and len(schedule.fire(2.0, "counter_restart")) == 1
    assert schedule.fire(3.0, "counter_restart") == []  # fires once


@pytest.mark.parametrize(
    ("entries", "message"),
    [
        ([{"kind": "meteor"}], r"entry 1: unknown kind 'meteor'"),
        ([{"kind": "drop"}, {"kind": "drop", "params": {"rat": 1}}], r"entry 2 \(kind 'drop'\): unknown parameter"),
        ([{"kind": "drop", "params": {"rate": 2}}], r"rate is a probability"),
        ([{"kind": "stuck_sensor"}], r"missing required parameter\(s\) \['hdu'\]"),
        ([{"kind": "stuck_sensor", "params": {"hdu": 4}}], r"hdu must be 1"),
        ([{"kind": "delay", "at_s": 2, "until_s": 1}], r"at_s < until_s"),
        ([{"kind": "drop", "when": 1}], r"unknown key"),
        ({"fault": []}, r"top-level 'faults'"),
    ],
)
def test_bad_fault_entries_name_the_entry(entries: object, message: str) -> None:
    with pytest.raises(FaultFileError, match=message):
        parse_faults(entries, "x.toml")


def test_bad_fault_file_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[[faults]]\nkind = 'drop'\nparams = { rate = 'often' }\n")
    assert main(["--interface", "virtual", "--faults", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.toml: entry 1 (kind 'drop'): rate must be a number" in err
    broken = tmp_path / "broken.json"
    broken.write_text("[{")
    assert main(["--interface", "virtual", "--faults", str(broken)]) == 2
    assert "not valid json" in capsys.readouterr().err


def test_missing_socketcan_is_one_clear_line(capsys: pytest.CaptureFixture[str]) -> None:
    try:
        probe = can.Bus(interface="socketcan", channel="vcan0")
    except OSError as exc:
        if exc.errno != 97:
            pytest.skip(f"this host's SocketCAN fails differently ({exc})")
    else:
        probe.shutdown()
        pytest.skip("this host has a working vcan0")
    assert main(["--interface", "socketcan", "--channel", "vcan0", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "interface vcan0: SocketCAN is not available in this kernel (errno 97); use --interface virtual" in err


def test_real_time_loop_nulls_the_valves_after_controller_silence() -> None:
    """The process loop on a virtual bus (another thread is the controller): commands, then silence."""
    timeout = 0.02
    rig = Rig(joint_angle(HOME), FirmwareConfig(command_timeout=timeout))
    rig_bus = can.Bus(interface="virtual", channel="fw-realtime")
    ctl_bus = can.Bus(interface="virtual", channel="fw-realtime")
    stop = threading.Event()
    result: dict[str, int] = {}
    loop = threading.Thread(target=lambda: result.update(run(rig, rig_bus, 30.0, stop)), daemon=True)
    loop.start()
    try:
        counter = RollingCounter(16)
        for _ in range(50):  # 50 enabled commands, 2 ms apart: the valves follow
            can_id, data = CODEC.encode(ValveCommand((1.0, -1.0, 0.5), True, counter.next()))
            ctl_bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
            time.sleep(0.002)
        deadline = time.monotonic() + 10.0
        while not rig.fault_cmd_timeout and time.monotonic() < deadline:
            time.sleep(0.005)
        assert rig.fault_cmd_timeout, "the firmware never timed out"
        assert not np.any(rig.applied)
        # on the rig's clock, the valves went to null one timeout after the last valid command (to one plant step)
        assert rig.timed_out_at is not None and rig.last_command_time is not None
        assert timeout - 1e-9 <= rig.timed_out_at - rig.last_command_time <= timeout + rig.plant.config.step + 1e-9
    finally:
        stop.set()
        loop.join(timeout=10.0)
        rig_bus.shutdown()
        ctl_bus.shutdown()
    # frames still queued when the loop stops are not handled: on a loaded machine that can be a few of the 50
    assert not loop.is_alive() and 0 < result["frames_handled"] <= 50


@pytest.mark.slow
def test_sigterm_stops_cleanly_and_writes_truth(tmp_path: Path) -> None:
    truth = tmp_path / "truth.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "firmware_sim.main", "--interface", "virtual", "--truth-out", str(truth)],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stderr.readline()  # printed once the rig is built (numba compiled) and the loop starts
        assert "running on virtual:vcan0" in line
        time.sleep(0.5)  # let it run some 1 ms periods; the assertion below only needs one
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    doc = json.loads(truth.read_text())
    assert doc["t_end"] > 0.0 and len(doc["E_drawn"]) == 3 and "firmware" in doc and "series" in doc
