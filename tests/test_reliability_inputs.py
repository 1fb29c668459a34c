"""Reliability: malformed configuration, trajectory and model files given to `hil run`.

Each case is one file and the message the operator must get: `hil run: error: <what and where, what to do>` on
stderr and exit status 2, before any bus is opened or anything moves. The cases run in process through
`hil.cli.main` (the same path as the command); one runs as a real subprocess to check the exit status end to end.
"""

from __future__ import annotations

import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hil.cli import main
from hil.eiknn.modelfile import PAPER_MODEL

REPO = Path(__file__).resolve().parent.parent
QUIET = "[telemetry]\nenabled = false\n[logging]\nenabled = false\n"  # no side effects if a case were accepted

CONFIGS = {
    "wrong type": ('[control]\nrate_hz = "fast"\n', "control.rate_hz = 'fast': expected a number in [5, 5000]"),
    "NaN": ("[servo]\nkp = nan\n", "servo.kp = nan: expected a number ≥ 0"),
    "infinite": ("[estimator]\nmax_age_s = inf\n", "estimator.max_age_s = inf: expected a number > 0"),
    "missing field": ('[trajectory]\nkind = "file"\n', 'trajectory.path: required for kind = "file"'),
    "unknown key": ("[control]\nrate = 1000\n", "control.rate: unknown setting; did you mean control.rate_hz?"),
    "unknown section": ("[servos]\nkp = 8.0\n", "[servos]: unknown section; did you mean [servo]?"),
    "out of range": ("[control]\nrate_hz = 100000\n", "control.rate_hz = 100000: expected a number in [5, 5000]"),
    "unstable gains": ("[servo]\nkp = 2000.0\n", "servo.kp = 2000 with control.rate_hz = 1000: the sampled"),
    "start out of workspace": ("[trajectory]\nstart = [2.0, 0.0]\n", "[trajectory] kind 'table8', path 'table8': "
                               "the foot position (2.000, 0.000) m at t = 0.000 s has no pose within the joint"),
    "line through the unreachable core": ("[trajectory]\nend = [0.0, -0.1]\n", "has no pose within the joint and "
                                          "HDU limits"),
    "TOML syntax": ("[control\nrate_hz = 1000\n", "TOML syntax error"),
    "not UTF-8": (b"[control]\nrate_hz = 1000 # \xff\n", "not UTF-8 text"),
    "bad Zenoh endpoint": ('[telemetry]\nenabled = false\nlisten = ["127.0.0.1:7447"]\n[logging]\nenabled = false\n',
                           'expected Zenoh endpoints like'),
}

TRAJECTORIES = {
    "missing header": ("0,0.0,-0.6\n1,0.1,-0.6\n", "line 1: header is '0,0.0,-0.6'; it must be exactly 't,x,y'"),
    "wrong column count": ("t,x,y\n0,0.0\n", "line 2: 2 columns; every line needs 3 values: t,x,y"),
    "not a number": ("t,x,y\n0,zero,-0.6\n1,0.1,-0.6\n", "line 2: x = 'zero' is not a number"),
    "NaN": ("t,x,y\n0,0.0,-0.6\n1,nan,-0.6\n", "line 3: x = nan is not a finite number"),
    "time not increasing": ("t,x,y\n0,0.0,-0.6\n0,0.1,-0.6\n", "line 3: t = 0 s does not increase"),
    "one sample": ("t,x,y\n0,0.0,-0.6\n", "1 samples; a trajectory needs at least 2 lines"),
    "out of workspace": ("t,x,y\n0,0.0,-0.6\n1,5.0,5.0\n", "line 3: (x, y) = (5.0000, 5.0000) m is outside the "
                         "leg's reachable workspace"),
}


def shipped_arrays() -> dict[str, np.ndarray]:
    with np.load(PAPER_MODEL, allow_pickle=False) as data:  # the format-1 file (the policy: test_policy.py)
        return {name: data[name] for name in data.files}


def model_file(folder: Path, case: str) -> Path:
    path = folder / "model.npz"
    arrays = shipped_arrays()
    if case == "wrong tensor shape":
        arrays["W1"] = np.zeros((arrays["W1"].shape[0], 5))
    elif case == "wrong dtype":
        arrays["b2"] = arrays["b2"].astype(np.float32)
    elif case == "NaN weights":
        arrays["W2"] = arrays["W2"].copy()
        arrays["W2"][0, 0] = np.nan
    elif case == "missing array":
        del arrays["out_hi"]
    elif case == "empty normalisation":
        arrays["in_hi"] = arrays["in_lo"].copy()
    elif case == "pickled array in an npz":
        arrays["W1"] = np.array([{"evil": "payload"}], dtype=object)
    elif case == "a pickle":
        path.write_bytes(pickle.dumps({"W1": [[1.0]]}))
        return path
    np.savez(path, **arrays)  # object arrays are pickled by savez: what an attacker would ship
    return path


# A model trained on another leg is not malformed: the service runs it with a warning (tests/test_leg_pipeline.py)
MODELS = {
    "wrong tensor shape": "array W1 has shape",
    "wrong dtype": "array b2 has shape (3,) float32, expected (3,) float64",
    "NaN weights": "array W2 contains NaN or infinity",
    "missing array": "missing arrays out_hi",
    "empty normalisation": "normalisation ranges are empty",
    "pickled array in an npz": "pickled objects are refused",
    "a pickle": "not an .npz archive (pickles and other formats are refused for safety)",
}


def hil_run(config: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    rc = main(["run", "--config", str(config), "--seconds", "0.05"])
    return rc, capsys.readouterr().err


@pytest.mark.parametrize("case", CONFIGS)
def test_malformed_configuration(case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text, expected = CONFIGS[case]
    path = tmp_path / "bad.toml"
    if isinstance(text, str):
        text = (text if "[telemetry]" in text else text + QUIET).encode()
    path.write_bytes(text)
    rc, err = hil_run(path, capsys)
    assert rc == 2 and err.startswith("hil run: error: ") and expected in err, err
    assert len(err.strip().splitlines()) == 1  # one line, no traceback


@pytest.mark.parametrize("case", TRAJECTORIES)
def test_malformed_trajectory_file(case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text, expected = TRAJECTORIES[case]
    (tmp_path / "foot.csv").write_text(text)
    path = tmp_path / "c.toml"
    path.write_text('[trajectory]\nkind = "file"\npath = "foot.csv"\n' + QUIET)
    rc, err = hil_run(path, capsys)
    assert rc == 2 and expected in err and str(tmp_path / "foot.csv") in err, err


@pytest.mark.parametrize("case", MODELS)
def test_malformed_model_file(case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    model = model_file(tmp_path, case)
    path = tmp_path / "c.toml"
    path.write_text('[model]\npath = "model.npz"\n' + QUIET)
    rc, err = hil_run(path, capsys)
    assert rc == 2 and MODELS[case] in err and str(model) in err, err


def test_a_pickle_is_refused_with_exit_status_2_by_the_real_command(tmp_path: Path) -> None:
    model_file(tmp_path, "a pickle")
    path = tmp_path / "c.toml"
    path.write_text('[model]\npath = "model.npz"\n' + QUIET)
    hil = Path(sys.executable).with_name("hil")  # the installed command (`python -m hil.cli` double-imports)
    proc = subprocess.run([str(hil), "run", "--config", str(path)], cwd=REPO,
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().endswith("pickles and other formats are refused for safety)")
