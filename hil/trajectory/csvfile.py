"""The user's foot-trajectory file: CSV with the header exactly ``t,x,y`` (s, m, m in the hip frame, x forward,
y up), one sample per line, t strictly increasing. The time may start anywhere; it is shifted to start at 0.

Reading rejects, with the file, the line and what to do: a missing or wrong header, a wrong column count, a value
that is not a finite number, t not strictly increasing, fewer than 2 samples, a point outside the leg's reachable
workspace. A foot faster than any in-limit pose can follow with |ṡ| ≤ v_max is only warned about (a
:class:`TrajectoryLimitWarning`; :func:`limit_warnings` returns the same texts), since the HIL servo and the DP
will say what they can do. Writing is atomic: a temporary file in the same folder, renamed over the target.
"""

from __future__ import annotations

import math
import os
import warnings
from pathlib import Path

import numpy as np

from hil.atomic_file import atomic_write
from hil.leg import kinematics
from hil.leg.params import LEG, Leg
from hil.trajectory.foot import FootTrajectory, TrajectoryError
from hil.trajectory.reference import foot_speed_bound

HEADER = ("t", "x", "y")
_FIRST_DATA_LINE = 2  # line numbers are 1-based and the header is line 1


class TrajectoryLimitWarning(UserWarning):
    """A trajectory that probably cannot be followed within the HDU limits."""


def _fail(path: Path, line: int | None, problem: str) -> TrajectoryError:
    where = f"{path}" if line is None else f"{path}: line {line}"
    return TrajectoryError(f"{where}: {problem}")


def _parse(path: Path, text: str) -> tuple[np.ndarray, np.ndarray]:
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        raise _fail(path, 1, "missing header; the first line must be exactly 't,x,y' (s, m, m)")
    header = tuple(cell.strip() for cell in lines[0].lstrip("\ufeff").split(","))
    if header != HEADER:
        raise _fail(path, 1, f"header is {lines[0].strip()!r}; it must be exactly 't,x,y' (s, m, m)")
    rows: list[tuple[float, float, float]] = []
    numbers: list[int] = []
    for number, raw in enumerate(lines[1:], start=_FIRST_DATA_LINE):
        if not raw.strip():
            continue  # blank lines (e.g. a trailing one) carry no sample
        cells = raw.split(",")
        if len(cells) != 3:
            raise _fail(path, number, f"{len(cells)} columns; every line needs 3 values: t,x,y")
        values = []
        for name, cell in zip(HEADER, cells, strict=True):
            try:
                value = float(cell)
            except ValueError:
                raise _fail(path, number, f"{name} = {cell.strip()!r} is not a number") from None
            if not math.isfinite(value):
                raise _fail(path, number, f"{name} = {cell.strip()} is not a finite number; give a value in SI units")
            values.append(value)
        if rows and values[0] <= rows[-1][0]:
            raise _fail(
                path,
                number,
                f"t = {values[0]:g} s does not increase (previous t = {rows[-1][0]:g} s); sort the "
                "samples by time and remove duplicates",
            )
        rows.append((values[0], values[1], values[2]))
        numbers.append(number)
    if len(rows) < 2:
        raise _fail(path, None, f"{len(rows)} samples; a trajectory needs at least 2 lines of t,x,y after the header")
    return np.asarray(rows), np.asarray(numbers)


def read_trajectory_csv(path: str | os.PathLike[str], name: str | None = None, leg: Leg = LEG) -> FootTrajectory:
    """Read and validate a ``t,x,y`` file (see the module docstring). Raises :class:`TrajectoryError`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise _fail(path, None, f"cannot read the file ({exc}); give a readable UTF-8 CSV file") from None
    return parse_trajectory_csv(text, path.stem if name is None else name, path, leg)


def parse_trajectory_csv(text: str, name: str, where: str | os.PathLike[str] = "trajectory",
                         leg: Leg = LEG) -> FootTrajectory:
    """The same checks on a file's content (a path sent over the control interface); ``where`` names it in the
    messages. Raises :class:`TrajectoryError`."""
    path = Path(where)
    data, numbers = _parse(path, text)
    X = data[:, 1:]
    lo, _ = kinematics.hip_band(X, leg=leg)
    outside = ~np.isfinite(lo)
    if outside.any():
        k = int(np.argmax(outside))
        raise _fail(
            path,
            int(numbers[k]),
            f"(x, y) = ({X[k, 0]:.4f}, {X[k, 1]:.4f}) m is outside the leg's reachable workspace "
            f"({int(outside.sum())} of {len(X)} points are); x is forward and y up from the hip, in metres",
        )
    foot = FootTrajectory(name=name, source="file", t=data[:, 0] - data[0, 0], X=X)
    for text_ in limit_warnings(foot, numbers, path, leg):
        warnings.warn(text_, TrajectoryLimitWarning, stacklevel=2)
    return foot


def limit_warnings(
    foot: FootTrajectory, numbers: np.ndarray | None = None, path: str | os.PathLike[str] | None = None, leg: Leg = LEG
) -> list[str]:
    """Texts about samples where the foot moves faster than any in-limit pose allows (a necessary condition of the
    HDU speed limit; see :func:`hil.trajectory.reference.foot_speed_bound`). Empty when none."""
    speed = np.linalg.norm(foot.X_dot, axis=1)
    bound = foot_speed_bound(foot.X, foot.X_dot, leg=leg)
    fast = speed > bound
    if not fast.any():
        return []
    k = int(np.argmax(fast))
    line = f"line {int(numbers[k])}" if numbers is not None else f"t = {foot.t[k]:.3f} s"
    where = f"{path}: {line}" if path is not None else f"trajectory {foot.name!r}: {line}"
    return [
        f"{where}: foot speed {speed[k]:.3f} m/s exceeds {bound[k]:.3f} m/s, the most any pose there allows with "
        f"HDU speeds ≤ {leg.limits.v_max} m/s ({int(fast.sum())} samples); slow the trajectory down (stretch t)"
    ]


def write_trajectory_csv(path: str | os.PathLike[str], foot: FootTrajectory) -> None:
    """Write ``foot`` as ``t,x,y`` with full float precision, atomically (nothing half-written on a crash)."""
    path = Path(path)
    body = "".join(f"{t!r},{x!r},{y!r}\n" for t, (x, y) in zip(foot.t.tolist(), foot.X.tolist(), strict=True))
    with atomic_write(path, "w", encoding="utf-8", newline="\n") as f:
        f.write(",".join(HEADER) + "\n" + body)
