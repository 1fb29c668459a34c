"""The excite path (hil.trajectory.excite): what identification needs, within the HDU limits, as a trajectory kind
of the configuration, hil ctl load and hil demo, and never trimmed nor compared at load."""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np
import pytest

from hil.cycle.trajectory_source import TrajectorySource, build_trajectory
from hil.eiknn import load_model
from hil.eiknn.modelfile import SERVICE_MODEL
from hil.leg.drive import hdu_velocity
from hil.service import ctl
from hil.service.closed_loop import build_controller
from hil.service.config import KNOWN_PATHS, load_config, parse_config
from hil.service.control.paths import check_commanded, foot_path
from hil.service.path_start import plan_path
from hil.sim import demo
from hil.trajectory import TrajectoryError
from hil.trajectory.excite import EXCITE_DURATION, excite_path
from hil.trajectory.reference import band_reference

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)


@pytest.mark.parametrize("duration", [30.0, EXCITE_DURATION, 150.0])
def test_the_excite_path_lasts_its_duration_and_excites_every_hdu_both_ways_slow_and_fast(duration: float) -> None:
    foot = excite_path(duration)
    assert foot.source == "excite" and foot.duration == pytest.approx(duration, abs=1e-9)
    ref = band_reference(foot, n_fit=max(101, int(duration * 10)))  # a resolution (the cycle's: the next tests)
    assert ref.feasible, ref.reason
    v = hdu_velocity(ref.theta, np.gradient(ref.theta, foot.t, axis=0))
    for i in range(3):  # both flow directions, slow sliding (the Stribeck range) and fast, and holds
        assert v[:, i].max() > 0.02 and v[:, i].min() < -0.02
        slow = (np.abs(v[:, i]) > 0.002) & (np.abs(v[:, i]) < 0.015)
        assert slow.mean() > 0.05
    assert np.mean(np.abs(foot.X_dot).sum(axis=1) == 0.0) > 0.05  # at rest: the leak alone


def test_an_excite_path_too_short_for_its_speeds_says_how_long_it_must_be() -> None:
    with pytest.raises(TrajectoryError, match=r"too short; it needs at least \d+ s"):
        excite_path(10.0)


@pytest.mark.parametrize("rate", [100.0, 1000.0])
def test_the_cycle_follows_the_default_excite_path_within_the_limits(rate: float) -> None:
    config = load_config()
    config = replace(config, control=replace(config.control, rate_hz=rate, energy_comparison=True),
                     trajectory=replace(config.trajectory, kind="excite", loop=False))  # fmt: skip
    controller = build_controller(config)
    assert controller.path_energy is None  # no methods' energy on a path for identification
    source = controller.trajectory
    assert source.accel_trim is None and source.start_choice is not None  # not trimmed; its start searched
    check_commanded(TrajectorySource(source.trajectory, 1 / rate, False, source.start_choice), controller.solver)


def test_excite_is_a_kind_of_the_configuration_of_hil_ctl_load_and_of_the_demo() -> None:
    settings = parse_config({"trajectory": {"kind": "excite", "duration": 40.0}}).trajectory
    assert "excite" in KNOWN_PATHS and build_trajectory(settings).duration == pytest.approx(40.0)
    assert build_trajectory(parse_config({"trajectory": {"kind": "excite"}}).trajectory).duration == \
        pytest.approx(EXCITE_DURATION)
    parser = argparse.ArgumentParser()
    ctl.configure(parser)
    request = ctl.load_request(parser.parse_args(["load", "--kind", "excite", "--duration", "40"]))
    assert request == {"kind": "excite", "params": {"duration": 40.0}}
    assert foot_path(request).name == "excite-40"
    with pytest.raises(TrajectoryError, match=r"load --kind excite: .*too short"):
        foot_path({"kind": "excite", "params": {"duration": 5.0}})
    parser = argparse.ArgumentParser()
    demo.configure(parser)
    config = demo.demo_config(parser.parse_args(["--trajectory", "excite", "--no-telemetry"]))
    assert config.trajectory.kind == "excite" and not config.trajectory.loop and config.trajectory.duration is None


def test_a_loaded_excite_path_is_not_trimmed_even_where_trimming_is_configured() -> None:
    config = load_config()
    assert config.control.trim == "searched"
    source = TrajectorySource(excite_path(30.0), 0.01, False)
    plan_path(source, load_model(SERVICE_MODEL), replace(config, control=replace(config.control, rate_hz=100.0)))
    assert source.accel_trim is None and source.trim(100) == 0.0
