"""The user's t,x,y trajectory file: round trip, atomic write, and one clear error per kind of bad input."""

import os
import warnings
from pathlib import Path

import numpy as np
import pytest

from hil.trajectory import (
    TrajectoryError,
    TrajectoryLimitWarning,
    quintic_line,
    read_trajectory_csv,
    write_trajectory_csv,
)

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

GOOD = "t,x,y\n0.0,0.0,-0.7\n0.5,0.05,-0.7\n1.0,0.1,-0.7\n"


def _file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "path.csv"
    path.write_text(text, encoding="utf-8")
    return path


def test_round_trip_keeps_every_bit(tmp_path: Path) -> None:
    foot = quintic_line((0.0, -0.6), (0.4, -0.7), 2.0, dt=0.01)
    path = tmp_path / "s1t1.csv"
    write_trajectory_csv(path, foot)
    assert path.read_text().splitlines()[0] == "t,x,y"
    back = read_trajectory_csv(path)
    assert back.source == "file" and back.name == "s1t1"
    np.testing.assert_array_equal(back.t, foot.t)
    np.testing.assert_array_equal(back.X, foot.X)
    # spline derivatives of the sampled quintic are close to the analytic ones
    np.testing.assert_allclose(back.velocity(foot.t[5:-5]), foot.X_dot[5:-5], atol=2e-4)
    assert [p.name for p in tmp_path.iterdir()] == ["s1t1.csv"]  # no temporary left behind


def test_time_is_shifted_to_start_at_zero(tmp_path: Path) -> None:
    foot = read_trajectory_csv(_file(tmp_path, "t,x,y\n10.0,0.0,-0.7\n10.5,0.05,-0.7\n\n"))
    np.testing.assert_allclose(foot.t, [0.0, 0.5])


def test_write_is_atomic_when_it_fails(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = _file(tmp_path, GOOD)
    foot = quintic_line((0.0, -0.6), (0.4, -0.7), 2.0, dt=0.5)

    def failing_fsync(fd: int) -> None:
        raise OSError(5, "Input/output error")

    # a disk error at the last moment: the old file must survive intact and no temporary may stay behind
    monkeypatch.setattr(os, "fsync", failing_fsync)
    with pytest.raises(OSError, match="Input/output"):
        write_trajectory_csv(path, foot)
    assert path.read_text() == GOOD
    assert [p.name for p in tmp_path.iterdir()] == ["path.csv"]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", r"line 1: missing header"),
        ("0.0,0.0,-0.7\n1.0,0.1,-0.7\n", r"line 1: header is '0.0,0.0,-0.7'; it must be exactly 't,x,y'"),
        ("time,x,y\n0,0,-0.7\n", r"line 1: header is 'time,x,y'"),
        ("t,x,y\n0.0,0.0,-0.7\n0.5,0.05\n", r"line 3: 2 columns; every line needs 3 values"),
        ("t,x,y\n0.0,0.0,-0.7\n0.5,abc,-0.7\n", r"line 3: x = 'abc' is not a number"),
        ("t,x,y\n0.0,0.0,-0.7\n0.5,nan,-0.7\n", r"line 3: x = nan is not a finite number"),
        ("t,x,y\n0.0,0.0,-0.7\n0.5,0.0,inf\n", r"line 3: y = inf is not a finite number"),
        ("t,x,y\n0.0,0.0,-0.7\n0.5,0.0,-0.7\n0.5,0.0,-0.7\n", r"line 4: t = 0.5 s does not increase"),
        ("t,x,y\n0.0,0.0,-0.7\n", r"1 samples; a trajectory needs at least 2"),
        (
            "t,x,y\n0.0,0.0,-0.7\n1.0,0.0,-0.2\n",
            r"line 3: \(x, y\) = \(0.0000, -0.2000\) m is outside the leg's reachable workspace",
        ),
    ],
)
def test_bad_files_get_one_line_errors_naming_file_and_line(tmp_path: Path, text: str, message: str) -> None:
    path = _file(tmp_path, text)
    with pytest.raises(TrajectoryError, match=message) as info:
        read_trajectory_csv(path)
    assert str(info.value).startswith(str(path)) and "\n" not in str(info.value)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(TrajectoryError, match="cannot read the file"):
        read_trajectory_csv(tmp_path / "absent.csv")


def test_too_fast_a_foot_is_warned_about(tmp_path: Path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_trajectory_csv(_file(tmp_path, GOOD))  # 0.1 m/s of foot is easy
    fast = "t,x,y\n0.0,0.0,-0.7\n0.1,0.5,-0.7\n"  # 5 m/s: no pose can do that with |ṡ| ≤ 0.1 m/s (bound ~3.3)
    with pytest.warns(TrajectoryLimitWarning, match=r"line 2: foot speed 5.000 m/s exceeds 3\.\d+ m/s"):
        read_trajectory_csv(_file(tmp_path, fast))
