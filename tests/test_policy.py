"""The policy network: the DP's policy as labels, DAgger, its model file, its solver step, the DP reference's
expansion, label jobs on a dask cluster."""

from __future__ import annotations

import itertools
import json
import socket
from dataclasses import replace

import numpy as np
import pytest

from hil import cli
from hil.dp.lattice import LatticeSettings, clamp_into_band, interpolate_hip, solve_nodes
from hil.dp.policy import solve_policy
from hil.eiknn import EiknnSolver, ModelFileError, PolicyNet, load_model, load_paper_model, save_model
from hil.eiknn.network import Eiknn
from hil.eiknn.policy import Mlp, feature_names, features, path_preview, start_feature_names
from hil.eiknn.policy_train import MlpSettings
from hil.leg import kinematics
from hil.leg.band_map import band_map
from hil.offline.policy_dagger import DaggerSettings, preview_offsets, solve_policies, train_policy
from hil.trajectory import quintic_line, random_set

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

SMALL = LatticeSettings(n_theta=256)


@pytest.fixture(scope="module")
def line():
    return quintic_line((0.0, -0.6), (0.4, -0.7), 2.0, name="S1T1", source="table8")


@pytest.fixture(scope="module")
def dp_policy(line):
    nodes = line.resample(125)
    return solve_policy("S1T1", nodes.t, nodes.X, LatticeSettings(n_theta=256))


def test_the_dp_policy_queried_along_its_optimum_reproduces_the_optimum(dp_policy):
    k, theta1, rate = dp_policy.optimal_states()
    accel = dp_policy.next_accel(k, theta1, rate)
    theta = dp_policy.grid[dp_policy.j]
    assert np.allclose(theta1 + dp_policy.T * (rate + dp_policy.T * accel), theta[1:], atol=1e-12)


def test_the_dp_policy_followed_from_another_start_is_that_starts_optimum(dp_policy, line):
    # rolling the queried policy forward from an off-optimum start reproduces the DP solved for that fixed start
    start = dp_policy.start + 12 * dp_policy.delta
    theta, rate = [start], 0.0
    for k in range(len(dp_policy.t) - 1):
        a = float(dp_policy.next_accel(np.array([k]), np.array([theta[-1]]), np.array([rate]))[0])
        rate += dp_policy.T * a
        theta.append(theta[-1] + dp_policy.T * rate)
    nodes = line.resample(125)
    fixed = solve_nodes(nodes.t, nodes.X, LatticeSettings(n_theta=256, start=start))
    assert fixed.feasible
    assert np.allclose(theta, fixed.theta[:, 0], atol=1e-9)
    assert not np.allclose(theta, dp_policy.grid[dp_policy.j])  # a different path: the test can tell


def test_the_spline_expansion_keeps_the_dp_step_rates_and_node_accelerations(line):
    nodes = line.resample(125)
    result = solve_nodes(nodes.t, nodes.X, LatticeSettings(n_theta=1024))
    t = np.arange(0.0, 2.0, 1e-4)
    th = interpolate_hip(result.t, result.theta[:, 0], t, "spline")
    mid = result.t[:-1] + 0.5 * result.step
    rate = np.interp(mid, t[1:] - 0.5e-4, np.diff(th) / 1e-4)
    assert np.allclose(rate, np.diff(result.theta[:, 0]) / result.step, atol=2e-3)
    acc = np.diff(th, 2) / 1e-8
    node_acc = np.diff(result.theta[:, 0], 2) / result.step**2
    assert np.max(np.abs(acc)) <= np.max(np.abs(node_acc)) * 1.0001 + 1e-9
    pchip = interpolate_hip(result.t, result.theta[:, 0], t, "pchip")
    assert np.max(np.abs(np.diff(pchip, 2) / 1e-8)) > 2 * np.max(np.abs(node_acc))  # what the spline fixes


def test_clamp_into_band_moves_only_poses_outside_the_limits(line):
    X = line.position(np.linspace(0.0, 2.0, 50))
    inside = np.full(50, np.radians(-20.0))
    outside = np.full(50, np.radians(-80.0))
    assert np.array_equal(clamp_into_band(X, inside), inside)
    fixed = clamp_into_band(X, outside)
    assert np.all(kinematics.within_limits(kinematics.ik_hip(X, fixed)))


