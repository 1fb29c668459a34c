"""The service and the simulated rig in closed loop on the virtual bus, in lockstep (deterministic).

The Table-8 example line (0, −0.6) → (0.4, −0.7) with the shipped model: tracking from forward kinematics of the
measured displacements, the controller's model-P accounting against the rig's ground truth on the true states, the
MCAP log read back, and telemetry received by a Zenoh subscriber in another process.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import textwrap
from dataclasses import replace
from pathlib import Path

import pytest

from firmware_sim.faults import FaultSchedule, make_fault
from firmware_sim.firmware import FirmwareConfig
from hil.codec import CODEC, ValveCommand
from hil.service import schemas
from hil.service.closed_loop import run_lockstep
from hil.service.config import Config
from hil.service.mcap_log import LogSettings, McapLogger, is_finished, read_log
from hil.service.telemetry import TelemetryPublisher, TelemetrySettings

LINE = replace(Config().trajectory, kind="table8", start=(0.0, -0.6), end=(0.4, -0.7), duration=2.0, loop=False)
# approach from the rig's rest pose (~1 s), then the 2 s line, then a short hold
SECONDS = 3.6


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def config_at(rate_hz: float) -> Config:
    base = Config()
    max_age = max(base.estimator.max_age_s, 2.5 / rate_hz)  # a frame per period must not count as stale
    return replace(base, control=replace(base.control, rate_hz=rate_hz), trajectory=LINE,
                   estimator=replace(base.estimator, max_age_s=max_age))  # fmt: skip


WANTED = ("/state", "/energy", "/health")  # the subscriber process stays until it has one sample of each
SUBSCRIBER = textwrap.dedent("""
    import json, sys, threading, zenoh
    endpoint, prefix, want = sys.argv[1], sys.argv[2], {sys.argv[2] + ch for ch in sys.argv[3:]}
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    got, done = {}, threading.Event()
    def on_sample(sample):
        key = str(sample.key_expr)
        got.setdefault(key, json.loads(sample.payload.to_bytes()))
        if want <= set(got):
            done.set()
    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(prefix + "/**", on_sample)
        print("ready", flush=True)
        done.wait(60)
        sub.undeclare()
    print(json.dumps(got), flush=True)
