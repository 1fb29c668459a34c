"""The leg file where it is used: the simulated rig's leg (`firmware-sim --leg`, `hil demo --rig-leg`), the leg the
service believes (`[model] leg`, `hil demo --model-leg`), the offline pipeline on it (`hil dp`, `train`, `policy`,
`evaluate --leg`), the model file's record of its leg and the service's warning when they differ."""

from __future__ import annotations

import contextlib
import json
import logging
import sys
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from firmware_sim.main import main as firmware_main
from hil import cli
from hil.eiknn import ModelFileError, load_model
from hil.eiknn.policy import PolicyNet
from hil.eiknn.policy_train import MlpSettings
from hil.leg.legfile import leg_from_mapping, load_leg, write_leg
from hil.leg.params import LEG
from hil.offline.dataset import load_dataset
from hil.offline.policy_dagger import DaggerSettings
from hil.service.closed_loop import build_controller
from hil.service.config import ConfigError, load_config, with_leg
from hil.service.control import schemas
from hil.service.control.core import ControlCore
from hil.service.ctl import describe

pytestmark = pytest.mark.compute  # lockstep and offline runs: nothing here is timed by the wall clock

NU3 = "# oil three times as viscous\n[oil]\nnu = 1.38e-4\n"  # docs/model.md's ISO VG46 x3: pipe losses x3
BAD = {
    "unknown table": ("[hdux]\nA0 = 2.4e-6\n", "[hdux]: unknown table; did you mean hdu?"),
    "unknown key": ("[hdu]\nA00 = 2.4e-6\n", "hdu.A00: unknown parameter; did you mean A0?"),
    "wrong type": ('[friction]\nF_c = "50"\n', "friction.F_c = '50': expected a finite number"),
    "negative area": ("[hdu]\nA1 = -5.97e-4\n", "hdu.A1 = -0.000597: expected a number > 0 m²"),
    "mass of zero": ("[masses]\nm = [5.0, 0.0, 0.6]\n", "masses.m[1] = 0.0: expected a number > 0 kg"),
}


def _write(folder: Path, name: str, text: str) -> Path:
    path = folder / name
    path.write_text(text)
    return path


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


