"""`hil train`: labels in, a loadable model with provenance out; hidden-size choice by validation; bad input → 2."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from hil import cli
from hil.dp.lattice import LatticeSettings
from hil.eiknn import load_model
from hil.offline.dataset import generate_labels, save_dataset
from hil.offline.train_cli import hidden_sizes
from hil.trajectory import table8_line

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)


@pytest.fixture(scope="module")
def labels(tmp_path_factory):
    lines = [table8_line("S1T2"), table8_line("S2T3")]
    path = tmp_path_factory.mktemp("labels") / "labels.npz"
    save_dataset(path, generate_labels(lines, LatticeSettings(n_theta=1024), seed=1, workers=1))
    return path


def test_train_writes_a_model_with_provenance(labels, tmp_path, capsys):
    out = tmp_path / "model.npz"
    assert cli.main(["train", "--labels", str(labels), "--out", str(out), "--hidden", "4,6", "--restarts", "1",
                     "--epochs", "8"]) == 0  # fmt: skip
    text = capsys.readouterr().out
    assert f"wrote {out}" in text and "stopped:" in text and "test RMSE per joint: θ1" in text
    assert "training time" in text
    net = load_model(out)
    assert net.hidden in (4, 6)
    prov = net.provenance
    assert prov["dataset"]["samples"] == 250 and len(prov["dataset"]["sha256"]) == 64
    assert prov["dataset"]["format"] == "eiknn-dp-labels/1"
    assert prov["training"]["hidden"] == net.hidden and prov["training"]["epochs"] == 8
    assert prov["training"]["report"]["stop_reason"]
    candidates = prov["hidden_selection"]["candidates"]
    assert [c["hidden"] for c in candidates] == [4, 6]
    assert net.hidden == min(candidates, key=lambda c: c["mse_val"])["hidden"]
    theta = net.predict(np.array([0.2, -0.7, 0.2, -0.7]))
    assert theta.shape == (3,) and np.all(np.isfinite(theta))


def test_hidden_sizes_parse():
    assert hidden_sizes("13") == [13]
    assert hidden_sizes("4-7") == [4, 5, 6, 7]
    assert hidden_sizes("9,4,9") == [4, 9]
    for bad in ("x", "0", "3-", "1000"):
        with pytest.raises(cli.UsageError):
            hidden_sizes(bad)


@pytest.mark.parametrize("case", ["missing", "pickle", "hidden", "restarts"])
def test_bad_input_exits_2_and_writes_nothing(case, labels, tmp_path, capsys):
    source = labels
    extra: list[str] = []
    if case == "missing":
        source = tmp_path / "absent.npz"
    elif case == "pickle":
        source = tmp_path / "labels.npz"
        source.write_bytes(pickle.dumps({"inputs": np.zeros((30, 4))}))
    elif case == "hidden":
        extra = ["--hidden", "big"]
    else:
        extra = ["--restarts", "0"]
    out = tmp_path / "model.npz"
    assert cli.main(["train", "--labels", str(source), "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hil train: error:")
    assert not out.exists()
