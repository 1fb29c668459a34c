"""Timing: bunched feedback. The rig's frames are held 40 ms every 1.5 s and released together while the plant moves
on (a USB-CAN adapter's latency timer, a loaded PC); timed by their counter they are old measurements folded in at
their own time, so the peak *true* foot error rises by less than 1 mm over the same run without holds, with no fault.

Two ways: in lockstep on simulated time (deterministic: the firmware's ``hold`` fault), and across processes (rig,
relay and service, :mod:`hil.bench.bunching`), at 100 and 500 Hz. Figures in RELIABILITY.md.
"""

from __future__ import annotations

import os
import re
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from firmware_sim.faults import FaultSchedule, make_fault
from firmware_sim.firmware import FirmwareConfig, Rig
from hil.bench.bunching import compare
from hil.cycle.controller import CycleOutput
from hil.leg.drive import joint_angle
from hil.leg.kinematics import foot_position
from hil.leg.params import LEG
from hil.service.closed_loop import run_lockstep
from hil.service.config import Config

HOLD = {"kind": "hold", "at_s": 0.0, "params": {"hold_s": 0.04, "every_s": 1.5}}


def lockstep_peak(rate_hz: float, hold: bool, timing: str = "counter", seconds: float = 6.0) -> dict[str, object]:
    """Peak |desired − true foot| (mm) while tracking, the fault, the spikes the gate rejected."""
    base = Config()
    config = replace(base, control=replace(base.control, rate_hz=rate_hz),
                     estimator=replace(base.estimator, max_age_s=0.04 + 0.02 + 5.0 / rate_hz, timing=timing))
    errors: list[float] = []
    health: list[dict] = []

    def on_cycle(k: int, t: float, out: CycleOutput, rig: Rig) -> None:
        foot = out.records["/foot"]
        health.append(out.records["/health"])
        if foot["tracking"] and t > 1.0:
            true = foot_position(joint_angle(rig.plant.state().x + LEG.limits.L0))
            errors.append(float(np.linalg.norm(true - np.asarray(foot["desired"]))))

    faults = FaultSchedule([make_fault(HOLD)]) if hold else None
    run_lockstep(config, seconds, firmware=FirmwareConfig(rate=rate_hz, command_timeout=max(0.005, 5.0 / rate_hz)),
                 faults=faults, on_cycle=on_cycle)  # fmt: skip
    assert errors, "never tracked"
    return {"peak_mm": 1e3 * max(errors), "fault": health[-1]["fault"], "spikes": health[-1]["spikes_rejected"],
            "timing": health[-1]["frame_timing"]}


@pytest.mark.parametrize("rate_hz", [100.0, 500.0])
def test_bunched_frames_in_lockstep_barely_move_the_foot(rate_hz: float) -> None:
    plain = lockstep_peak(rate_hz, hold=False)
    held = lockstep_peak(rate_hz, hold=True)
    print(f"{rate_hz:g} Hz lockstep: peak {plain['peak_mm']:.2f} mm without holds, {held['peak_mm']:.2f} mm with "
          f"(spikes {held['spikes']}, timing {held['timing']})")
    assert plain["fault"] is None and held["fault"] is None
    assert held["timing"] == "counter"
    assert held["peak_mm"] - plain["peak_mm"] < 1.0
    assert sum(held["spikes"]) == 0  # the burst is not taken for spikes


def _netns_ok() -> bool:
    probe = subprocess.run(["ip", "netns", "list"], capture_output=True)
    return probe.returncode == 0


# Across processes the rig and the relay run under SCHED_FIFO on the first CPU and the service's cycle thread on the
# last (hil.bench.bunching), and the test runs on request, on a quiet machine. At 100 Hz it passed 6 of 6 pairs alone
# here (rise -0.3 .. +0.3 mm) and in 3 full suites, then failed in a 4th: both runs of that pair were disturbed
# (peaks 9.05 and 5.71 mm against 2.3-2.7, 81 % of the cycles on counter time), and one disturbed run would fail the
# bound either way. At 500 Hz (period 2 ms, the rig's command timeout 10 ms) 4 of 14 runs ended in a fault, with the
# holds or without. The machine itself takes a CPU away for 1-7 ms a few to 40 times in 10 s (python -m
# hil.bench.platform: the host's steal). Figures in RELIABILITY.md; the lockstep test above runs always.
CROSS_PROCESS = os.environ.get("EIKNN_CROSS_PROCESS_TIMING") == "1"


@pytest.mark.slow
@pytest.mark.skipif(not _netns_ok(), reason="needs `ip netns` (root) for udp_multicast across processes")
@pytest.mark.skipif(not CROSS_PROCESS, reason="real-time across processes: set EIKNN_CROSS_PROCESS_TIMING=1 on a "
                                              "quiet machine")
@pytest.mark.parametrize("rate_hz", [100.0, 500.0])
def test_bunched_frames_across_processes_barely_move_the_foot(rate_hz: float, tmp_path: Path) -> None:
    r = compare(rate_hz, 8.0, tmp_path)
    plain, held = r["plain"], r["held"]
    print(f"{rate_hz:g} Hz across processes: peak {plain['peak_error_mm']:.2f} mm without holds, "
          f"{held['peak_error_mm']:.2f} mm with ({held['relay']}; spikes {held['spikes_rejected']})")
    assert plain["fault"] is None and held["fault"] is None, (plain["fault"], held["fault"])
    assert re.search(r"feedback_held [1-9]", held["relay"]), held["relay"]  # the relay did hold the rig's frames
    assert held["counter_timed_pct"] > 90.0
    assert r["rise_mm"] < 1.0
