"""`hil demo` (the README's main job) end to end, the ground-truth recorder read from another thread, and the
cycle started by the feedback frame in real time.

In ``hil demo`` (real time) the rig runs in a thread beside the service, so its ground truth is recorded by one
thread while the service's thread reads it. That raced (a torn buffer: a crash in 2 of 3 demo runs) until the
recorder took a lock. Real-time bounds are loose (a shared 2-core machine); lockstep tests hold the precise ones.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from host_speed import MAX_SLOWDOWN, scaled, slowdown

from firmware_sim.firmware import FirmwareConfig
from firmware_sim.truth import TruthRecorder
from hil.cycle.trajectory_source import TrajectorySource, build_trajectory
from hil.eiknn import load_model
from hil.eiknn.modelfile import SERVICE_MODEL
from hil.leg.params import LEG
from hil.offline.evaluate import EvaluateSettings, run_method, score
from hil.service import schemas
from hil.service.closed_loop import run_realtime
from hil.service.config import DEFAULT_CONFIG, Config, load_config
from hil.service.mcap_log import is_finished, read_log
from hil.service.path_energy import PATH_METHODS
from hil.service.path_start import plan_path
from hil.sim.demo import DEMO_PAUSE_S, ride_through_pauses

LINE = replace(Config().trajectory, kind="table8", start=(0.0, -0.6), end=(0.4, -0.7), duration=2.0, loop=False)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_demo_runs_and_prints_its_figures_as_json(tmp_path: Path) -> None:
    """The command end to end (configuration, MCAP, Zenoh, the JSON figures), on its simulated clock: in real time
    the rig and the service share one interpreter, and a pause of either under the suite's load moved the peak
    error past the bound in about 1 run in 10 (the recorder's race is covered on its own below)."""
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "demo", "--seconds", "3", "--json", "--lockstep",
                           "--log-dir", str(tmp_path / "logs"), "--port", str(free_port())],
                          capture_output=True, text=True, timeout=180, cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout)
    for key in ("rate_hz", "achieved_hz", "cycles", "deadline_misses", "peak_error_pct", "energy_J", "mcap"):
        assert key in result, key
    assert result["state"] == "active" and result["fault"] is None
    assert result["achieved_hz"] >= 0.9 * result["rate_hz"]
    assert result["tracked_cycles"] > 0
    # measured in real time: 0.31-0.40 % x, 0.40-0.56 % y
    assert max(result["peak_error_pct"].values()) <= 3.0, result["peak_error_pct"]
    energy = result["energy_J"]
    # measured: +0.11 % in lockstep, -2.5 to -4.2 % in real time, over the tracked window
    assert abs(energy["accounted_model_P"] - energy["ground_truth"]) <= 0.10 * energy["ground_truth"], energy
    assert is_finished(Path(result["mcap"]))
    assert result["planner"]["kind"] == "network"  # the default; control.planner = "dp": tests/test_planner.py
    check_path_energy(energy, Path(result["mcap"]), result["rate_hz"])


def check_path_energy(energy: dict, mcap: Path, rate_hz: float) -> None:
    """The saving, live: each method's model-P energy on the demo's foot path over the tracking window is what
    `hil evaluate`'s functions give on that path, and the last /energy record in the log carries the same."""
    path_J, window = energy["path_model_P"], energy["path_window_s"]
    assert set(path_J) == set(PATH_METHODS) and 0.0 <= window[0] < 0.1 and 1.0 < window[1] < 2.0, energy
    shipped = load_config(DEFAULT_CONFIG)
    config = replace(shipped, control=replace(shipped.control, rate_hz=rate_hz),
                     trajectory=replace(shipped.trajectory, loop=False))  # the demo's line, run once (not looped)
    net = load_model(SERVICE_MODEL)
    # the start and trim the demo's service chose for its path at its rate, chosen again (deterministic)
    source = TrajectorySource(build_trajectory(config.trajectory), config.control.period, False)
    plan_path(source, net, config)
    assert source.accel_trim is not None and source.start_choice is not None  # the shipped file searches both
    foot = source.trajectory
    settings = EvaluateSettings(methods=PATH_METHODS)
    for method in PATH_METHODS:
        theta, reason, extra = run_method(method, foot, net, settings, start=source.start_theta1,
                                          trim=source.accel_trim)  # fmt: skip
        run = score(method, foot, theta, reason, extra)
        assert run.score.within_limits, method  # on this line every method stays within the limits (S1T1)
        expected = float(np.diff(np.interp(window, foot.t, run.cumulative_energy_P))[0])  # over the window
        assert path_J[method] == pytest.approx(expected, rel=1e-6), method
    # what exact-closure EIKNN spends offline is what the service accounted on the rig (measured: -0.3 %)
    assert path_J["eiknn_exact"] == pytest.approx(energy["accounted_model_P"], rel=0.05)
    live = [rec for _, rec in read_log(mcap)["/energy"] if "path_model_P" in rec]
    assert live and not schemas.problems("/energy", live[-1])
    # the records count from the start of the motion, the window from its first tracked cycle
    first, last = live[0], live[-1]
    assert (first["path_t"], last["path_t"]) == pytest.approx(window)
    assert {m: last["path_model_P"][m] - first["path_model_P"][m] for m in path_J} == pytest.approx(path_J)
    # cumulative along the path while tracking
    assert [rec["path_model_P"]["dp"] for rec in live] == sorted(rec["path_model_P"]["dp"] for rec in live)


