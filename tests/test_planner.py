"""The DP planner for known paths (control.planner = "dp", hil.dp.planner): the plan is the DP's optimum, a looped
path is planned to close its loop, the service follows the plan on the simulated rig and spends what the DP
promises, and a path the DP cannot plan is refused with the reason."""

from __future__ import annotations

import argparse
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from firmware_sim.firmware import FirmwareConfig
from hil.cycle.trajectory_source import TrajectorySource
from hil.dp.planner import PlannedSolver, plan_hip
from hil.offline.evaluate import EvaluateSettings, evaluate
from hil.service.closed_loop import run_lockstep
from hil.service.config import Config, ConfigError, parse_config
from hil.service.config import _check_together as check_together
from hil.service.path_energy import sample_times, service_path
from hil.sim.demo import configure, demo_config
from hil.trajectory import quintic_line, swing_gait

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

S1T1 = quintic_line((0.0, -0.6), (0.4, -0.7), 2.0)
DP_S1T1_J = 7.898  # model P of the lattice DP (N_θ 1024, free start) on this line, docs/model.md §5.6


def test_following_the_plan_is_the_dp_optimum_where_the_closure_has_nothing_to_correct() -> None:
    ev = evaluate(S1T1, None, EvaluateSettings(methods=("dp", "dp_planner")))
    dp, planner = ev.runs["dp"], ev.runs["dp_planner"]
    assert planner.score.extra["clamped_samples"] == 0
    assert np.abs(planner.joint.theta - dp.joint.theta).max() < 1e-9
    assert planner.score.energy_J["model_P"] == pytest.approx(DP_S1T1_J, rel=0.002)
    assert planner.score.extra["plan_s_per_s"] > 0.0


def test_a_looped_path_is_planned_to_close_its_loop() -> None:
    source = TrajectorySource(swing_gait(period=4.0), 0.01, True)
    plan = plan_hip(service_path(source.trajectory, True), sample_times(source), n_theta=512, cyclic=True)
    assert plan.cyclic and plan.theta1[0] == pytest.approx(plan.theta1[-1], abs=1e-12)
    solver = PlannedSolver(plan, looped=True, period=source.period)
    n = len(source.samples)
    assert solver.wanted(n) == solver.wanted(0) and solver.wanted(n + 7) == solver.wanted(7)
    # a step without a cue solves for the start sample: the controller's hold and approach go to the plan's start
    theta, ok, _ = solver.step(*source.at(0), *source.at(0))
    assert ok and theta[0] == pytest.approx(plan.theta1[0])


def test_the_service_follows_the_plan_on_the_rig_and_spends_what_the_dp_promises() -> None:
    base = Config()
    line = replace(base.trajectory, kind="table8", start=(0.0, -0.6), end=(0.4, -0.7), duration=2.0, loop=False)
    config = replace(base, trajectory=line, control=replace(base.control, rate_hz=200.0, planner="dp"),
                     estimator=replace(base.estimator, max_age_s=0.0125))  # fmt: skip
    result, controller, _ = run_lockstep(config, 4.0, firmware=FirmwareConfig(command_timeout=0.05))
    assert isinstance(controller.solver, PlannedSolver)
    assert result.state == "active" and result.fault is None, (result.fault, controller.lifecycle.fault_detail)
    assert result.tracked_cycles > 400  # the whole 2 s line
    # measured: 0.81 % x, 0.84 % y (the DP's θ1 between nodes asks the ankle for more than a_max: item 9 of issue 10)
    assert max(result.peak_error_pct.values()) <= 2.0, result.peak_error_pct
    # measured 7.861 J accounted on the rig; the network spends 10.39 J on this line (hil demo)
    assert result.energy_J["accounted_model_P"] == pytest.approx(DP_S1T1_J, rel=0.03), result.energy_J


def test_the_planner_setting_is_checked() -> None:
    with pytest.raises(ConfigError, match=r'control.planner.*"network", "dp"'):
        parse_config({"control": {"planner": "astar"}})
    assert parse_config({"control": {"planner": "dp"}}).control.planner == "dp"


def test_a_trajectory_without_a_known_path_cannot_be_planned() -> None:
    base = Config()
    streamed = replace(base, control=replace(base.control, planner="dp"),
                       trajectory=replace(base.trajectory, kind="stream"))  # a kind whose path arrives as it runs
    with pytest.raises(ConfigError, match=r'planner = "dp".*not known in advance.*"network"'):
        check_together(streamed)


def test_a_path_the_dp_cannot_plan_is_refused_with_the_reason(tmp_path: Path) -> None:
    config = tmp_path / "unplannable.toml"
    # (0.4, −0.6) → (0.9, −0.6): the end is outside the workspace (x ≤ 0.733 m at this height, docs/model.md §5.3)
    config.write_text('[control]\nplanner = "dp"\n[trajectory]\nkind = "table8"\nstart = [0.4, -0.6]\n'
                      'end = [0.9, -0.6]\n[telemetry]\nenabled = false\n[logging]\nenabled = false\n')
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--config", str(config), "--seconds", "0.1"],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "DP planner" in proc.stderr and "no feasible hip angle" in proc.stderr, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr


def test_the_demo_takes_the_planner_from_its_flag() -> None:
    parser = argparse.ArgumentParser()
    configure(parser)
    assert demo_config(parser.parse_args(["--planner", "dp"])).control.planner == "dp"
    assert demo_config(parser.parse_args([])).control.planner == "network"  # the shipped file's
    with pytest.raises(SystemExit):
        parser.parse_args(["--planner", "astar"])
