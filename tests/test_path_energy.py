"""The saving, live (hil.service.path_energy): the path the cycle follows, the lookup per control sample, the
methods scored by `hil evaluate`'s functions, and the child process that computes it. The demo test
(test_realtime) checks the figures end to end: JSON, MCAP, and against evaluate on the demo's line."""

from __future__ import annotations

import numpy as np
import pytest

from hil.cycle.trajectory_source import TrajectorySource
from hil.eiknn import load_model
from hil.offline.evaluate import EvaluateSettings, run_method, score
from hil.service import schemas
from hil.service.path_energy import (
    PATH_METHODS,
    PLANNER_METHOD,
    PathEnergy,
    PathEnergyJob,
    energy_line,
    path_energy,
    sample_times,
    service_path,
)
from hil.trajectory import quintic_line, swing_gait

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)


@pytest.mark.parametrize("loop", [False, True])
@pytest.mark.parametrize("period", [1e-3, 0.005, 0.003])  # 3 ms does not divide the 2 s line
def test_the_scored_path_is_the_one_the_cycle_indexes(loop: bool, period: float) -> None:
    source = TrajectorySource(quintic_line((0.0, -0.6), (0.4, -0.7), 2.0), period, loop)
    path, t = service_path(source.trajectory, loop), sample_times(source)
    n = len(t) - 1
    k = np.arange(n + 1)
    X_cycle = np.array([source.at(int(i)) for i in k])
    assert np.abs(path.position(t) - X_cycle).max() < 1e-9
    if loop:  # there and back: the pass ends where it began, and the next pass starts over
        assert path.cyclic and path.duration == pytest.approx(4.0) and t[-1] == pytest.approx(path.duration)
        assert np.allclose(source.at(n), source.at(0))


def test_a_looped_gait_wraps_around() -> None:
    source = TrajectorySource(swing_gait(period=4.0), 0.005, True)
    path, t = service_path(source.trajectory, True), sample_times(source)
    assert path.duration == pytest.approx(4.0) and len(t) - 1 == len(source.samples)
    assert np.abs(path.position(t[:-1]) - source.samples).max() < 1e-9


def test_lookup_counts_whole_passes_and_holds_the_end() -> None:
    c = np.array([0.0, 1.0, 3.0, 6.0])  # J at samples 0..3 of a 3-sample pass
    looped = PathEnergy({"dp": c, "dls": None}, 3, True, 0.01, {"dls": "outside"}, 0.0)
    assert looped.at(0) == {"dp": 0.0, "dls": None}
    assert looped.at(2)["dp"] == 3.0 and looped.at(3)["dp"] == 6.0 and looped.at(7)["dp"] == 2 * 6.0 + 1.0
    once = PathEnergy({"dp": c}, 3, False, 0.01, {}, 0.0)
    assert once.at(2)["dp"] == 3.0 and once.at(50)["dp"] == 6.0  # the path holds its end: no more energy


def test_a_method_outside_the_limits_has_no_figure() -> None:
    # S2T1: the geometric constraint leaves the hip limit near (0.4, −0.6) (docs/model.md §5.4); DLS stays within
    source = TrajectorySource(quintic_line((0.0, -0.6), (0.4, -0.6), 2.0), 0.01, False)
    table = path_energy(source, load_model(), EvaluateSettings(methods=("geometric", "dls")))
    figures = table.at(10_000)
    assert figures["geometric"] is None and table.reasons["geometric"], table.reasons
    assert figures["dls"] is not None and figures["dls"] > 1.0
    # the same number evaluate reports for the whole line
    path = service_path(source.trajectory, False)
    theta, reason, extra = run_method("dls", path, None)
    assert figures["dls"] == pytest.approx(score("dls", path, theta, reason, extra).score.energy_J["model_P"])


def test_the_job_reports_a_failure_instead_of_raising() -> None:
    source = TrajectorySource(quintic_line((0.0, -0.6), (0.4, -0.7), 2.0), 0.01, False)
    job = PathEnergyJob(source, None)  # type: ignore[arg-type]  # no network: evaluate refuses eiknn_exact
    try:
        assert job.wait(120.0) is None
        assert job.error is not None and "needs a trained network" in job.error
        assert job.get() is None  # and asking again is harmless
    finally:
        job.close()


def test_schema_lists_the_methods_and_the_line_reads_as_the_issue_asks() -> None:
    props = schemas.CHANNELS["/energy"]["properties"]["path_model_P"]["properties"]
    assert tuple(props) == (*PATH_METHODS, PLANNER_METHOD)
    line = energy_line({"eiknn_exact": 7.9, "geometric": 10.0, "dls": 8.5, "dp": 7.8})
    assert line == "EIKNN 7.90 J; geometric 10.00 J (-21 %), DLS 8.50 J (-7 %), DP 7.80 J (+1 %)"
    assert "DLS outside the limits" in energy_line({"eiknn_exact": 7.9, "dls": None})
