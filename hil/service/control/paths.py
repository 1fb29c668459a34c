"""A path sent with ``load``: built and validated off the cycle, before it may replace anything.

Validated like a file and then some: the CSV checks (header, numbers, time increasing, workspace), then what the
cycle would command, after timing: the cycle's solver, at the control rate, finds a pose within the limits at every
sample (what ``hil run`` checks at start) and the HDU setpoints stay within the speed and acceleration limits. The
solver used here is a separate one: the cycle's keeps its own state.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.eiknn import EiknnSolver
from hil.leg.drive import hdu_displacement
from hil.leg.params import LEG, Leg
from hil.service.config import Config, ConfigError, parse_config
from hil.service.path_start import path_start
from hil.service.trajectory_source import TrajectorySource, build_trajectory
from hil.trajectory import FootTrajectory, TrajectoryError
from hil.trajectory.csvfile import parse_trajectory_csv

Array = NDArray[np.float64]


def foot_path(request: dict[str, Any], leg: Leg = LEG) -> FootTrajectory:
    """The foot trajectory a load request describes (raises TrajectoryError with what is wrong)."""
    has_csv, kind = "csv" in request, request.get("kind")
    if has_csv == (kind is not None):
        raise TrajectoryError("load: give either csv (the file's content) or kind (table8, gait, random)")
    if has_csv:
        name = request.get("name") or "loaded"
        return parse_trajectory_csv(request["csv"], name, where=f"{name}.csv", leg=leg)
    params = dict(request.get("params") or {})
    try:  # the kind's parameters are checked as the [trajectory] section of a configuration
        settings = parse_config({"trajectory": {"kind": kind, **params}}).trajectory
    except ConfigError as exc:
        raise TrajectoryError(f"load --kind {kind}: {exc}") from None
    try:
        return build_trajectory(settings)
    except ValueError as exc:
        raise TrajectoryError(f"load --kind {kind}: {exc}") from None


# The commanded HDU path's acceleration, by second differences of the rate-limited solve at the control rate, may
# exceed a_max a little where the path itself is timed to it: the shipped random paths (timed to a_max by the band
# reference) read up to 1.13·a_max through the cycle's solver. Beyond this the servo would lag (a following-error
# fault); a path 10x too fast reads 30-40x.
ACCEL_TOLERANCE = 1.25


def commanded_poses(source: TrajectorySource, solver: EiknnSolver) -> Iterator[tuple[int, Array, bool]]:
    """The poses the cycle's solver gives along ``source``, step by step as the cycle takes them: the start pose
    (step 0, X_0 to X_0), then X_{k−1} → X_k with the path ahead of X_k (a policy network's preview), and for a
    looping path its wrap-around. Yields (k, θ, within limits); the solver is reset before and after."""
    X = source.samples
    n = len(X) if not source.loop else len(X) + 1
    solver.reset(source.start_theta1)
    try:
        theta, ok, _ = solver.step(X[0, 0], X[0, 1], X[0, 0], X[0, 1], source.preview(0, solver.offsets))
        yield 0, theta, ok
        for k in range(1, n):
            a, b = X[(k - 1) % len(X)], X[k % len(X)]
            theta, ok, _ = solver.step(a[0], a[1], b[0], b[1], source.preview(k, solver.offsets))
            yield k, theta, ok
    finally:
        solver.reset()


def check_commanded(source: TrajectorySource, solver: EiknnSolver, leg: Leg = LEG) -> None:
    """What the cycle would command for ``source``, checked before it runs: the cycle's solver (rate-limited, at the
    control rate, with the preview the cycle gives it) finds an in-limit pose at every sample, and the HDU setpoints
    it gives stay within the HDU speed limit and the acceleration limit (with ACCEL_TOLERANCE). Raises
    TrajectoryError at the first problem."""
    T = source.period
    poses = []
    for k, pose, ok in commanded_poses(source, solver):
        if not ok:
            x, y = source.at(k)
            raise TrajectoryError(f"path {source.trajectory.name!r}: the foot position ({x:.3f}, {y:.3f}) m "
                                  f"at t = {k * T:.3f} s has no pose within the joint and HDU limits; keep the "
                                  "foot inside the leg's workspace")  # fmt: skip
        poses.append(pose)
    theta = np.array(poses)
    s = hdu_displacement(theta, leg)
    v = np.abs(np.diff(s, axis=0)) / T
    acc = np.abs(np.diff(s, 2, axis=0)) / T**2
    v_peak, a_peak = (float(v.max()) if len(v) else 0.0), (float(acc.max()) if len(acc) else 0.0)
    if v_peak > leg.limits.v_max or a_peak > ACCEL_TOLERANCE * leg.limits.a_max:
        k = int(np.argmax(v.max(axis=1))) if v_peak > leg.limits.v_max else int(np.argmax(acc.max(axis=1)))
        raise TrajectoryError(
            f"path {source.trajectory.name!r}: followed at {1 / T:g} Hz it needs HDU speeds up to {v_peak:.3f} m/s "
            f"and accelerations up to {a_peak:.3f} m/s² (first excess near t = {k * T:.3f} s), beyond the limits "
            f"{leg.limits.v_max} m/s / {leg.limits.a_max} m/s²; slow it down (stretch t)")


def loaded_source(request: dict[str, Any], config: Config, solver: EiknnSolver,
                  leg: Leg = LEG) -> TrajectorySource:  # fmt: skip
    """The validated source a load request asks for, at the control rate, with the policy network's start chosen for
    it (hil.service.path_start; raises TrajectoryError)."""
    foot = foot_path(request, leg)
    loop = bool(request.get("loop", foot.cyclic))
    source = TrajectorySource(foot, config.control.period, loop)
    source.start_choice = path_start(source, solver.net, config, leg)
    check_commanded(source, solver, leg)
    return source
