"""A path sent with ``load``: built and validated off the cycle, before it may replace anything.

Validated like a file and then some: the CSV checks (header, numbers, time increasing, workspace), then what the
cycle would command, after timing: the cycle's solver, at the control rate, finds a pose within the limits at every
sample (what ``hil run`` checks at start) and the HDU setpoints stay within the speed and acceleration limits. The
solver used here is a separate one: the cycle's keeps its own state.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.cycle.trajectory_source import TrajectorySource, build_trajectory
from hil.eiknn import EiknnSolver
from hil.leg.params import LEG, Leg
from hil.service.config import Config, ConfigError, parse_config
from hil.service.control.schemas import KINDS
from hil.service.path_start import plan_path
from hil.trajectory import FootTrajectory, TrajectoryError
from hil.trajectory.csvfile import parse_trajectory_csv
from hil.trajectory.joint import ACCEL_TOLERANCE, setpoint_rates

Array = NDArray[np.float64]
log = logging.getLogger("hil.service")


def foot_path(request: dict[str, Any], leg: Leg = LEG) -> FootTrajectory:
    """The foot trajectory a load request describes (raises TrajectoryError with what is wrong)."""
    has_csv, kind = "csv" in request, request.get("kind")
    if has_csv == (kind is not None):
        raise TrajectoryError(f"load: give either csv (the file's content) or kind ({', '.join(KINDS)})")
    if has_csv:
        name = request.get("name") or "loaded"
        return parse_trajectory_csv(request["csv"], name, where=f"{name}.csv", leg=leg)
    params = dict(request.get("params") or {})
    try:  # the kind's parameters are checked as the [trajectory] section of a configuration
        settings = parse_config({"trajectory": {"kind": kind, **params}}).trajectory
    except ConfigError as exc:
        raise TrajectoryError(f"load --kind {kind}: {exc}") from None
    try:
        return build_trajectory(settings, leg)
    except ValueError as exc:
        raise TrajectoryError(f"load --kind {kind}: {exc}") from None


def commanded_poses(source: TrajectorySource, solver: EiknnSolver) -> Iterator[tuple[int, Array, bool]]:
    """The poses the cycle's solver gives along ``source``, step by step as the cycle takes them: the start pose
    (step 0, X_0 to X_0), then X_{k−1} → X_k with the path ahead of X_k (a policy network's preview) and the trim at
    sample k, and for a looping path its wrap-around. Yields (k, θ, within limits); the solver is reset before and
    after."""
    X = source.samples
    n = len(X) if not source.loop else len(X) + 1
    solver.reset(source.start_theta1)
    try:
        theta, ok, _ = solver.step(X[0, 0], X[0, 1], X[0, 0], X[0, 1], source.preview(0, solver.offsets),
                                   source.trim(0))  # fmt: skip
        yield 0, theta, ok
        for k in range(1, n):
            a, b = X[(k - 1) % len(X)], X[k % len(X)]
            theta, ok, _ = solver.step(a[0], a[1], b[0], b[1], source.preview(k, solver.offsets), source.trim(k))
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
    v, acc = setpoint_rates(theta, T, leg)
    v_peak, a_peak = (float(v.max()) if len(v) else 0.0), (float(acc.max()) if len(acc) else 0.0)
    if v_peak > leg.limits.v_max or a_peak > ACCEL_TOLERANCE * leg.limits.a_max:
        k = int(np.argmax(v.max(axis=1))) if v_peak > leg.limits.v_max else int(np.argmax(acc.max(axis=1)))
        raise TrajectoryError(
            f"path {source.trajectory.name!r}: followed at {1 / T:g} Hz it needs HDU speeds up to {v_peak:.3f} m/s "
            f"and accelerations up to {a_peak:.3f} m/s² (first excess near t = {k * T:.3f} s), beyond the limits "
            f"{leg.limits.v_max} m/s / {leg.limits.a_max} m/s²; slow it down (stretch t)")


def check_planned(source: TrajectorySource, solver: EiknnSolver, leg: Leg = LEG) -> None:
    """:func:`check_commanded`, and where the path fails it only with its trim, the path without the trim (logged):
    the trim search keeps the limits at the control period already, on its own samples of the preview, so this is
    the last word, not the usual way."""
    try:
        check_commanded(source, solver, leg)
    except TrajectoryError as exc:
        if source.accel_trim is None:
            raise
        source.set_trim(None)
        check_commanded(source, solver, leg)  # the path's own error, if it fails without the trim too
        log.warning("trim of %r dropped (the network alone drives it): %s", source.trajectory.name, exc)


def loaded_source(request: dict[str, Any], config: Config, solver: EiknnSolver,
                  leg: Leg = LEG) -> TrajectorySource:  # fmt: skip
    """The validated source a load request asks for, at the control rate, with the policy network's start and trim
    chosen for it (hil.service.path_start; raises TrajectoryError)."""
    foot = foot_path(request, leg)
    loop = bool(request.get("loop", foot.cyclic))
    source = TrajectorySource(foot, config.control.period, loop)
    plan_path(source, solver.net, config, leg)
    check_planned(source, solver, leg)
    return source
