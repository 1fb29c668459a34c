"""EIKNN network, model file safety, and the exact-closure solver."""

import pickle
from dataclasses import replace

import numpy as np
import pytest

from hil.eiknn import EiknnSolver, ModelFileError, load_model, save_model
from hil.eiknn.train import TrainSettings, train
from hil.leg.kinematics import foot_position, hip_band, ik_hip, sample_workspace, within_limits
from hil.leg.params import LEG

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)


@pytest.fixture(scope="module")
def synthetic() -> tuple[np.ndarray, np.ndarray]:
    """A smooth redundancy resolution (θ1 at 40 % of the feasible band) the network can learn quickly."""
    rng = np.random.default_rng(0)
    X, _ = sample_workspace(1500, rng)
    lo, hi = hip_band(X)
    theta = ik_hip(X, 0.6 * lo + 0.4 * hi)
    X_prev = X + rng.normal(scale=0.003, size=X.shape)
    return np.concatenate([X_prev, X], axis=1), theta


@pytest.fixture(scope="module")
def trained(synthetic):
    inputs, theta = synthetic
    return train(inputs, theta, TrainSettings(hidden=8, restarts=1, epochs=60, seed=1))


def test_levenberg_marquardt_learns_the_map(trained) -> None:
    net, report = trained
    assert report.epochs > 5
    assert report.mse_test < report.history[0]["mse_train"] / 10  # learned, not memorised noise
    assert max(report.rmse_test_deg) < 6.0
    assert net.n_parameters == 8 * 4 + 8 + 3 * 8 + 3


def test_exact_closure_puts_the_foot_on_the_point(trained, synthetic) -> None:
    net, _ = trained
    inputs, _ = synthetic
    sol = EiknnSolver(net, "exact").solve(inputs[:, :2], inputs[:, 2:])
    assert sol.within_limits.all()
    assert np.abs(foot_position(sol.theta) - inputs[:, 2:]).max() < 1e-12
    pure = EiknnSolver(net, "network").solve(inputs[:, :2], inputs[:, 2:])
    assert np.abs(foot_position(pure.theta) - inputs[:, 2:]).max() > 1e-4  # the paper's mode is approximate
    np.testing.assert_allclose(pure.theta, net.predict(inputs), atol=1e-12)


def test_exact_closure_clamps_an_infeasible_hip_angle(trained) -> None:
    net, _ = trained
    X = np.array([0.0, -0.6])
    lo, _ = hip_band(X)
    # force the network's hip output far below the band by shifting its output bias
    low = replace(net, b2=net.b2 - np.array([2.0, 0.0, 0.0]))
    theta, ok, clamped = EiknnSolver(low, "exact").step(0.0, -0.6, 0.0, -0.6)
    assert ok and clamped
    assert theta[0] == pytest.approx(lo, abs=1e-9)
    assert within_limits(theta)


def test_model_file_round_trip(tmp_path, trained) -> None:
    net, _ = trained
    path = save_model(tmp_path / "m.npz", net)
    back = load_model(path)
    np.testing.assert_array_equal(back.W1, net.W1)
    assert back.provenance["training"]["hidden"] == 8
    assert not list(tmp_path.glob("*.tmp"))


def test_model_file_rejects_a_pickle(tmp_path) -> None:
    path = tmp_path / "evil.npz"
    path.write_bytes(pickle.dumps({"W1": np.zeros((4, 4))}))
    with pytest.raises(ModelFileError, match=r"not an \.npz"):
        load_model(path)


def test_model_file_rejects_object_arrays(tmp_path) -> None:
    path = tmp_path / "obj.npz"
    np.savez(path, W1=np.array([{"a": 1}], dtype=object))
    with pytest.raises(ModelFileError, match="pickled"):
        load_model(path)


@pytest.mark.parametrize(
    ("name", "value", "message"),
    [("W1", np.zeros((8, 5)), "shape"), ("b2", np.zeros(4), "shape"), ("W2", np.full((3, 8), np.nan), "NaN")],
)
def test_model_file_rejects_bad_arrays(tmp_path, trained, name, value, message) -> None:
    net, _ = trained
    path = save_model(tmp_path / "m.npz", net)
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    arrays[name] = value
    np.savez(path, **arrays)
    with pytest.raises(ModelFileError, match=message):
        load_model(path)


def test_model_file_rejects_other_leg_parameters(tmp_path, trained) -> None:
    net, _ = trained
    other = replace(LEG, friction=replace(LEG.friction, F_c=10.0))
    path = save_model(tmp_path / "m.npz", net, leg=other)
    with pytest.raises(ModelFileError, match="retrain"):
        load_model(path)
    with pytest.raises(ModelFileError, match="not found"):
        load_model(tmp_path / "absent.npz")
