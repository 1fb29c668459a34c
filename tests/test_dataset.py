"""Label dataset: samples from DP nodes, skipping with reasons, file round trip and validation, `hil dp`."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

import hil
from hil.cli import main as hil_main
from hil.dp.lattice import LatticeSettings
from hil.leg.kinematics import foot_position
from hil.leg.params import LEG
from hil.offline.dataset import (
    PROVENANCE_KEYS,
    DatasetError,
    generate_labels,
    load_dataset,
    node_samples,
    save_dataset,
)
from hil.trajectory import quintic_line, table8_line
from hil.trajectory.csvfile import write_trajectory_csv

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

FAST = LatticeSettings(n_theta=256)


@pytest.fixture(scope="module")
def labels():
    lines = [table8_line("S1T2"), quintic_line((0.4, -0.6), (0.0, -0.8), 2.0, name="coarse-infeasible")]
    return generate_labels(lines, FAST, seed=7, workers=1)


def test_node_samples_pair_previous_and_current_position():
    X = np.array([[0.0, -0.7], [0.1, -0.7], [0.2, -0.71]])
    inputs, targets = node_samples(X, np.zeros((3, 3)))
    np.testing.assert_array_equal(inputs[0], [0.0, -0.7, 0.0, -0.7])  # at rest before node 0
    np.testing.assert_array_equal(inputs[2], [0.1, -0.7, 0.2, -0.71])
    assert targets.shape == (3, 3)


def test_labels_reach_their_inputs_and_infeasible_ones_are_counted(labels):
    assert len(labels) == 125  # 2 s at 16.1 ms spacing; the second line is skipped
    np.testing.assert_allclose(foot_position(labels.targets), labels.inputs[:, 2:], atol=1e-12)
    counts = labels.provenance["counts"]
    assert counts == {"trajectories": 2, "feasible": 1, "skipped": 1, "samples": 125,
                      "skip_reasons": {"HDU velocity/acceleration limits cannot be met with N_θ=256": 1}}
    assert labels.provenance["skipped"][0]["name"] == "coarse-infeasible"
    assert np.all(labels.trajectory == 0) and np.array_equal(labels.node, np.arange(125))


@pytest.mark.slow  # spawning workers that import numba costs seconds on 2 cores
def test_parallel_pool_gives_the_same_labels(labels):
    lines = [table8_line("S1T2"), quintic_line((0.4, -0.6), (0.0, -0.8), 2.0, name="coarse-infeasible")]
    pooled = generate_labels(lines, FAST, seed=7, workers=2)
    np.testing.assert_array_equal(pooled.targets, labels.targets)


def test_round_trip_without_pickle(labels, tmp_path):
    path = save_dataset(tmp_path / "labels.npz", labels)
    assert [p.name for p in tmp_path.iterdir()] == ["labels.npz"]  # the temporary file was renamed away
    back = load_dataset(path)
    np.testing.assert_array_equal(back.inputs, labels.inputs)
    np.testing.assert_array_equal(back.targets, labels.targets)
    assert set(PROVENANCE_KEYS) <= set(back.provenance)
    assert back.provenance["leg_digest"] == LEG.digest()
    assert back.provenance["code_version"] == hil.__version__
    assert back.provenance["dp_settings"]["n_theta"] == 256 and back.provenance["seed"] == 7
    with np.load(path, allow_pickle=False) as raw:
        assert all(raw[name].dtype != object for name in raw.files)


def _rewrite(path, **changes):
    with np.load(path, allow_pickle=False) as raw:
        arrays = {name: raw[name] for name in raw.files}
    arrays.update(changes)
    arrays = {k: v for k, v in arrays.items() if v is not None}
    np.savez(path, **arrays)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"targets": None}, "lacks the arrays"),
        ({"inputs": np.zeros((3, 4))}, "shape"),
        ({"node": np.zeros(125, dtype=np.int64)}, "dtype"),
        ({"provenance": np.array("{not json")}, "not valid JSON"),
        ({"provenance": np.array(json.dumps({"format": "eiknn-dp-labels/1"}))}, "provenance lacks"),
    ],
)
def test_loader_names_the_defect(labels, tmp_path, change, message):
    path = save_dataset(tmp_path / "labels.npz", labels)
    _rewrite(path, **change)
    with pytest.raises(DatasetError, match=message):
        load_dataset(path)


def test_loader_rejects_nan_pickle_foreign_leg_and_junk(labels, tmp_path):
    path = save_dataset(tmp_path / "labels.npz", labels)
    bad = labels.targets.copy()
    bad[3, 1] = np.nan
    _rewrite(path, targets=bad)
    with pytest.raises(DatasetError, match="non-finite"):
        load_dataset(path)
    np.savez(path, inputs=np.array([{"x": 1}], dtype=object))
    with pytest.raises(DatasetError, match="pickle"):
        load_dataset(path)
    other = save_dataset(tmp_path / "other.npz", labels)
    from dataclasses import replace

    with pytest.raises(DatasetError, match="regenerate"):
        load_dataset(other, leg=replace(LEG, limits=replace(LEG.limits, v_max=0.2)))
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(DatasetError, match=r"junk\.npz"):
        load_dataset(tmp_path / "junk.npz")
    with pytest.raises(DatasetError, match="does not exist"):
        load_dataset(tmp_path / "absent.npz")
    assert zipfile.is_zipfile(other)


def test_hil_dp_writes_labels_from_a_csv(tmp_path, capsys):
    csv = tmp_path / "line.csv"
    write_trajectory_csv(csv, table8_line("S2T1").resample(41))  # a short file: reading it checks every row
    out = tmp_path / "labels.npz"
    assert hil_main(["dp", "--out", str(out), "--trajectory", str(csv), "--n-theta", "256", "--workers", "1"]) == 0
    printed = capsys.readouterr().out
    assert f"wrote {out}: 125 samples from 1 of 1 trajectories" in printed
    assert len(load_dataset(out)) == 125


@pytest.mark.parametrize(
    "argv",
    [
        ["--out", "labels.txt", "--trajectories", "1"],
        ["--out", "x.npz", "--trajectories", "-1"],
        ["--out", "x.npz", "--trajectories", "0"],
        ["--out", "x.npz", "--seed", "403", "--trajectories", "1"],
        ["--out", "x.npz", "--margin", "40", "--trajectories", "1"],
        ["--out", "x.npz", "--trajectory", "/nonexistent.csv"],
    ],
)
def test_hil_dp_bad_arguments_exit_2(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert hil_main(["dp", *argv]) == 2
    assert capsys.readouterr().err.startswith("hil dp: error: ")
    assert not list(tmp_path.iterdir())
