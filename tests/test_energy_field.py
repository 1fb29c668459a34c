"""The exact-closure energy field: the torch objective against the numpy leg and energy models, the fit, its
labels, and `hil field` (good and bad input)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from hil import cli
from hil.eiknn import PAPER_MODEL, EiknnSolver, load_model, load_paper_model
from hil.eiknn.energy_field import (
    ExactClosureEnergy,
    FieldSettings,
    field_band,
    field_labels,
    fit_field,
)
from hil.energy.losses import model_p_power, trajectory_energy
from hil.leg.drive import hdu_length
from hil.leg.kinematics import foot_position, ik_hip, within_limits
from hil.offline.dataset import load_dataset
from hil.trajectory import random_set, table8_line

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

NET = load_paper_model()  # the field is of the paper's 4-input network
LINES = [table8_line("S1T2"), table8_line("S2T3")]


def _theta1(objective: ExactClosureEnergy, net=NET) -> torch.Tensor:
    w = [torch.tensor(a) for a in (net.W1, net.b1, net.W2[0], net.b2[0])]
    return objective.hip_angle(*w)


def test_the_torch_objective_is_the_numpy_exact_closure_energy() -> None:
    """Same network, clamp, IK case 1, drive map and model P (steady-state friction) in numpy: to the table's
    interpolation error."""
    settings = FieldSettings(sample_dt=0.005)
    objective = ExactClosureEnergy(LINES, NET, settings)
    energy, outside = objective(_theta1(objective))
    for i, foot in enumerate(LINES):
        t = np.arange(0.0, foot.duration, settings.sample_dt)
        X = foot.position(t)
        inputs = np.concatenate([foot.position(np.maximum(t - settings.online_period, 0.0)), X], axis=1)
        lo, hi = field_band(X, settings)
        theta = ik_hip(X, np.clip(NET.predict(inputs)[:, 0], lo, hi))
        assert within_limits(theta).all()
        v = np.diff(hdu_length(theta), axis=0) / settings.sample_dt
        reference = model_p_power(v).total.sum() * settings.sample_dt
        assert float(energy[i]) == pytest.approx(reference, rel=2e-3)
    assert float(outside) >= 0.0


def test_the_objective_tracks_what_evaluate_measures() -> None:
    """The exact-closure solver on the 1 ms samples, scored by trajectory_energy (LuGre, central differences):
    the 10 ms objective is within 5 % of it, so fitting it lowers the evaluated figure."""
    objective = ExactClosureEnergy(LINES, NET)
    energy, _ = objective(_theta1(objective))
    for i, foot in enumerate(LINES):
        previous = np.concatenate([foot.X[:1], foot.X[:-1]])
        theta = EiknnSolver(NET, "exact", period=1e-3).solve(previous, foot.X).theta
        assert float(energy[i]) == pytest.approx(trajectory_energy(foot.t, theta).E_P, rel=0.05)


# the shipped network with its hip output moved away from the field it was fitted to
OFF = replace(NET, b2=NET.b2 + np.array([0.2, 0.0, 0.0]))


@pytest.fixture(scope="module")
def fitted():
    paths = random_set(21, 2, n_points=3)
    return paths, *fit_field(OFF, paths, FieldSettings(iterations=40))


def test_fitting_lowers_the_energy_and_only_touches_the_hip_output(fitted) -> None:
    paths, field, report = fitted
    assert report.energy_after_J < report.energy_before_J
    assert report.iterations == 40 and report.history[0][0] == 0
    np.testing.assert_array_equal(field.W2[1:], OFF.W2[1:])
    np.testing.assert_array_equal(field.b2[1:], OFF.b2[1:])
    assert not np.array_equal(field.W1, OFF.W1)
    assert field.provenance["energy_field"]["energy_after_J"] == report.energy_after_J
    again = fit_field(OFF, paths, FieldSettings(iterations=40))[0]
    np.testing.assert_array_equal(again.W1, field.W1)  # full batch: deterministic


def test_field_labels_close_the_foot_exactly_at_the_given_spacings(fitted) -> None:
    paths, field, _ = fitted
    spacings = (1e-3, 0.2)
    inputs, theta, index, t = field_labels(field, paths, FieldSettings(label_spacings=spacings))
    assert len(inputs) == len(theta) == len(index) == len(t) > 100
    np.testing.assert_allclose(foot_position(theta), inputs[:, 2:], atol=1e-12)
    assert within_limits(theta).all()
    for i, foot in enumerate(paths):
        mine = index == i
        back = t[mine] - np.resize(spacings, len(t))[mine]
        np.testing.assert_allclose(inputs[mine, :2], foot.position(np.maximum(back, 0.0)), atol=1e-12)
    # θ1 is the field's at the fitting's own input (X one online period back), clamped into the band
    settings = FieldSettings()
    X_prev = np.concatenate([p.position(np.maximum(t[index == i] - settings.online_period, 0.0))
                             for i, p in enumerate(paths)])  # fmt: skip
    lo, hi = field_band(inputs[:, 2:], settings)
    wanted = np.clip(field.predict(np.concatenate([X_prev, inputs[:, 2:]], axis=1))[:, 0], lo, hi)
    np.testing.assert_allclose(theta[:, 0], wanted, atol=1e-12)


def test_settings_and_paths_are_checked() -> None:
    with pytest.raises(ValueError, match="positive"):
        FieldSettings(sample_dt=0.0)
    with pytest.raises(ValueError, match="iterations"):
        FieldSettings(iterations=0)
    with pytest.raises(ValueError, match="positive"):
        FieldSettings(label_spacings=())
    with pytest.raises(ValueError, match="no trajectories"):
        ExactClosureEnergy([], NET)


def test_hil_field_writes_labels_that_hil_train_takes(tmp_path, capsys) -> None:
    out = tmp_path / "field.npz"
    assert cli.main(["field", "--model", "hil/models/eiknn_paper.npz", "--out", str(out), "--trajectories", "0",
                     "--lines", "3", "--lines-seed", "12", "--iterations", "3", "--label-trajectories", "0",
                     "--label-lines", "2"]) == 0  # fmt: skip
    text = capsys.readouterr().out
    assert f"wrote {out}" in text and "exact-closure energy on the 3 fitting paths" in text
    labels = load_dataset(out)
    assert labels.provenance["dp_settings"]["energy_field"]["iterations"] == 3
    assert labels.provenance["trajectories"] == ["random-12-0", "random-12-1"]
    assert labels.provenance["dp_settings"]["fitted_on"] == ["random-12-0", "random-12-1", "random-12-2"]
    model = tmp_path / "model.npz"
    assert cli.main(["train", "--labels", str(out), "--out", str(model), "--hidden", "4", "--restarts", "1",
                     "--epochs", "3"]) == 0  # fmt: skip
    assert load_model(model).hidden == 4


@pytest.mark.parametrize(("extra", "message"), [
    (["--model", "nope.npz"], "nope.npz"),
    (["--model", "hil/models/eiknn_paper.npz", "--seed", "403"], "held-out"),
    (["--model", "hil/models/eiknn_paper.npz", "--trajectories", "0", "--lines", "0"], "not both be 0"),
    (["--model", "hil/models/eiknn_paper.npz", "--label-lines", "-1"], "must be ≥ 0"),
    (["--model", "hil/models/eiknn_paper.npz", "--iterations", "0"], "iterations"),
])  # fmt: skip
def test_hil_field_bad_input_exits_2_with_the_reason(extra, message, tmp_path, capsys) -> None:
    out = tmp_path / "field.npz"
    assert cli.main(["field", "--out", str(out), "--trajectories", "1", "--lines", "0", *extra]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_a_fit_never_ends_worse_than_its_start(fitted) -> None:
    """From the candidate network, already fitted to energy: large Adam steps overshoot (the last iterate is worse,
    measured), and the best weights seen are returned instead."""
    paths = fitted[0]
    start = load_model(PAPER_MODEL.with_name("eiknn_energy_field.npz"))
    field, report = fit_field(start, paths, FieldSettings(iterations=5, learning_rate=0.05))
    assert report.energy_after_J <= report.energy_before_J
    assert max(energy for _, energy in report.history) > report.energy_before_J  # the overshoot happened
    objective = ExactClosureEnergy(paths, field)
    assert float(objective(_theta1(objective, field))[0].sum()) == pytest.approx(report.energy_after_J, rel=1e-12)
