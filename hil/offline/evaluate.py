"""Offline comparison of the IK methods on one foot trajectory: run each method, score it (pure; no I/O).

Every method is scored on the trajectory's own time samples (the 1 ms grid of the built-in trajectories):
- ``eiknn_exact``: the shipped network picks θ1, IK case 1 completes θ2, θ3 (foot exact; θ1 clamped into the band,
  HDU speeds projected). The shipped default is the policy network (hil.eiknn.policy): at sample k it sees its own
  previous θ1 and rate, X_k, the foot velocity and the path ahead at its preview offsets (held at the path's end).
  It starts where its own rollouts along the path spend the least (:mod:`hil.eiknn.start_search`, as the service
  does for a known path; ``EvaluateSettings.start = "network"``: its start network's guess); the extras give both.
  From that start its hip acceleration is trimmed segment by segment as its rollouts find cheapest
  (:mod:`hil.eiknn.trim_search`, as the service's shipped configuration does; ``trim = "none"``: the network alone).
- ``eiknn``: the same network without clamp or projection, from its start network's guess; for a 4-input network
  its pure-network IK.
- ``paper_eiknn`` / ``paper_eiknn_exact``: the paper's 4-input network (hil/models/eiknn_paper.npz) in the two
  modes. Online semantics: at sample k it sees (X_{k−1}, X_k) of the desired trajectory, with X_{−1} = X_0; in
  pure-network mode nothing closes the loop on the foot error.
- ``dp``: the lattice DP (docs/model.md §3.2) on nodes spaced :data:`DP_NODE_SPACING`, θ1 expanded between nodes by
  the quadratic B-spline of the node values (the DP's step rates and node accelerations; linear interpolation puts
  a 1/dt acceleration spike at every node, PCHIP up to 3.5x the node's acceleration), then kept inside the band.
- ``dp_planner``: what the service runs with ``control.planner = "dp"`` (:mod:`hil.dp.planner`): that DP's θ1
  followed through exact closure (HDU speed projection, band clamp, IK case 1), as the network's output is.
- ``geometric``, ``dls`` (open loop), ``dls_clik`` (K = 10 s⁻¹), ``gradient_projection`` (null-space GPM, the
  true method of that name; docs/model.md §2.5 (d)). The rate laws integrate RK4 at 1 ms and are read at the samples.
  They start from the geometric pose when it is within limits, else from the band-midpoint pose (random paths
  often start where the geometric pose is out of limits; ``start`` in the score says which).
- ``least_power`` (this project's, not the paper's; :mod:`hil.baselines.least_power`): at every sample the hip rate
  of least model-P power at that instant, its change limited to the DP's largest control, through exact closure,
  from the same start: how much of the DP's saving needs no foresight.

Scores (docs/model.md §5.6, paper Table 7): ``feasible`` (a finite solution at every sample), ``within_limits`` (every
sample inside the HDU strokes), HDU velocity and acceleration limits separately (peaks from central differences on
the samples), peak foot error per axis as % of the trajectory's travel on that axis, energy model P (total, per HDU,
per kind) and model S, hip amplitude and HDU travel.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.baselines.dls import CLIK_GAIN, dls
from hil.baselines.geometric import geometric, geometric_ik
from hil.baselines.gradient import null_space_projection
from hil.baselines.least_power import least_power
from hil.dp.lattice import (
    DP_ACCEL_MARGIN,
    DP_STROKE_MARGIN,
    LatticeSettings,
    clamp_into_band,
    interpolate_hip,
    solve_nodes,
)
from hil.dp.planner import PlanError, follow_plan
from hil.eiknn import Eiknn, EiknnSolver, PolicyNet, load_paper_model
from hil.eiknn.policy import path_preview
from hil.eiknn.start_search import STARTS, search_start
from hil.eiknn.trim_search import TRIMS, AccelTrim, search_trim
from hil.energy.losses import LOSS_KINDS, trajectory_energy
from hil.leg import kinematics
from hil.leg.params import DEG, LEG, Leg
from hil.trajectory.foot import FootTrajectory
from hil.trajectory.joint import JOINT_NAMES, JointTrajectory, limit_violation
from hil.trajectory.reference import hip_band_midpoint

Array = NDArray[np.float64]

METHODS: tuple[str, ...] = ("eiknn", "eiknn_exact", "paper_eiknn", "paper_eiknn_exact", "dp", "dp_planner",
                             "geometric", "dls", "dls_clik", "gradient_projection", "least_power")
DP_NODE_SPACING = 2.0 / 124  # s: docs/model.md §3.2's T = 16.1 ms (N = 125 nodes on a 2 s line)
RATE_DT = 1e-3  # s, RK4 step of the rate laws (docs/model.md §2.5)
LIMIT_TOL = 1e-9  # relative slack on the rate limits (float noise at a limit is not a violation)


@dataclass(frozen=True)
class EvaluateSettings:
    n_theta: int = 1024  # DP hip grid
    node_spacing: float = DP_NODE_SPACING  # DP node spacing, s (N = max(125, duration/spacing + 1))
    methods: tuple[str, ...] = METHODS
    # the policy network's start in exact mode: "searched" from its own rollouts along the path, as the service does
    # for a known path (hil.eiknn.start_search), or "network": its start network's guess
    start: str = "searched"
    # and its acceleration trim: "searched" along the path from that start (hil.eiknn.trim_search), or "none"
    trim: str = "searched"

    def __post_init__(self) -> None:
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown:
            raise ValueError(f"unknown methods {unknown}; known: {', '.join(METHODS)}")
        if self.start not in STARTS:
            raise ValueError(f"start {self.start!r}: expected one of {', '.join(STARTS)}")
        if self.trim not in TRIMS:
            raise ValueError(f"trim {self.trim!r}: expected one of {', '.join(TRIMS)}")


@dataclass(frozen=True)
class MethodScore:
    """One method on one trajectory. Energies are None when the method has no finite solution everywhere."""

    method: str
    feasible: bool
    within_limits: bool
    velocity_within: bool
    acceleration_within: bool
    peak_velocity: list[float]  # m/s per HDU
    peak_acceleration: list[float]  # m/s² per HDU
    peak_error_m: dict[str, float]  # max |FK − X_d| per axis and as a norm
    peak_error_pct: dict[str, float | None]  # per axis, % of the travel on that axis (None: no travel there)
    energy_J: dict[str, float | None]  # model_P, model_S totals
    energy_P_hdu_J: list[float] | None
    energy_P_kind_J: dict[str, float] | None
    energy_S_hdu_J: list[float] | None
    hip_amplitude_deg: float | None
    hdu_travel_mm: list[float] | None
    reason: str
    extra: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k != "method"}


@dataclass(frozen=True, eq=False)
class MethodRun:
    """The joint trajectory a method produced on the samples, its score, and its cumulative model-P energy (N,)."""

    joint: JointTrajectory
    score: MethodScore
    cumulative_energy_P: Array | None


@dataclass(frozen=True, eq=False)
class Evaluation:
    foot: FootTrajectory
    runs: dict[str, MethodRun]

    @property
    def travel(self) -> dict[str, float]:
        return {"x": float(self.foot.travel[0]), "y": float(self.foot.travel[1])}

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.foot.name,
            "source": self.foot.source,
            "duration_s": self.foot.duration,
            "samples": len(self.foot),
            "travel_m": self.travel,
            "methods": {m: run.score.as_dict() for m, run in self.runs.items()},
            "comparison": comparison(self),
        }


# ---- the methods ----------------------------------------------------------------------------------------------
def _previous(X: Array) -> Array:
    return np.concatenate([X[:1], X[:-1]])


def _eiknn(foot: FootTrajectory, net: Eiknn | PolicyNet, mode: str, leg: Leg, start: str | float = "searched",
           trim: str | AccelTrim | None = "searched") -> tuple[Array, str, dict[str, Any]]:  # fmt: skip
    """``start``: a policy network's θ1_0 in exact mode: "searched" (hil.eiknn.start_search, on this path),
    "network" (the start network's), or a hip angle (rad) chosen elsewhere (the service's, for its path);
    ``trim``: its acceleration trim in exact mode: "searched" (hil.eiknn.trim_search, on this path from that start),
    "none" or None (none), or one chosen elsewhere (the service's)."""
    period = float(np.median(np.diff(foot.t)))  # the samples are the control cycles the solver sees
    solver = EiknnSolver(net, mode=mode, leg=leg, period=period)  # type: ignore[arg-type]
    preview, start_theta1, extra, accel_trim = None, None, {}, None
    if isinstance(net, PolicyNet):
        check_preview(net, foot)
        preview = path_preview(foot, foot.t, net.offsets)
        if mode == "exact" and start == "searched":
            choice = search_start(net, foot, leg)
            start_theta1 = None if choice is None else choice.theta1
            extra = {} if choice is None else choice.as_dict()
        elif mode == "exact" and not isinstance(start, str):
            start_theta1 = float(start)
        if mode == "exact" and trim == "searched":
            accel_trim = search_trim(net, foot, start_theta1, leg, cycle_t=foot.t)
        elif mode == "exact" and isinstance(trim, AccelTrim):
            accel_trim = trim
        if accel_trim is not None:
            extra.update(accel_trim.as_dict())
    solution = solver.solve(_previous(foot.X), foot.X, preview, start_theta1=start_theta1,
                            trim=None if accel_trim is None else accel_trim.at(foot.t))  # fmt: skip
    if mode == "exact":
        extra["clamped_samples"] = int(solution.clamped.sum())
    theta = solution.theta
    if mode == "exact" and not solution.within_limits.all():
        k = int(np.argmin(solution.within_limits))
        theta = theta.copy()
        theta[~solution.within_limits] = np.nan
        return theta, f"no feasible hip angle from t = {foot.t[k]:.3f} s", extra
    return theta, "", extra


def check_preview(net: Eiknn | PolicyNet, foot: FootTrajectory) -> None:
    """A policy network's preview must fit in the path (ValueError saying so)."""
    if isinstance(net, PolicyNet) and net.preview_horizon > foot.duration:
        raise ValueError(f"the model previews {net.preview_horizon:g} s of path, but trajectory {foot.name!r} lasts "
                         f"{foot.duration:g} s; use a longer path or a model with a shorter preview")


def _dp(foot: FootTrajectory, settings: EvaluateSettings, leg: Leg) -> tuple[Array, str, dict[str, Any]]:
    n_nodes = max(125, math.ceil(foot.duration / settings.node_spacing - 1e-9) + 1)
    nodes = foot.resample(n_nodes)
    result = solve_nodes(nodes.t, nodes.X, LatticeSettings(n_theta=settings.n_theta, n_nodes=n_nodes,
                                                                margin=DP_STROKE_MARGIN,
                                                                accel_margin=DP_ACCEL_MARGIN), leg)
    extra: dict[str, Any] = {"n_theta": settings.n_theta, "n_nodes": n_nodes, "W": result.W, "A": result.A,
                             "node_cost_J": result.cost if result.feasible else None, "seconds": result.seconds}
    if not result.feasible:
        return np.full((len(foot), 3), np.nan), result.reason, extra
    theta1 = clamp_into_band(foot.X, interpolate_hip(result.t, result.theta[:, 0], foot.t, "spline"), leg)
    return kinematics.ik_hip(foot.X, theta1, leg=leg), "", extra


def baseline_start(foot: FootTrajectory, leg: Leg = LEG) -> tuple[Array, str]:
    """The rate laws' common start: the geometric pose if it is within limits, else the band-midpoint pose."""
    theta0 = geometric_ik(foot.X[0], leg)
    if kinematics.within_limits(theta0, leg=leg):
        return theta0, "geometric"
    mid = hip_band_midpoint(foot.X[0], leg=leg)
    return kinematics.ik_hip(foot.X[0], mid, leg=leg), "band-midpoint"


def _on_samples(joint: JointTrajectory, t: Array) -> Array:
    """θ of a rate law (on its own RK4 grid) at the trajectory's samples, linearly interpolated per joint."""
    if joint.t.shape == t.shape and np.allclose(joint.t, t, rtol=0.0, atol=1e-12):
        return joint.theta
    return np.stack([np.interp(t, joint.t, joint.theta[:, i]) for i in range(3)], axis=-1)


def _rate_law(
    law: Callable[..., JointTrajectory], foot: FootTrajectory, leg: Leg, **kwargs: Any
) -> tuple[Array, str, dict[str, Any]]:
    theta0, start = baseline_start(foot, leg)
    joint = law(foot, theta0=theta0, dt=RATE_DT, leg=leg, **kwargs)
    return _on_samples(joint, foot.t), "", {"start": start}


def run_method(
    method: str, foot: FootTrajectory, net: Eiknn | PolicyNet | None, settings: EvaluateSettings = EvaluateSettings(),
    leg: Leg = LEG, paper: Eiknn | None = None, start: str | float | None = None,
    trim: str | AccelTrim | None = None,
) -> tuple[Array, str, dict[str, Any]]:  # fmt: skip
    """θ (N, 3) on ``foot.t`` (NaN where the method has no solution), a reason when it has none, and extras.

    ``eiknn``/``eiknn_exact`` run ``net`` (the shipped default: the policy network; its "pure network" mode is its
    hip angle with IK case 1 and neither band clamp nor speed projection, from its start network's guess),
    ``paper_eiknn``/``paper_eiknn_exact`` the paper's 4-input network ``paper`` (None: the shipped one). ``start``:
    the policy network's start in exact mode, ``trim`` its trim (see _eiknn; None: ``settings.start``,
    ``settings.trim``)."""
    if method.startswith("paper_"):
        net = load_paper_model(leg=leg, any_leg=True) if paper is None else paper
        method = method.removeprefix("paper_")
    if method in ("eiknn", "eiknn_exact"):
        if net is None:
            raise ValueError(f"method {method} needs a trained network")
        return _eiknn(foot, net, "network" if method == "eiknn" else "exact", leg,
                      settings.start if start is None else start, settings.trim if trim is None else trim)  # fmt: skip
    if method == "dp":
        return _dp(foot, settings, leg)
    if method == "dp_planner":  # the service's planner (control.planner = "dp"): the DP's θ1 through exact closure
        try:
            theta, plan, solution = follow_plan(foot, settings.n_theta, settings.node_spacing, leg)
        except PlanError as exc:
            return np.full((len(foot), 3), np.nan), str(exc), {}
        return theta, "", {"plan_s": plan.seconds, "plan_s_per_s": plan.seconds_per_second,
                           "clamped_samples": int(solution.clamped.sum())}  # fmt: skip
    if method == "geometric":
        return geometric(foot, leg).theta, "", {}
    if method == "dls":
        return _rate_law(dls, foot, leg, gain=0.0)
    if method == "dls_clik":
        return _rate_law(dls, foot, leg, gain=CLIK_GAIN)
    if method == "gradient_projection":
        return _rate_law(null_space_projection, foot, leg)
    if method == "least_power":
        theta0, start = baseline_start(foot, leg)
        theta = least_power(foot, theta0, leg=leg)
        lost = np.flatnonzero(~np.isfinite(theta[:, 0]))
        reason = f"no feasible hip angle within a step at t = {foot.t[lost[0]]:.3f} s" if len(lost) else ""
        return theta, reason, {"start": start}
    raise ValueError(f"unknown method {method!r}; known: {', '.join(METHODS)}")


# ---- scoring --------------------------------------------------------------------------------------------------
def _pct(error: float, travel: float) -> float | None:
    return None if travel <= 1e-9 else 100.0 * error / travel


def score(
    method: str, foot: FootTrajectory, theta: Array, reason: str = "", extra: dict[str, Any] | None = None,
    leg: Leg = LEG,
) -> MethodRun:  # fmt: skip
    """Score θ (N, 3) on ``foot.t`` (see the module docstring)."""
    t = foot.t
    finite = bool(np.all(np.isfinite(theta)))
    feasible = finite and not reason
    stroke_reason = limit_violation(t, theta, foot.X, leg)
    within = finite and stroke_reason == ""
    joint = JointTrajectory(t=t, theta=theta, method=method, feasible=feasible and within,
                            reason=reason or stroke_reason, leg=leg)  # fmt: skip
    nan3 = [math.nan] * 3
    if not finite:
        return MethodRun(joint, MethodScore(
            method=method, feasible=False, within_limits=False, velocity_within=False, acceleration_within=False,
            peak_velocity=nan3, peak_acceleration=nan3,
            peak_error_m={"x": math.nan, "y": math.nan, "norm": math.nan},
            peak_error_pct={"x": None, "y": None}, energy_J={"model_P": None, "model_S": None},
            energy_P_hdu_J=None, energy_P_kind_J=None, energy_S_hdu_J=None, hip_amplitude_deg=None,
            hdu_travel_mm=None, reason=reason or stroke_reason, extra=dict(extra or {}),
        ), None)  # fmt: skip
    v_peak, a_peak = joint.peak_hdu_rates()
    err = kinematics.foot_position(theta, leg) - foot.X
    peak = np.max(np.abs(err), axis=0)
    travel = foot.travel
    energy = trajectory_energy(t, theta, leg)
    power = energy.power_P.total.sum(axis=1)
    cumulative = np.concatenate([[0.0], np.cumsum(0.5 * (power[1:] + power[:-1]) * np.diff(t))])
    velocity_ok = bool(np.all(v_peak <= leg.limits.v_max * (1 + LIMIT_TOL)))
    acceleration_ok = bool(np.all(a_peak <= leg.limits.a_max * (1 + LIMIT_TOL)))
    notes = [r for r in (reason, stroke_reason) if r]
    if not velocity_ok:
        notes.append(f"HDU velocity {np.max(v_peak):.3f} m/s > {leg.limits.v_max} m/s "
                     f"({JOINT_NAMES[int(np.argmax(v_peak / leg.limits.v_max))]})")  # fmt: skip
    if not acceleration_ok:
        notes.append(f"HDU acceleration {np.max(a_peak):.3f} m/s² > {leg.limits.a_max} m/s² "
                     f"({JOINT_NAMES[int(np.argmax(a_peak))]})")  # fmt: skip
    return MethodRun(joint, MethodScore(
        method=method, feasible=feasible, within_limits=within, velocity_within=velocity_ok,
        acceleration_within=acceleration_ok, peak_velocity=v_peak.tolist(), peak_acceleration=a_peak.tolist(),
        peak_error_m={"x": float(peak[0]), "y": float(peak[1]),
                      "norm": float(np.max(np.linalg.norm(err, axis=1)))},
        peak_error_pct={"x": _pct(float(peak[0]), float(travel[0])), "y": _pct(float(peak[1]), float(travel[1]))},
        energy_J={"model_P": energy.E_P, "model_S": energy.E_S},
        energy_P_hdu_J=energy.energy_P_hdu.tolist(),
        energy_P_kind_J={k: float(energy.energy_P[k].sum()) for k in LOSS_KINDS},
        energy_S_hdu_J=energy.energy_S.tolist(),
        hip_amplitude_deg=float(np.ptp(theta[:, 0]) / DEG),
        hdu_travel_mm=(joint.hdu_travel * 1e3).tolist(),
        reason="; ".join(notes), extra=dict(extra or {}),
    ), cumulative)  # fmt: skip


def evaluate(
    foot: FootTrajectory, net: Eiknn | PolicyNet | None, settings: EvaluateSettings = EvaluateSettings(),
    leg: Leg = LEG, paper: Eiknn | None = None,
) -> Evaluation:
    """Run and score every method of ``settings.methods`` on ``foot`` (``paper``: the paper's network)."""
    runs = {}
    for method in settings.methods:
        theta, reason, extra = run_method(method, foot, net, settings, leg, paper)
        runs[method] = score(method, foot, theta, reason, extra, leg)
    return Evaluation(foot, runs)


def _saving(a: float | None, b: float | None) -> float | None:
    """(a − b)/b in %, None when either is missing."""
    if a is None or b is None or b == 0.0:
        return None
    return 100.0 * (a - b) / b


def comparison(evaluation: Evaluation) -> dict[str, float | None]:
    """Model-P energy of EIKNN (exact closure) and the DP relative to the other methods, % (negative = saves).

    A baseline outside its limits is not a fair reference, so its comparison is None.
    """
    def energy(m: str, require_limits: bool = True) -> float | None:
        run = evaluation.runs.get(m)
        if run is None or (require_limits and not run.score.within_limits):
            return None
        return run.score.energy_J["model_P"]

    out: dict[str, float | None] = {}
    for a in ("eiknn_exact", "paper_eiknn_exact", "dp", "dp_planner"):
        for b in ("dp", "geometric", "dls", "dls_clik", "gradient_projection", "least_power"):
            if a != b and a in evaluation.runs and b in evaluation.runs:
                out[f"{a}_vs_{b}_pct"] = _saving(energy(a, False), energy(b))
    return out
