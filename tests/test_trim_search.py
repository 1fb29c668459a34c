"""The policy network's acceleration trim along a known path (hil.eiknn.trim_search): a rollout goes on from a state
bit for bit, the trim lowers the network's energy within the limits, it never costs the limits the path keeps at
the cycle's period, and the service, `hil ctl load`, the live path energy and `hil evaluate` all run the same trim."""

from __future__ import annotations

import logging
import math
from dataclasses import replace

import numpy as np
import pytest

from firmware_sim.firmware import FirmwareConfig
from hil.cycle.trajectory_source import TrajectorySource
from hil.eiknn import EiknnSolver, load_model, load_paper_model
from hil.eiknn.policy import path_preview
from hil.eiknn.start_search import search_start
from hil.eiknn.trim_search import AccelTrim, search_trim
from hil.offline.evaluate import EvaluateSettings, _previous, run_method, score
from hil.service.closed_loop import build_controller, run_lockstep
from hil.service.config import ConfigError, load_config, parse_config
from hil.service.control import schemas
from hil.service.control.core import path_plan
from hil.service.control.paths import check_planned, loaded_source
from hil.service.ctl import describe
from hil.service.path_energy import path_energy, sample_times, service_path
from hil.trajectory import quintic_line, random_set
from hil.trajectory.joint import setpoints_within_rates
from hil.trajectory.table8 import table8_lines

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

NET = load_model()
RATE = 200.0  # Hz, the lockstep run's control rate
S2T3 = next(line for line in table8_lines() if line.name == "S2T3")  # where the network alone is above DLS
SETTINGS = EvaluateSettings(methods=("eiknn_exact",))


def _scored(foot: object, trim: str | AccelTrim, start: str | float = "searched") -> object:
    theta, reason, extra = run_method("eiknn_exact", foot, NET, SETTINGS, start=start, trim=trim)  # type: ignore[arg-type]
    return score("eiknn_exact", foot, theta, reason, extra).score  # type: ignore[arg-type]


def test_a_rollout_goes_on_from_a_state_bit_for_bit_and_a_zero_trim_is_no_trim() -> None:
    foot = S2T3.resample_dt(0.005)
    solver = EiknnSolver(NET, "exact", period=0.005)
    preview = path_preview(foot, foot.t, NET.offsets)
    X_prev = _previous(foot.X)
    trim = np.where(foot.t > 0.7, 1.5, 0.0)
    whole = solver.solve(X_prev, foot.X, preview, start_theta1=-0.7, trim=trim).theta
    k = 200
    rate = (whole[k - 1, 0] - whole[k - 2, 0]) / 0.005
    tail = solver.solve(X_prev[k:], foot.X[k:], preview[k:], trim=trim[k:], state=[*whole[k - 1], rate]).theta
    assert np.array_equal(tail, whole[k:])
    untrimmed = solver.solve(X_prev, foot.X, preview, start_theta1=-0.7).theta
    assert np.array_equal(solver.solve(X_prev, foot.X, preview, start_theta1=-0.7, trim=0.0).theta, untrimmed)
    assert not np.array_equal(whole, untrimmed)
    with pytest.raises(ValueError, match="policy network"):
        EiknnSolver(load_paper_model(), "exact", period=0.005).solve(X_prev, foot.X, state=[0.0, 0.0, 0.0, 0.0])


def test_the_trim_takes_the_network_below_dls_on_s2t3_within_every_limit() -> None:
    start = search_start(NET, S2T3)
    assert start is not None
    trim = search_trim(NET, S2T3, start.theta1, cycle_t=S2T3.t)
    assert trim is not None and trim.within_rate_limits
    assert np.count_nonzero(trim.values) > 0 and trim.energy_J < trim.untrimmed_energy_J
    assert len(trim.values) == 20  # a 2 s path: 0.1 s segments
    # scored as evaluate scores it, on the path's own 1 ms samples (the search ranks at 5 ms)
    trimmed, alone = _scored(S2T3, trim, start.theta1), _scored(S2T3, "none", start.theta1)
    for s in (trimmed, alone):
        assert s.within_limits and s.velocity_within and s.acceleration_within, s.reason  # type: ignore[attr-defined]
    e_trim, e_alone = trimmed.energy_J["model_P"], alone.energy_J["model_P"]  # type: ignore[attr-defined]
    theta, reason, _ = run_method("dls", S2T3, NET, EvaluateSettings(methods=("dls",)))
    e_dls = score("dls", S2T3, theta, reason).score.energy_J["model_P"]
    assert e_trim < e_dls < e_alone, (e_trim, e_dls, e_alone)
    assert _scored(S2T3, "searched").energy_J["model_P"] == e_trim  # type: ignore[attr-defined]  # evaluate's default