@pytest.mark.parametrize("flag", ["--rig-leg", "--model-leg"])
@pytest.mark.parametrize("case", BAD)
def test_demo_refuses_a_bad_leg_file_with_one_line(case: str, flag: str, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    text, expected = BAD[case]
    bad = _write(tmp_path, "bad.toml", text)
    logs = tmp_path / "logs"
    rc = cli.main(["demo", "--lockstep", "--seconds", "1", "--no-telemetry", "--log-dir", str(logs), flag, str(bad)])
    line = _one_line(capsys.readouterr().err)
    assert rc == 2 and line.startswith(f"hil demo: error: {flag}: {bad}: ") and expected in line, line
    assert not logs.exists()  # nothing written


@pytest.mark.parametrize("case", BAD)
def test_firmware_sim_refuses_a_bad_leg_file_with_one_line(case: str, tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    text, expected = BAD[case]
    bad = _write(tmp_path, "bad.toml", text)
    truth = tmp_path / "truth.json"
    rc = firmware_main(["--interface", "virtual", "--channel", "legtest", "--leg", str(bad), "--truth-out",
                        str(truth), "--duration", "0.1"])  # fmt: skip
    line = _one_line(capsys.readouterr().err)
    assert rc == 2 and line.startswith(f"firmware-sim: {bad}: ") and expected in line, line
    assert not truth.exists()


@pytest.mark.parametrize("command", [["dp", "--out", "{out}.npz"], ["policy", "--out", "{out}.npz"],
                                     ["train", "--labels", "none.npz", "--out", "{out}.npz"], ["evaluate", "--json"]])
def test_the_offline_commands_refuse_a_bad_leg_file(command: list[str], tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    bad = _write(tmp_path, "bad.toml", BAD["mass of zero"][0])
    argv = [a.format(out=tmp_path / "out") for a in command] + ["--leg", str(bad)]
    assert cli.main(argv) == 2
    line = _one_line(capsys.readouterr().err)
    assert line.startswith(f"hil {command[0]}: error: --leg: {bad}: masses.m[1] = 0.0"), line
    assert list(tmp_path.iterdir()) == [bad]


def test_firmware_sim_runs_its_leg_and_says_which(tmp_path: Path) -> None:
    leg_file = _write(tmp_path, "nu3.toml", NU3)
    truth = tmp_path / "truth.json"
    rc = firmware_main(["--interface", "virtual", "--channel", "legtest-ok", "--leg", str(leg_file), "--truth-out",
                        str(truth), "--duration", "0.05"])  # fmt: skip
    assert rc == 0 and json.loads(truth.read_text())["leg"] == load_leg(leg_file).digest() != LEG.digest()


def _demo(tmp_path: Path, capsys: pytest.CaptureFixture[str], *legs: str) -> dict[str, Any]:
    # without the searches and the methods' comparison at load: seconds each, not what this test is about
    quick = _write(tmp_path, "quick.toml", '[control]\ntrim = "none"\nenergy_comparison = false\n')
    # a log folder per run: a log's name is its start's second, and two 1 s lockstep demos can start in one
    logs = tmp_path / f"logs{len(list(tmp_path.glob('logs*')))}"
    argv = ["demo", "--lockstep", "--seconds", "1", "--no-telemetry", "--json", "--log-dir", str(logs),
            "--config", str(quick)]
    assert cli.main(argv + list(legs)) == 0
    return json.loads(capsys.readouterr().out)


def test_demo_runs_the_rig_on_its_leg_and_the_service_on_its_own(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    nu3 = _write(tmp_path, "nu3.toml", NU3)
    digest = load_leg(nu3).digest()
    # the rig's oil is thicker; the service still accounts the nominal leg's model P on the motion it measures
    rig_only = _demo(tmp_path, capsys, "--rig-leg", str(nu3))
    e = rig_only["energy_J"]
    assert rig_only["leg"] == {"rig": digest, "service": LEG.digest(), "nominal": LEG.digest(), "model": LEG.digest()}
    assert rig_only["state"] == "active" and e["ground_truth"] > 1.5 * e["accounted_model_P"]  # 24.6 J vs 14.6 J
    # told the same leg, the service's accounting follows the rig's truth
    both = _demo(tmp_path, capsys, "--rig-leg", str(nu3), "--model-leg", str(nu3))
    e2 = both["energy_J"]
    assert both["leg"]["rig"] == both["leg"]["service"] == digest and both["leg"]["model"] == LEG.digest()
    assert e2["ground_truth"] == pytest.approx(e["ground_truth"], rel=1e-3)
    assert e2["accounted_model_P"] == pytest.approx(e2["ground_truth"], rel=0.01)
    with open(both["mcap"], "rb") as f:  # the log says which legs it was made with
        run = next(m.metadata for m in make_reader(f).iter_metadata() if m.name == "run")
    assert run["leg"] == run["rig_leg"] == digest


def test_a_config_names_the_leg_relative_to_its_folder(tmp_path: Path) -> None:
    _write(tmp_path, "leg.toml", NU3 + "[limits]\na_max = 0.4\n")
    config = load_config(_write(tmp_path, "hil.toml", '[model]\nleg = "leg.toml"\n'))
    assert config.model.leg == tmp_path / "leg.toml" and config.leg == load_leg(tmp_path / "leg.toml")
    assert config.leg.oil.nu == 1.38e-4 and config.estimator.accel_sigma == 0.4  # the filter's default follows
    assert load_config(None).leg is LEG
    believing = with_leg(load_config(None), config.leg, tmp_path / "leg.toml")  # hil demo --model-leg
    assert believing.leg == config.leg and believing.estimator.accel_sigma == 0.4
    tuned = load_config(_write(tmp_path, "tuned.toml", "[estimator]\naccel_sigma = 0.7\n"))
    assert with_leg(tuned, config.leg, None).estimator.accel_sigma == 0.7  # a configured value stays
    _write(tmp_path, "bad.toml", '[model]\nleg = "nowhere.toml"\n')
    with pytest.raises(ConfigError, match=r"^model.leg: leg file '.*nowhere.toml': not found"):
        load_config(tmp_path / "bad.toml")


def test_hil_run_refuses_a_config_with_a_bad_leg_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _write(tmp_path, "leg.toml", BAD["negative area"][0])
    config = _write(tmp_path, "hil.toml", '[model]\nleg = "leg.toml"\n[logging]\nenabled = false\n')
    assert cli.main(["run", "--config", str(config), "--seconds", "0.05"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert line.startswith(f"hil run: error: model.leg: {tmp_path / 'leg.toml'}: hdu.A1 = -0.000597"), line


def _controller(config_text: str, folder: Path) -> Any:
    config = load_config(_write(folder, "hil.toml", config_text))
    control = replace(config.control, rate_hz=100.0, trim="none", energy_comparison=False)
    return build_controller(replace(config, control=control))


def test_the_service_warns_and_status_says_when_its_model_was_trained_on_another_leg(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:  # fmt: skip
    _write(tmp_path, "nu3.toml", NU3)
    with caplog.at_level(logging.WARNING, logger="hil.service"):
        nominal = _controller("", tmp_path)
        assert not caplog.records
        other = _controller('[model]\nleg = "nu3.toml"\n', tmp_path)
    (record,) = caplog.records
    assert "was trained on leg " + LEG.digest() in record.getMessage() and "nu3.toml" in record.getMessage()
    assert other.leg is other.config.leg and other.servo.leg is other.leg and other.accounting.leg is other.leg
    assert other.solver.leg is other.leg
    replies = {}
    for name, controller in (("nominal", nominal), ("other", other)):
        status = ControlCore(controller).status(0.0)
        assert schemas.problems(schemas.STATUS, status, "status") == []
        replies[name] = {"ok": True, "command": "status", "state": status["state"], "reason": None,
                         "status": status}
    assert replies["nominal"]["status"]["leg"] == {"digest": LEG.digest(), "file": None,
                                                   "model_digest": LEG.digest(), "mismatch": False}
    leg = replies["other"]["status"]["leg"]
    assert leg["mismatch"] and leg["file"] == str(tmp_path / "nu3.toml") and leg["model_digest"] == LEG.digest()
    assert leg["digest"] == load_leg(tmp_path / "nu3.toml").digest()
    assert "warning" not in describe(replies["nominal"])
    assert f"warning: its model was trained on leg {LEG.digest()}" in describe(replies["other"])


# A leg that differs from the nominal one in every table, a little: the service's leg in the trace below
EVERY_PART = {"geometry": {"l3": 0.3591}, "limits": {"v_max": 0.1001}, "hdu": {"A0": 3.0e-6, "p_s": 9.9e6},
              "friction": {"F_c": 41.0}, "oil": {"nu": 4.7e-5}, "masses": {"m": [5.01, 2.0, 0.6]},
              "lines": {"hose": {"length": 2.01}, "passage1": {"zeta": 1.51}, "passage2": {"zeta": 1.52}}}


@contextlib.contextmanager
def nominal_leg_calls() -> Iterator[set[str]]:
    """Every call into hil/ and firmware_sim/ in the block is traced; an argument that is the nominal leg or one of its
    parts means a call that took the module default instead of the leg it was given (the leg file's own reading,
    which starts from the nominal parts, and the digest comparisons are not counted)."""
    nominal = {id(LEG): "LEG", **{id(getattr(LEG, f)): f"LEG.{f}" for f in LEG.__dataclass_fields__},
               **{id(getattr(LEG.lines, f)): f"LEG.lines.{f}" for f in LEG.lines.__dataclass_fields__}}
    found: set[str] = set()

    def trace(frame: Any, event: str, arg: Any) -> None:
        code = frame.f_code
        if event != "call" or not ("/hil/" in code.co_filename or "/firmware_sim/" in code.co_filename) or \
                code.co_filename.endswith("legfile.py"):
            return
        for name in code.co_varnames[:code.co_argcount + code.co_kwonlyargcount]:
            value = frame.f_locals.get(name)
            if value is not None and id(value) in nominal and not (code.co_name == "digest" and value is LEG):
                caller = frame.f_back
                found.add(f"{code.co_name}({name}={nominal[id(value)]}) from "
                          f"{caller.f_code.co_filename}:{caller.f_lineno}" if caller else "?")

    sys.setprofile(trace)
    try:
        yield found
    finally:
        sys.setprofile(None)


def test_no_part_of_the_service_falls_back_to_the_nominal_leg(tmp_path: Path) -> None:
    """The service's way (build, a lockstep run on a rig of the same leg, a loaded path, the other trajectory kinds)
    on a leg that differs in every table, traced (nominal_leg_calls)."""
    from firmware_sim.plant import PlantConfig
    from hil.cycle.trajectory_source import build_trajectory
    from hil.eiknn import EiknnSolver
    from hil.service.closed_loop import run_lockstep
    from hil.service.control.paths import loaded_source
    from hil.sim.demo import demo_firmware, ride_through_pauses

    leg = leg_from_mapping(EVERY_PART)
    config = load_config(None)
    config = ride_through_pauses(replace(config, model=replace(config.model, params=leg),
                                         control=replace(config.control, rate_hz=100.0, energy_comparison=False)))
    with nominal_leg_calls() as found:
        controller = build_controller(config)
        result, _, _ = run_lockstep(config, 0.3, firmware=demo_firmware(100.0), controller=controller,
                                    plant=PlantConfig(leg=leg, step=5e-5))  # fmt: skip
        solver = EiknnSolver(controller.solver.net, controller.solver.mode, controller.leg, period=controller.period)
        loaded_source({"csv": "t,x,y\n0,0.10,-0.65\n2,0.16,-0.65\n", "name": "f"}, config, solver, controller.leg)
        for kind in ("gait", "random"):
            build_trajectory(replace(config.trajectory, kind=kind), leg)
    assert result.state == "active" and controller.leg is leg
    assert not found, sorted(found)


def _thick_oil_every_part(folder: Path) -> Path:
    """A leg file of EVERY_PART with the oil three times as viscous: a run on it that touched a nominal part is a
    leak (nominal_leg_calls), and its energy differs measurably."""
    path = folder / "nu3.toml"
    write_leg(path, leg_from_mapping({**EVERY_PART, "oil": {"nu": 1.38e-4}}), comment="tests/test_leg_pipeline.py")
    return path


def test_labels_training_and_evaluation_on_a_leg_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    nu3 = _thick_oil_every_part(tmp_path)
    leg = load_leg(nu3)
    labels, model = tmp_path / "labels.npz", tmp_path / "paper.npz"
    assert cli.main(["dp", "--out", str(labels), "--trajectories", "1", "--points", "2", "--n-theta", "64",
                     "--workers", "1", "--leg", str(nu3)]) == 0  # fmt: skip
    assert load_dataset(labels, leg).provenance["leg_digest"] == leg.digest()
    capsys.readouterr()
    train = ["train", "--labels", str(labels), "--out", str(model), "--hidden", "3", "--restarts", "1",
             "--epochs", "2"]  # fmt: skip
    assert cli.main(train) == 2 and "was made for leg parameters" in capsys.readouterr().err  # labels of another leg
    assert cli.main([*train, "--leg", str(nu3)]) == 0
    net = load_model(model, leg)
    assert net.trained_leg == leg.digest() and net.provenance["leg"] == {"digest": leg.digest(), "file": str(nu3)}
    with pytest.raises(ModelFileError, match="--leg FILE"):
        load_model(model)  # the nominal leg's tools refuse it ...
    assert load_model(model, any_leg=True).trained_leg == leg.digest()  # ... unless told to take any leg
    assert load_model().trained_leg == LEG.digest()  # the shipped files record theirs

    csv = _write(tmp_path, "line.csv", "t,x,y\n0,0.10,-0.65\n2,0.20,-0.65\n")
    scores = {}
    for legs in ([], ["--leg", str(nu3)]):
        capsys.readouterr()
        with nominal_leg_calls() as found:
            assert cli.main(["evaluate", "--trajectory", str(csv), "--methods", "geometric,eiknn_exact", "--start",
                             "network", "--trim", "none", "--json", *legs]) == 0  # fmt: skip
        assert bool(found) != bool(legs), sorted(found)  # the nominal leg's run is seen; none of the other's
        out = capsys.readouterr()
        report = json.loads(out.out)
        scores[bool(legs)] = report["trajectories"][0]["methods"]
        assert report["leg"]["digest"] == (leg if legs else LEG).digest()
        assert ("warning: the --model network was trained on leg" in out.err) == bool(legs)
    for method in ("geometric", "eiknn_exact"):  # the same poses, the thicker oil's pipe losses
        assert scores[True][method]["energy_J"]["model_P"] > 1.05 * scores[False][method]["energy_J"]["model_P"]


def test_hil_policy_trains_on_the_leg_file_and_records_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import hil.offline.policy_dagger as dagger

    small = replace(DaggerSettings(), n_theta=128, perturbed=1, policy=MlpSettings(hidden=(6, 6), steps=30),
                    refit_steps=10, start=MlpSettings(hidden=(3, 3), steps=20), rollout_dt=4e-3)
    monkeypatch.setattr(dagger, "DaggerSettings", lambda **kw: replace(small, **{k: v for k, v in kw.items()
                                                                                 if k != "n_theta"}))
    nu3 = _thick_oil_every_part(tmp_path)
    out = tmp_path / "policy.npz"
    with nominal_leg_calls() as found:  # paths, DP, labels, fits and DAgger rollouts all on the leg file's leg
        assert cli.main(["policy", "--out", str(out), "--trajectories", "0", "--lines", "4", "--preview", "0.25",
                         "--rounds", "1", "--workers", "1", "--leg", str(nu3)]) == 0  # fmt: skip
    assert not found, sorted(found)
    net = load_model(out, load_leg(nu3))
    assert isinstance(net, PolicyNet) and net.trained_leg == load_leg(nu3).digest()
    assert net.provenance["leg"]["file"] == str(nu3) and np.isfinite(net.policy.weights[0]).all()