# A host this many times slower than the build machine idle (tests/host_speed.py) may starve the in-process rig: the
# README's demo note (a 10⁷-step loop 3-6 s, several times slower) says it can end in stale_feedback there
STARVED_SLOWDOWN = 2.5


@pytest.mark.quiet  # after the compute worker (tests/conftest.py): it faulted or tracked 3.8 % with it, in 2 CI runs
def test_a_cycle_started_by_the_feedback_frame() -> None:
    """In real time, with its bounds stated for the build machine idle and scaled by the host's measured slowdown
    just before the run (tests/host_speed.py); the precise figures are lockstep tests' (a feedback trigger needs a
    real clock)."""
    # rig and service in one interpreter, as in the demo: the demo's allowances for a pause of either (DEMO_PAUSE_S)
    base, rate = Config(), 100.0
    config = ride_through_pauses(replace(base, control=replace(base.control, rate_hz=rate, trigger="feedback"),
                                         trajectory=LINE))  # fmt: skip
    slow = slowdown()
    result, _, _ = run_realtime(config, 3.0, firmware=FirmwareConfig(rate=5 * rate, command_timeout=DEMO_PAUSE_S))
    print(f"host slowdown {slow:.2f}: {result.state} (fault {result.fault}), {result.cycles} cycles at "
          f"{result.achieved_hz:.1f} Hz, {result.timing['triggered']} started by a frame, peak error "
          f"{result.peak_error_pct}")  # fmt: skip
    if result.fault is not None:
        # the one fault a starved rig explains, and only on a host measured that slow: the safety rule answering
        assert result.fault == "stale_feedback" and slow >= STARVED_SLOWDOWN, (result.fault, slow)
        assert result.cycles >= 0.5 * rate  # the cycle ran on; the null command is tests/test_closed_loop.py's
        return
    assert result.state == "active"
    # nearly every cycle was started by a displacement frame (the rig sends one every 2 ms): the others timed out
    # half a period after their deadline and predicted only (a slower host: more of them)
    assert result.timing["triggered"] >= 0.8 / min(slow, MAX_SLOWDOWN) * result.cycles, (
        result.timing["triggered"], result.cycles)
    # the rig sends 5 frames a period: the cycle keeps its rate rather than starting on every early frame (a faster
    # rate is a defect on any host)
    assert 0.9 * rate / min(slow, MAX_SLOWDOWN) <= result.achieved_hz <= 1.05 * rate, result.achieved_hz
    assert max(result.peak_error_pct.values()) <= scaled(3.0, slow), result.peak_error_pct


def test_ground_truth_read_while_recorded_from_another_thread() -> None:
    rng = np.random.default_rng(3)
    n = 20_000
    v = rng.normal(0.0, 0.05, (n, 3))
    states = [SimpleNamespace(t=k * 1e-3, v=v[k], F_f=np.full(3, 20.0), theta=np.array([-0.3, -1.0, 1.2]),
                              E_drawn=np.zeros(3), x=np.full(3, 0.035), p1=np.zeros(3), p2=np.zeros(3))
              for k in range(n)]  # fmt: skip
    alone, shared = TruthRecorder(LEG), TruthRecorder(LEG)
    for s in states:
        alone.record(s, np.zeros(3))  # type: ignore[arg-type]
    done = threading.Event()
    errors: list[BaseException] = []

    def read() -> None:
        try:
            while not done.is_set():
                shared.E_P  # noqa: B018  (the read flushes: the racing part)
        except BaseException as exc:  # the test reports it below
            errors.append(exc)

    switch = sys.getswitchinterval()
    sys.setswitchinterval(1e-5)  # the threads take turns often, so an unguarded buffer would tear
    reader = threading.Thread(target=read)
    reader.start()
    try:
        for s in states:
            shared.record(s, np.zeros(3))  # type: ignore[arg-type]
    finally:
        done.set()
        reader.join()
        sys.setswitchinterval(switch)
    assert not errors, errors[0]
    # the same samples integrated once each, whatever the interleaving
    np.testing.assert_allclose(shared.E_P, alone.E_P, rtol=1e-12)
    np.testing.assert_allclose(shared.E_S, alone.E_S, rtol=1e-12)