def test_a_trim_keeps_the_setpoint_rates_the_untrimmed_network_keeps_at_the_cycles_period() -> None:
    # ranked at 5 ms alone, the search keeps a trim on heldout-403-2 that breaks the setpoint rates at 1 kHz (a
    # band-edge clamp near t = 1.14 s that the coarser rollouts step past); checked at the cycle's period it does not
    foot = random_set(403, 3, heldout=True)[2]
    start = search_start(NET, foot)
    assert start is not None
    period = float(np.median(np.diff(foot.t)))  # its own samples, 1 ms apart, as hil evaluate's cycle
    solver = EiknnSolver(NET, "exact", period=period)
    preview = path_preview(foot, foot.t, NET.offsets)

    def keeps(trim: AccelTrim | None) -> bool:
        theta = solver.solve(_previous(foot.X), foot.X, preview, start_theta1=start.theta1,
                             trim=None if trim is None else trim.at(foot.t)).theta  # fmt: skip
        return setpoints_within_rates(theta, period)

    assert keeps(None)
    checked = search_trim(NET, foot, start.theta1, cycle_t=foot.t)
    assert checked is not None and keeps(checked)
    unchecked = search_trim(NET, foot, start.theta1)
    assert unchecked is not None and not keeps(unchecked)
    assert checked.energy_J < checked.untrimmed_energy_J  # what is kept still saves


def test_the_service_follows_its_trim_and_the_live_energy_is_evaluates() -> None:
    base = load_config()
    config = replace(base, control=replace(base.control, rate_hz=RATE, energy_comparison=False, trim="searched"),
                     trajectory=replace(base.trajectory, start=(0.0, -0.8), end=(0.4, -0.8), loop=False))  # fmt: skip
    controller = build_controller(config)
    source = controller.trajectory
    trim = source.accel_trim
    assert trim is not None and np.count_nonzero(trim.values) > 0
    assert source.trim(0) == trim.at(np.zeros(1))[0]
    # what the cycle's solver gives from the start pose: step 0 (X_0 to X_0), then, from the first tracking cycle
    # (k = 1: sample 2; the controller steps from the start pose straight there), X_k → X_{k+1} with the path ahead
    # and the trim at k + 1
    def cycle_poses(trimmed: bool) -> dict[int, np.ndarray]:
        solver = EiknnSolver(NET, "exact", period=1 / RATE)
        solver.reset(source.start_theta1)
        X = source.samples
        solver.step(*X[0], *X[0], source.preview(0, solver.offsets))
        return {k + 1: solver.step(*source.at(k), *source.at(k + 1), source.preview(k + 1, solver.offsets),
                                   source.trim(k + 1) if trimmed else 0.0)[0] for k in range(1, len(X))}  # fmt: skip

    poses, untrimmed_poses = cycle_poses(True), cycle_poses(False)
    tracked: dict[int, list[float]] = {}

    def watch(k: int, t: float, out: object, rig: object, c: object = controller) -> None:
        if c.phase == "track":  # type: ignore[attr-defined]
            tracked[c._k_ref] = out.records["/setpoint"]["theta"]  # type: ignore[attr-defined]

    run_lockstep(config, 3.0, FirmwareConfig(command_timeout=5.0 / RATE), controller=controller, on_cycle=watch)
    assert len(tracked) > 100, "too few tracking cycles"
    moved = 0.0
    for k, theta in tracked.items():  # the cycle commands the trimmed poses
        if k in poses:
            assert theta == pytest.approx(poses[k].tolist(), abs=1e-12), k
            moved = max(moved, float(np.max(np.abs(poses[k] - untrimmed_poses[k]))))
    assert moved > 1e-3  # rad: and the trim moved them
    # the live figure runs the same trim from the same start, on the same path as evaluate would
    table = path_energy(source, NET, SETTINGS)
    path = service_path(source.trajectory, source.loop)
    live = table.at(10**6)["eiknn_exact"]
    assert live == pytest.approx(_scored(path, trim, source.start_theta1).energy_J["model_P"], rel=1e-9)  # type: ignore[attr-defined]
    untrimmed = _scored(path, "none", source.start_theta1).energy_J["model_P"]  # type: ignore[attr-defined]
    assert live < untrimmed


