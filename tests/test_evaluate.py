"""Offline evaluation with the shipped model: scores, acceptance bounds (paper Table 7), energies vs the DP and the
baselines, and `hil evaluate` (JSON shape, CSV outputs, exit status 2 on bad input with nothing written)."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

from hil import cli
from hil.eiknn import DEFAULT_MODEL, PAPER_MODEL, load_model
from hil.leg import kinematics
from hil.offline.evaluate import METHODS, EvaluateSettings, evaluate
from hil.trajectory import random_set, table8_line, write_trajectory_csv
from hil.trajectory.table8 import TABLE8_LINES

# untimed, yet run by the timed worker: it balances the two workers' shares (tests/conftest.py)

COARSE = EvaluateSettings(n_theta=512)
# The shipped model does not meet these acceptance bounds yet (figures in docs/offline.md). The bounds stay as the
# brief sets them; strict, so a model that meets them turns the marks into failures to be removed.


@pytest.fixture(scope="module")
def net():
    return load_model()


@pytest.fixture(scope="module")
def s1t1(net):
    return evaluate(table8_line("S1T1"), net, COARSE)


@pytest.fixture(scope="module")
def heldout(net):
    # short held-out paths (3 via points): seeds of HELDOUT_SEEDS never make training data
    paths = random_set(404, 2, n_points=3, heldout=True)
    return [evaluate(p, net, EvaluateSettings(n_theta=1024)) for p in paths]


def test_every_method_is_scored_on_the_trajectorys_samples(s1t1):
    assert tuple(s1t1.runs) == METHODS
    for method, run in s1t1.runs.items():
        assert run.joint.theta.shape == (len(s1t1.foot), 3), method
        assert np.array_equal(run.joint.t, s1t1.foot.t)
        assert run.score.feasible, (method, run.score.reason)


def test_exact_closure_and_the_closed_form_methods_put_the_foot_on_the_path(s1t1):
    for method in ("eiknn_exact", "dp", "geometric", "gradient_projection"):
        pct = s1t1.runs[method].score.peak_error_pct
        assert pct["x"] <= 0.01 and pct["y"] <= 0.01, method
    assert s1t1.runs["dls"].score.peak_error_m["norm"] == pytest.approx(1.59e-3, rel=0.05)  # docs/model.md §5.6 drift


def test_scores_agree_with_an_independent_recomputation(s1t1):
    run = s1t1.runs["eiknn"]
    err = np.abs(kinematics.foot_position(run.joint.theta) - s1t1.foot.X)
    assert run.score.peak_error_pct["x"] == pytest.approx(100 * err[:, 0].max() / 0.4)
    assert run.score.peak_error_pct["y"] == pytest.approx(100 * err[:, 1].max() / 0.1)
    assert run.score.hip_amplitude_deg == pytest.approx(np.degrees(np.ptp(run.joint.theta[:, 0])))
    geo = s1t1.runs["geometric"].score
    assert geo.energy_J["model_P"] == pytest.approx(9.981, rel=0.005)  # docs/model.md §5.6
    assert sum(geo.energy_P_hdu_J) == pytest.approx(geo.energy_J["model_P"])


def test_pure_network_meets_the_paper_error_bound_on_random_paths(heldout):
    """Paper Table 7 method 2: 1.50-1.63 % (x) and 3.91-4.00 % (y) of travel; our bound 1.6 % and 3.9 %."""
    for ev in heldout:
        pct = ev.runs["paper_eiknn"].score.peak_error_pct  # the paper's 4-input network, kept for this
        assert pct["x"] <= 1.6 and pct["y"] <= 3.9, (ev.foot.name, pct)


def test_exact_closure_is_near_the_dp_optimum_on_heldout_paths(heldout):
    # these two short held-out paths, from the start searched along each and trimmed from there: +2.8 % and +8.6 %,
    # both within every limit (the start alone: +3.3 % and +12.0 %; from the start network's guess +7.8 % and
    # +30.2 %, over the acceleration limit)
    for ev in heldout:
        exact, dp = ev.runs["eiknn_exact"].score, ev.runs["dp"].score
        assert exact.feasible and exact.within_limits and exact.velocity_within and exact.acceleration_within, \
            exact.reason
        assert exact.peak_error_pct["x"] <= 0.01 and exact.peak_error_pct["y"] <= 0.01
        assert exact.energy_J["model_P"] <= 1.10 * dp.energy_J["model_P"], ev.foot.name


ENERGY_FIELD_MODEL = DEFAULT_MODEL.with_name("eiknn_energy_field.npz")  # the candidate (hil/models/README.md)
MODELS = {"shipped": DEFAULT_MODEL, "paper": PAPER_MODEL, "energy-field": ENERGY_FIELD_MODEL}


S1T1_ABOVE = pytest.mark.xfail(strict=True, reason="the paper model is 3.6 % above the geometric constraint on S1T1")


@pytest.mark.parametrize(("name", "model"), [
    pytest.param(name, model, marks=[S1T1_ABOVE] if (name, model) == ("S1T1", "paper") else [])
    for name in sorted(TABLE8_LINES) for model in sorted(MODELS)])  # fmt: skip
def test_exact_closure_beats_the_geometric_constraint_on_every_table8_line_where_it_is_feasible(name, model):
    ev = evaluate(table8_line(name), load_model(MODELS[model]),
                  EvaluateSettings(methods=("eiknn_exact", "geometric")))  # fmt: skip
    exact, geo = ev.runs["eiknn_exact"].score, ev.runs["geometric"].score
    assert exact.within_limits and exact.velocity_within
    if not geo.within_limits:
        pytest.skip(f"{name}: the geometric constraint leaves the HDU strokes, no fair comparison")
    assert exact.energy_J["model_P"] < geo.energy_J["model_P"]


BASELINES = ("geometric", "dls", "dls_clik", "gradient_projection")
# filled in from the shipped model's measured figures (docs/offline.md): lines where exact closure is not below
# every baseline that stays within the limits; strict, so a model that gets there turns the mark into a failure
# (S1T2 left the list with the start searched along the line: 5.145 J against DLS 5.146 J; S2T3 with the trim
# searched from there: 5.38 J against DLS 5.42 J, 5.66 J without it)
ABOVE_A_BASELINE: dict[str, str] = {}


@pytest.mark.parametrize("name", [
    pytest.param(name, marks=[pytest.mark.xfail(strict=True, reason=ABOVE_A_BASELINE[name])]
                 if name in ABOVE_A_BASELINE else [])
    for name in sorted(TABLE8_LINES)])  # fmt: skip
def test_the_shipped_exact_closure_is_below_every_baseline_within_the_limits_on_table8(name):
    ev = evaluate(table8_line(name), load_model(), EvaluateSettings(methods=("eiknn_exact", *BASELINES)))
    exact = ev.runs["eiknn_exact"].score
    assert exact.within_limits and exact.velocity_within
    for method in BASELINES:
        base = ev.runs[method].score
        if base.within_limits and base.velocity_within and base.acceleration_within:
            assert exact.energy_J["model_P"] < base.energy_J["model_P"], method


# ---- the command line -----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def short_line(tmp_path_factory):
    path = tmp_path_factory.mktemp("traj") / "short.csv"
    write_trajectory_csv(path, table8_line("S1T2", duration=1.0, dt=2e-3))
    return path


def test_cli_json_shape_and_outputs(short_line, tmp_path, capsys):
    joints, out = tmp_path / "joints", tmp_path / "out"
    status = cli.main(["evaluate", "--trajectory", str(short_line), "--n-theta", "512", "--json",
                       "--joints-out", str(joints), "--out", str(out)])  # fmt: skip
    assert status == 0
    report = json.loads(capsys.readouterr().out)  # exactly one JSON object on stdout
    (traj,) = report["trajectories"]
    assert traj["name"] == "short" and traj["source"] == "file"
    assert traj["travel_m"]["x"] == pytest.approx(0.4) and traj["travel_m"]["y"] == pytest.approx(0.0, abs=1e-12)
    assert set(traj["methods"]) == set(METHODS)
    for score in traj["methods"].values():
        assert {"feasible", "within_limits", "peak_error_pct", "energy_J"} <= set(score)
        assert set(score["peak_error_pct"]) == {"x", "y"} and score["peak_error_pct"]["y"] is None  # no y travel
        assert set(score["energy_J"]) == {"model_P", "model_S"}
    csv = (joints / "short_dp.csv").read_text().splitlines()
    assert csv[0] == "t,theta1,theta2,theta3" and len(csv) == 1 + 501
    values = np.loadtxt(joints / "short_eiknn_exact.csv", delimiter=",", skiprows=1)
    assert values.shape == (501, 4) and np.allclose(values[:, 0], np.linspace(0.0, 1.0, 501))
    assert (out / "results.md").read_text().startswith("# EIKNN offline evaluation")
    pictures = {f"short_{k}.png" for k in ("tracking", "energy", "joints")} | {"energy_bars.png"}
    assert {p.name for p in out.glob("*.png")} == pictures


def _bad_model(tmp_path, kind):
    path = tmp_path / "model.npz"
    if kind == "pickle":
        path.write_bytes(pickle.dumps({"W1": np.zeros((13, 4))}))
    else:
        with np.load(PAPER_MODEL, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
        arrays["W1"] = np.zeros((13, 5))
        np.savez(path, **arrays)
    return path


@pytest.mark.parametrize("case", ["outside", "malformed", "pickle", "shape"])
def test_cli_bad_input_exits_2_and_writes_nothing(case, short_line, tmp_path, capsys):
    argv = ["evaluate", "--n-theta", "512", "--out", str(tmp_path / "out"), "--joints-out", str(tmp_path / "j")]
    if case in ("outside", "malformed"):
        bad = tmp_path / "bad.csv"
        bad.write_text("t,x,y\n0,0,-0.6\n1,2.0,-0.6\n" if case == "outside" else "t,x,y\n0,0,-0.6\n1,zero,-0.6\n")
        argv += ["--trajectory", str(short_line), "--trajectory", str(bad)]
    else:
        argv += ["--trajectory", str(short_line), "--model", str(_bad_model(tmp_path, case))]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hil evaluate: error:")
    assert {"outside": "workspace", "malformed": "not a number", "pickle": "pickle", "shape": "shape"}[case] in err[0]
    assert not (tmp_path / "out").exists() and not (tmp_path / "j").exists()
