"""The policy network's start chosen from its own rollouts (hil.eiknn.start_search): the solver starts where it is
told, the search finds a cheaper start than the start network's guess where there is one, and the service, `hil ctl
load`, the live path energy and `hil evaluate` all start the network at the same chosen angle."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from firmware_sim.firmware import FirmwareConfig
from hil.cycle.trajectory_source import TrajectorySource
from hil.eiknn import EiknnSolver, load_model, load_paper_model
from hil.eiknn.start_search import search_start
from hil.leg.kinematics import hip_band
from hil.leg.params import DEG
from hil.offline.evaluate import EvaluateSettings, run_method, score
from hil.service.closed_loop import build_controller, run_lockstep
from hil.service.config import ConfigError, load_config, parse_config
from hil.service.control.paths import loaded_source
from hil.service.path_energy import path_energy, service_path
from hil.trajectory import quintic_line

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

NET = load_model()
RATE = 200.0  # Hz, the lockstep run's control rate
S1T2 = quintic_line((0.0, -0.7), (0.4, -0.7), 2.0, name="S1T2")  # the start network's guess is 11° off here


def _energy(foot: object, start: str | float) -> tuple[float, bool]:
    """The network alone from ``start`` (no trim: that is tests/test_trim_search.py's)."""
    theta, reason, extra = run_method("eiknn_exact", foot, NET, EvaluateSettings(methods=("eiknn_exact",)),  # type: ignore[arg-type]
                                      start=start, trim="none")  # fmt: skip
    s = score("eiknn_exact", foot, theta, reason, extra).score  # type: ignore[arg-type]
    assert s.energy_J["model_P"] is not None, s.reason
    return s.energy_J["model_P"], s.within_limits


def test_the_solver_starts_where_it_is_told_and_forgets_it_on_the_next_reset() -> None:
    solver = EiknnSolver(NET, "exact", period=0.005)
    x, y = S1T2.X[0]
    lo, hi = hip_band(S1T2.X[:1])
    guess = solver.step(x, y, x, y)[0][0]
    for wanted in (lo[0] + 3 * DEG, hi[0] - 3 * DEG):
        solver.reset(wanted)
        theta, ok, clamped = solver.step(x, y, x, y)
        assert ok and not clamped and theta[0] == pytest.approx(wanted, abs=1e-12)
    solver.reset(hi[0] + 10 * DEG)  # outside the band: exact closure clamps it in, and says so
    theta, ok, clamped = solver.step(x, y, x, y)
    assert ok and clamped and lo[0] <= theta[0] <= hi[0] + 1e-9
    solver.reset()
    assert solver.step(x, y, x, y)[0][0] == pytest.approx(guess, abs=1e-12)


def test_the_search_beats_the_start_networks_guess_where_the_guess_is_poor() -> None:
    choice = search_start(NET, S1T2)
    assert choice is not None
    lo, hi = hip_band(S1T2.X[:1])
    assert lo[0] <= choice.theta1 <= hi[0]
    assert abs(choice.theta1 - choice.network_theta1) > 5 * DEG  # the guess is far from the best start here
    assert choice.network_energy_J is not None and choice.energy_J < choice.network_energy_J
    # scored as evaluate scores it, at the path's own 1 ms samples (the search ranks at 5 ms): cheaper, within limits
    searched, within = _energy(S1T2, choice.theta1)
    guessed, _ = _energy(S1T2, "network")
    assert within and searched < 0.95 * guessed, (searched, guessed)
    assert _energy(S1T2, "searched")[0] == searched  # evaluate's default is the same search


def test_the_service_starts_the_network_at_the_chosen_angle_and_network_keeps_the_guess() -> None:
    base = load_config()
    config = replace(base, control=replace(base.control, rate_hz=RATE, energy_comparison=False),
                     trajectory=replace(base.trajectory, start=(0.0, -0.7), end=(0.4, -0.7), loop=False))  # fmt: skip
    starts = {}
    for start in ("searched", "network"):
        cfg = replace(config, control=replace(config.control, start=start))
        controller = build_controller(cfg)
        choice = controller.trajectory.start_choice
        assert (choice is None) == (start == "network")
        settled: list[float] = []

        def watch(k: int, t: float, out: object, rig: object, c: object = controller, into: list = settled) -> None:
            if c.phase == "settle":  # type: ignore[attr-defined]
                into.append(out.records["/setpoint"]["theta"][0])  # type: ignore[attr-defined]

        run_lockstep(cfg, 2.5, FirmwareConfig(command_timeout=5.0 / RATE), controller=controller, on_cycle=watch)
        assert settled, "no settle phase in 2.5 s"
        starts[start] = settled[-1]  # the approach's goal: the pose the motion starts from
        if choice is not None:
            assert settled[-1] == pytest.approx(choice.theta1, abs=1e-9)
    assert abs(starts["searched"] - starts["network"]) > 5 * DEG


def test_a_loaded_path_gets_its_start_and_the_live_energy_uses_it() -> None:
    shipped = load_config()
    config = replace(shipped, control=replace(shipped.control, trim="none"))
    solver = EiknnSolver(NET, "exact", period=config.control.period)
    request = {"kind": "table8", "params": {"start": [0.0, -0.7], "end": [0.4, -0.7], "duration": 2.0}, "loop": False}
    source = loaded_source(request, config, solver)
    assert source.start_choice is not None and source.start_theta1 == source.start_choice.theta1
    # the live figure (path_energy) starts where the cycle does, and is what evaluate gives on the same path
    table = path_energy(source, NET, EvaluateSettings(methods=("eiknn_exact",)))
    live = table.at(10**6)["eiknn_exact"]
    path = service_path(source.trajectory, source.loop)
    assert live == pytest.approx(_energy(path, source.start_choice.theta1)[0], rel=1e-9)
    assert live == pytest.approx(_energy(path, "searched")[0], rel=1e-9)  # evaluate's own search agrees
    # with control.start = "network" a loaded path keeps the start network's guess
    network = replace(config, control=replace(config.control, start="network"))
    assert loaded_source(request, network, solver).start_choice is None


def test_the_start_setting_is_checked() -> None:
    with pytest.raises(ConfigError, match=r"control\.start"):
        parse_config({"control": {"start": "random"}})
    with pytest.raises(ValueError, match="start 'guess'"):
        EvaluateSettings(start="guess")
    with pytest.raises(TypeError, match="policy network"):
        search_start(load_paper_model(), S1T2)  # type: ignore[arg-type]


def test_no_candidate_within_the_limits_leaves_the_guess() -> None:
    # a path out of the leg's reach: no feasible hip angle at its start, no rollout within the limits
    far = quintic_line((0.0, -0.2), (0.05, -0.2), 1.0, name="out of reach")
    lo, hi = hip_band(far.X[:1])
    assert np.isnan(lo[0]) and np.isnan(hi[0])
    assert search_start(NET, far) is None
    assert TrajectorySource(far, 0.01, False).start_theta1 is None  # the solver then takes the start network's guess