def test_a_loaded_path_gets_a_trim_and_none_keeps_the_network_alone() -> None:
    config = load_config()  # the shipped file: trim = "searched"
    assert config.control.trim == "searched"
    solver = EiknnSolver(NET, "exact", period=config.control.period)
    request = {"kind": "table8", "params": {"start": [0.0, -0.7], "end": [0.4, -0.7], "duration": 2.0}, "loop": True}
    source = loaded_source(request, config, solver)
    assert source.accel_trim is not None and source.start_choice is not None
    # one value per control sample of the pass (there and back), at the sample's time along it
    expected = source.accel_trim.at(sample_times(source)[: len(source.samples)])
    assert [source.trim(k) for k in range(len(source.samples))] == expected.tolist()
    assert source.trim(len(source.samples) + 3) == source.trim(3)  # looped: the next pass takes it again
    alone = replace(config, control=replace(config.control, trim="none"))
    assert loaded_source(request, alone, solver).accel_trim is None
    # hil ctl status says what was chosen (the status reply's plan)
    plan = path_plan(source)
    assert plan["start_deg"] == pytest.approx(math.degrees(source.start_choice.theta1), abs=0.01)
    assert plan["trim"]["trim_segments"] == len(source.accel_trim.values) and 0 < plan["trim"]["trim_saving"] < 1
    assert path_plan(loaded_source(request, alone, solver))["trim"] is None
    status = {"mode": "trajectory", "trajectory": "table8", "plan": plan}
    assert not schemas.problems(schemas.STATUS, {**status, "state": "inactive", "fault": None, "armed_by": None})
    line = describe({"command": "load", "ok": True, "state": "inactive", "status": status})
    assert f"start hip {plan['start_deg']:.1f}°" in line and f"of {plan['trim']['trim_segments']} segments" in line


def test_a_trim_the_path_cannot_follow_is_dropped_not_the_path(caplog: pytest.LogCaptureFixture) -> None:
    # no search gives such a trim (it is checked at the cycle's period); a trim set by hand stands for one that
    # passed the search's check on its own preview samples and failed the cycle's
    foot = quintic_line((0.0, -0.7), (0.4, -0.7), 2.0, name="S1T2")
    source = TrajectorySource(foot, 0.005, False)
    wild = AccelTrim(0.1, np.where(np.arange(20) % 2 == 0, 60.0, -60.0), 1.0, 1.0, False, 0, 0, 0.0)
    source.set_trim(wild, wild.at(sample_times(source)[: len(source.samples)]))
    solver = EiknnSolver(NET, "exact", period=0.005)
    with caplog.at_level(logging.WARNING, logger="hil.service"):
        check_planned(source, solver)
    assert source.accel_trim is None and source.trim(100) == 0.0
    assert "dropped" in caplog.text and "S1T2" in caplog.text


def test_the_search_stops_at_its_budget_and_keeps_what_it_kept() -> None:
    full = search_trim(NET, S2T3, -0.76)
    assert full is not None and full.complete
    cut = search_trim(NET, S2T3, -0.76, max_samples=20_000)  # a few segments' worth of rollouts
    assert cut is not None and not cut.complete and cut.passes == 1
    assert cut.rollouts < full.rollouts / 4
    assert full.energy_J <= cut.energy_J <= cut.untrimmed_energy_J == full.untrimmed_energy_J
    assert cut.as_dict()["trim_complete"] is False


def test_the_trim_setting_is_checked() -> None:
    with pytest.raises(ConfigError, match=r"control\.trim"):
        parse_config({"control": {"trim": "always"}})
    with pytest.raises(ValueError, match="trim 'some'"):
        EvaluateSettings(trim="some")
    with pytest.raises(TypeError, match="policy network"):
        search_trim(load_paper_model(), S2T3)  # type: ignore[arg-type]
    source = TrajectorySource(S2T3, 0.01, False)
    with pytest.raises(ValueError, match="one value per sample"):
        source.set_trim(AccelTrim(0.1, np.zeros(20), 1.0, 1.0, True, 0, 0, 0.0), np.zeros(3))