""")


@pytest.fixture(scope="module")
def line_run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """One 1 kHz lockstep run with MCAP logging and telemetry to a subscriber process."""
    log_dir = tmp_path_factory.mktemp("mcap")
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    prefix = "eiknn/test"
    telemetry = TelemetryPublisher(TelemetrySettings(rate_hz=50.0, key_prefix=prefix, listen=(endpoint,)))
    telemetry.start()  # listening before the subscriber connects (run_lockstep's start() is then a no-op)
    sub = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, endpoint, prefix, *WANTED], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)  # fmt: skip
    logger = McapLogger(LogSettings(dir=log_dir), run_id="line")
    try:
        assert sub.stdout is not None and sub.stdout.readline().strip() == "ready"
        # a lockstep run lasts a few wall seconds: it must not start before the subscriber's route exists
        assert telemetry.wait_for_subscribers(WANTED, timeout=30)
        result, controller, rig = run_lockstep(config_at(1000.0), SECONDS, logger=logger, telemetry=telemetry)
        received, _ = sub.communicate(timeout=60)
    finally:
        sub.kill()
        telemetry.stop()  # idempotent; an open session would keep the test process from exiting
    return {"result": result, "controller": controller, "rig": rig, "log_dir": log_dir,
            "received": json.loads(received.strip().splitlines()[-1]), "prefix": prefix}  # fmt: skip


def test_tracks_the_table8_line_within_one_percent(line_run: dict) -> None:
    r = line_run["result"]
    assert r.state == "active" and r.fault is None
    assert r.tracked_cycles > 1900  # the whole 2 s line was followed
    assert r.peak_error_pct["x"] <= 1.0 and r.peak_error_pct["y"] <= 1.0, r.peak_error_pct
    assert r.rejected["bad_checksum"] == 0 and r.rejected["repeated_counter"] == 0


def test_accounted_energy_matches_the_rig_ground_truth(line_run: dict) -> None:
    e = line_run["result"].energy_J
    assert e["window"] == "tracking"
    assert e["ground_truth"] > 5.0  # a real move, not an idle leg (docs/model.md §5.6 scale: ~8-10 J)
    assert abs(e["accounted_model_P"] - e["ground_truth"]) <= 0.05 * e["ground_truth"], e


def test_accounted_drawn_energy_matches_the_rig_ground_truth(line_run: dict) -> None:
    """The energy drawn from the supply, from the valve law at the held commands and the measured pressures, against
    the rig's ∫ p_s q_s dt of the true flows over the same window: within 5 % in total and per HDU (measured on the
    nominal leg: -0.03 % at 100 Hz, docs/model.md §2.6)."""
    e = line_run["result"].energy_J
    assert e["ground_truth_drawn"] > 100.0  # the metering edges' share: tens of times model P
    assert abs(e["accounted_drawn"] - e["ground_truth_drawn"]) <= 0.05 * e["ground_truth_drawn"], e
    for acc, true in zip(e["accounted_drawn_hdu"], e["ground_truth_drawn_hdu"], strict=True):
        assert abs(acc - true) <= 0.05 * abs(true), e
    log = read_log(sorted(Path(line_run["log_dir"]).glob("*.mcap"))[0])["/energy"]
    assert log[-1][1]["e_drawn"] == pytest.approx(line_run["controller"].accounting.totals.drawn.tolist())


def test_mcap_log_has_every_channel(line_run: dict) -> None:
    files = sorted(Path(line_run["log_dir"]).glob("*.mcap"))
    assert len(files) == 1 and is_finished(files[0])
    log = read_log(files[0])
    cycles = line_run["result"].cycles
    for channel in ("/state", "/setpoint", "/command", "/foot", "/energy", "/health"):
        assert len(log[channel]) == cycles, channel  # one record per cycle
        assert not schemas.problems(channel, log[channel][len(log[channel]) // 2][1]), channel
    kinds = [rec["kind"] for _, rec in log["/events"]]
    assert "transition" in kinds
    commands = [rec for _, rec in log["/command"]]
    assert commands[0]["enabled"] is False and any(c["enabled"] for c in commands)
    energies = [rec["e_valve"][0] for _, rec in log["/energy"]]
    assert energies == sorted(energies)  # cumulative


def test_telemetry_reached_a_subscriber_process(line_run: dict) -> None:
    got, prefix = line_run["received"], line_run["prefix"]
    assert {prefix + channel for channel in WANTED} <= set(got)
    assert got[f"{prefix}/health"]["state"] in ("inactive", "active")
    assert len(got[f"{prefix}/state"]["s_filt"]) == 3


def test_paper_rate_of_5_hz_tracks_within_eight_percent() -> None:
    """At the paper's 5 Hz the valve command is held 200 ms while the foot covers up to a fifth of the line, and the
    flow inversion uses the pressures from before each velocity change: the stated bound is 8 % of travel (y travel
    is only 0.1 m: 8 mm). Measured with the shipped model: x 2.0 %, y 1.3 %."""
    result, _, _ = run_lockstep(config_at(5.0), 6.0, firmware=FirmwareConfig(command_timeout=0.6))
    assert result.state == "active" and result.fault is None
    assert result.tracked_cycles >= 10
    assert result.peak_error_pct["x"] <= 8.0 and result.peak_error_pct["y"] <= 8.0, result.peak_error_pct
    e = result.energy_J
    assert abs(e["accounted_model_P"] - e["ground_truth"]) <= 0.05 * e["ground_truth"], e


def test_stale_feedback_puts_null_commands_on_the_bus_within_two_periods() -> None:
    config = config_at(1000.0)
    silence_at = 1.5  # during the approach move, commands are non-zero
    faults = FaultSchedule([make_fault({"kind": "bus_silence", "at_s": silence_at})])
    commands: list[tuple[float, ValveCommand]] = []

    def watch(k: int, t: float, out, rig) -> None:
        for f in out.frames:
            if f.arbitration_id == CODEC.layout(ValveCommand).frame_id:
                commands.append((t, CODEC.decode(f.arbitration_id, f.data)))

    result, _, _ = run_lockstep(config, 1.6, faults=faults, on_cycle=watch)
    assert result.fault == "stale_feedback"
    stale_at = silence_at + config.estimator.max_age_s  # the last frame's age passes the staleness limit
    period = config.control.period
    before = [c for t, c in commands if t < silence_at]
    assert before[-1].enable and any(abs(u) > 0 for u in before[-1].u)
    after = [c for t, c in commands if t >= stale_at + 2 * period - 1e-9]
    assert after and all(not c.enable and c.u == (0.0, 0.0, 0.0) for c in after)


def test_lockstep_runs_are_deterministic() -> None:
    a, _, _ = run_lockstep(config_at(200.0), 1.2)
    b, _, _ = run_lockstep(config_at(200.0), 1.2)
    assert a.peak_error_m == b.peak_error_m and a.energy_J == b.energy_J