@pytest.fixture(scope="module")
def tiny_net():
    paths = random_set(11, 4, n_points=2)
    settings = DaggerSettings(offsets=preview_offsets(0.25), rounds=1, n_theta=128, perturbed=1,
                              policy=MlpSettings(hidden=(8, 8), steps=80), refit_steps=40,
                              start=MlpSettings(hidden=(4, 4), steps=40), rollout_dt=4e-3)
    net, report = train_policy(paths, settings, workers=1)
    return net, report, paths


def test_dagger_adds_the_visited_states_and_the_network_runs_in_both_forms(tiny_net):
    net, report, paths = tiny_net
    assert [r["round"] for r in report.rounds] == [0, 1] and report.rounds[1]["added"] > 0
    assert report.rounds[1]["labels"] == report.rounds[0]["labels"] + report.rounds[1]["added"]
    foot = paths[0]
    solver = EiknnSolver(net, "exact", period=1e-3)
    t = foot.t
    preview = path_preview(foot, t, net.offsets)
    prev = np.concatenate([foot.X[:1], foot.X[:-1]])
    with_preview = solver.solve(prev, foot.X, preview)
    assert solver.preview_active and with_preview.within_limits.all()
    solver.step(*prev[0], *foot.X[0])
    assert not solver.preview_active  # no preview given: posture-only form, and it says so
    posture_only = solver.solve(prev, foot.X)
    assert posture_only.within_limits.all()
    assert np.allclose(kinematics.foot_position(with_preview.theta), foot.X, atol=1e-9)


def test_the_compiled_step_is_the_networks_rate_integrated(tiny_net):
    net, _, paths = tiny_net
    foot = paths[0]
    solver = EiknnSolver(net, "network", period=1e-3)
    X0 = foot.X[0]
    theta0, _, _ = solver.step(*X0, *X0, path_preview(foot, np.zeros(1), net.offsets)[0])
    ahead = path_preview(foot, np.zeros(1), net.offsets)[0] - X0
    assert theta0[0] == pytest.approx(net.start(np.concatenate([X0, ahead.reshape(-1)])), abs=1e-12)
    X1 = foot.position(np.array([1e-3]))[0]
    p1 = path_preview(foot, np.array([1e-3]), net.offsets)[0]
    theta1, _, _ = solver.step(*X0, *X1, p1)
    feat = np.concatenate([[theta0[0], 0.0], X1, (X1 - X0) / 1e-3, (p1 - X1).reshape(-1)])
    assert theta1[0] == pytest.approx(theta0[0] + 1e-6 * net.policy(feat), abs=1e-12)  # from rest: T²·θ̈1


def test_policy_model_file_round_trip_and_refusals(tiny_net, tmp_path):
    net = tiny_net[0]
    path = save_model(tmp_path / "p.npz", net)
    back = load_model(path)
    assert isinstance(back, PolicyNet) and back.offsets == net.offsets
    x = np.random.default_rng(0).normal(size=(5, back.policy.n_in))
    assert np.allclose(back.policy(x), net.policy(x))
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    meta = json.loads(arrays["meta"].tobytes())
    for change in ({"inputs": meta["inputs"][:-2]}, {"preview_offsets_s": [0.5, 0.1]},
                   {"hidden": {"policy": [8], "start": [4, 4]}}):
        bad = {**arrays, "meta": np.frombuffer(json.dumps({**meta, **change}).encode(), dtype=np.uint8)}
        np.savez(tmp_path / "bad.npz", **bad)
        with pytest.raises(ModelFileError):
            load_model(tmp_path / "bad.npz")
    np.savez(tmp_path / "short.npz", **{**arrays, "policy_W1": arrays["policy_W1"][:, :-2]})
    with pytest.raises(ModelFileError, match="policy_W1"):
        load_model(tmp_path / "short.npz")
    with pytest.raises(ModelFileError, match="policy network"):
        load_paper_model(path)
    assert isinstance(load_paper_model(), Eiknn)  # the paper's 4-input file still loads


def test_preview_longer_than_the_path_is_one_line_exit_2(tiny_net, tmp_path, capsys):
    net = replace(tiny_net[0], offsets=(0.5, 1.0, 2.0, 4.0))
    path = save_model(tmp_path / "long.npz", net)
    csv = tmp_path / "short.csv"
    t = np.linspace(0.0, 1.0, 1001)
    csv.write_text("t,x,y\n" + "".join(f"{a},{0.1 * a},{-0.65}\n" for a in t))
    assert cli.main(["evaluate", "--model", str(path), "--trajectory", str(csv), "--methods", "eiknn_exact"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "previews 4 s" in err[0]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_scheduler_is_one_line_exit_2(tmp_path, capsys):
    argv = ["policy", "--out", str(tmp_path / "m.npz"), "--trajectories", "0", "--lines", "2", "--n-theta", "64",
            "--scheduler", f"tcp://127.0.0.1:{_free_port()}"]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no dask scheduler answers" in err[0]
    assert not (tmp_path / "m.npz").exists()


def test_labels_on_a_local_two_worker_cluster_equal_a_serial_run():
    distributed = pytest.importorskip("distributed")
    paths = random_set(11, 4, n_points=2)
    serial = solve_policies(paths, SMALL, workers=1)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:  # fmt: skip
        remote = solve_policies(paths, SMALL, scheduler=cluster.scheduler_address)
    pooled = solve_policies(paths, SMALL, workers=2)
    assert sum(not isinstance(a, str) for a in serial) >= 2
    for a, b, c in zip(serial, remote, pooled, strict=True):
        if isinstance(a, str):  # an infeasible path: the same reason everywhere
            assert a == b == c
            continue
        for other in (b, c):
            assert np.array_equal(a.policy, other.policy) and np.array_equal(a.j, other.j)
            assert a.cost == other.cost


@pytest.mark.parametrize("argv", [["--n-theta", "8"], ["--paths", "0", "--lines", "0"], ["--paths", "-1"]])
def test_label_bench_refuses_bad_arguments_with_exit_2(argv, monkeypatch, capsys):
    from hil.offline import label_bench

    monkeypatch.setattr("sys.argv", ["label_bench", *argv])
    with pytest.raises(SystemExit) as exited:
        label_bench.main()
    assert exited.value.code == 2
    assert argv[1] in capsys.readouterr().err


def test_label_bench_says_when_no_path_gave_labels(monkeypatch, capsys):
    """Every path skipped by the DP (a grid too coarse for them): one line and exit 2, not a crash in the fit."""
    from hil.offline import label_bench

    skipped = "no feasible node sequence (N_θ=16): the feasible band moves too fast or closes"
    monkeypatch.setattr(label_bench, "solve_policies", lambda trajectories, *a, **k: [skipped] * len(trajectories))
    monkeypatch.setattr("sys.argv", ["label_bench", "--paths", "1", "--lines", "0", "--n-theta", "16"])
    assert label_bench.main() == 2
    err = capsys.readouterr().err
    assert "no path feasible at N_θ 16" in err and "the feasible band moves too fast" in err


def _random_band_net(start_angle: float = -0.6, offsets: tuple[float, ...] = (0.1, 0.2)) -> PolicyNet:
    """Random weights; the start network answers start_angle ± 1 mrad (inside the band, so that the pose exists)."""
    rng = np.random.default_rng(3)

    def mlp(n_in: int, out: tuple[float, float]) -> Mlp:
        sizes = [n_in, 5, 5, 1]
        return Mlp(weights=tuple(rng.normal(0, 0.5, (b, a)) for a, b in itertools.pairwise(sizes)),
                   biases=tuple(rng.normal(0, 0.1, b) for b in sizes[1:]), in_lo=-np.ones(n_in),
                   in_hi=np.ones(n_in), out_lo=out[0], out_hi=out[1])  # fmt: skip

    return PolicyNet(policy=mlp(len(feature_names(offsets, band=True)), (-5.0, 5.0)),
                     start=mlp(len(start_feature_names(offsets)), (start_angle - 1e-3, start_angle + 1e-3)),
                     offsets=offsets, band=True)  # fmt: skip


def test_the_band_map_reads_the_band_of_the_numpy_scan():
    m = band_map()
    X = np.concatenate([f.X[::97] for f in random_set(403, 2, heldout=True)])
    lo, hi = m.at(X)
    ref_lo, ref_hi = kinematics.hip_band(X)
    assert np.isfinite(lo).all() and np.isfinite(ref_lo).all()
    # interpolated between grid points 10 mm apart: within a degree almost everywhere, a few where an edge kinks
    assert np.median(np.abs(lo - ref_lo)) < 1e-3 and np.max(np.abs(lo - ref_lo)) < np.radians(5)
    assert np.median(np.abs(hi - ref_hi)) < 1e-3 and np.max(np.abs(hi - ref_hi)) < np.radians(5)
    assert np.isnan(m.at(np.array([[5.0, 5.0], [0.0, 0.0]]))[0]).all()  # off the grid / unreachable: no band


def test_the_compiled_step_sees_the_band_distances_of_the_offline_features():
    foot = random_set(11, 1, n_points=2)[0]
    lo, hi = band_map().at(foot.X[0])
    net = _random_band_net(float(0.5 * (lo + hi)))
    solver = EiknnSolver(net, "network", period=1e-3)
    X0 = foot.X[0]
    theta0, _, _ = solver.step(*X0, *X0, path_preview(foot, np.zeros(1), net.offsets)[0])
    X1 = foot.position(np.array([1e-3]))[0]
    p1 = path_preview(foot, np.array([1e-3]), net.offsets)[0]
    theta1, _, _ = solver.step(*X0, *X1, p1)
    feat = features(theta0[:1], np.zeros(1), X1[None], ((X1 - X0) / 1e-3)[None], (p1 - X1)[None], band_map())
    assert feat.shape == (1, len(feature_names(net.offsets, band=True)))
    assert np.all(feat[0, -6:] != 0.0)  # the band is there at the target and the preview points
    assert theta1[0] == pytest.approx(theta0[0] + 1e-6 * net.policy(feat[0]), abs=1e-12)
    without = replace(net, band=False, policy=replace(net.policy, weights=(net.policy.weights[0][:, :-6],
                                                                            *net.policy.weights[1:]),
                                                      in_lo=net.policy.in_lo[:-6], in_hi=net.policy.in_hi[:-6]))
    other = EiknnSolver(without, "network", period=1e-3)
    other.step(*X0, *X0, path_preview(foot, np.zeros(1), net.offsets)[0])
    assert other.step(*X0, *X1, p1)[0][0] != pytest.approx(theta1[0], abs=1e-12)  # the band inputs count


def test_a_band_policy_file_round_trips_and_its_flag_is_checked(tmp_path):
    net = _random_band_net()
    path = save_model(tmp_path / "band.npz", net)
    back = load_model(path)
    assert isinstance(back, PolicyNet) and back.band and back.policy.n_in == net.policy.n_in
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    meta = json.loads(arrays["meta"].tobytes())
    for change, match in (({"band_inputs": "yes"}, "band_inputs"), ({"band_inputs": False}, "inputs")):
        bad = {**arrays, "meta": np.frombuffer(json.dumps({**meta, **change}).encode(), dtype=np.uint8)}
        np.savez(tmp_path / "bad.npz", **bad)
        with pytest.raises(ModelFileError, match=match):
            load_model(tmp_path / "bad.npz")


def test_hil_policy_band_inputs_trains_a_network_that_sees_the_band(tmp_path, monkeypatch):
    import hil.offline.policy_dagger as dagger

    small = replace(DaggerSettings(), n_theta=128, perturbed=1, policy=MlpSettings(hidden=(6, 6), steps=30),
                    refit_steps=10, start=MlpSettings(hidden=(3, 3), steps=20), rollout_dt=4e-3)
    made = []

    def settings(**kw):  # the CLI's settings on a small lattice and short fits, so that the test runs in seconds
        made.append(replace(small, **{k: v for k, v in kw.items() if k != "n_theta"}))
        return made[-1]

    monkeypatch.setattr(dagger, "DaggerSettings", settings)
    out = tmp_path / "band.npz"
    argv = ["policy", "--out", str(out), "--trajectories", "0", "--lines", "4", "--preview", "0.25", "--rounds", "1",
            "--workers", "1", "--band-inputs"]
    assert cli.main(argv) == 0
    net = load_model(out)
    assert made[0].band and isinstance(net, PolicyNet) and net.band
    assert net.policy.n_in == len(feature_names(net.offsets, band=True)) == 6 + 2 * 4 + 2 + 2 * 4
