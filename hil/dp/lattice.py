"""Second-order lattice DP for minimum-energy redundancy resolution (docs/model.md §3.2, the recommended form).

Along foot nodes X_k (uniform spacing T) the DP chooses the hip angle θ1 on an N_θ grid; knee and ankle follow
from IK case 1. The lattice state carries the previous node, so both HDU limits |ṡ| ≤ v_max and |s̈| ≤ a_max
are exact finite differences. ``solve_nodes`` is the pure entry point (times and positions in, result out);
``solve`` takes any trajectory with ``resample(n_nodes)``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from hil.dp.nodes import NodeTables, hip_rate_bounds, lattice_size, node_tables
from hil.dp.recursion import backward_pass, forward_pass
from hil.energy.losses import StagePower
from hil.leg.kinematics import ik_hip
from hil.leg.params import LEG, Leg

Array = NDArray[np.float64]

K_LIM = 1.0e6  # J per violated HDU limit (paper Eq. 50's k_lim); far above any trajectory's energy


# Fraction of a_max that a DP which is followed (hil evaluate's reference, the service's planner) keeps free
# (LatticeSettings.accel_margin): its expansion between the nodes stays within the limit then (none kept,
# heldout-403-1 reached 0.57 m/s²; 10 % kept, 0.502 m/s²).
DP_ACCEL_MARGIN = 0.15
# m of stroke the reference DP keeps from the stroke ends (LatticeSettings.margin): the expansion passes within
# a·T²/8 of the nodes and the band edge bends between them, so a DP riding the edge grazed it, and clamping the
# graze back put a kink in θ1 (heldout-404-0: 1.06 m/s² on the hip HDU). 16 µm is the expansion's own reach.
DP_STROKE_MARGIN = 1e-4

MIN_N_THETA = 16  # the smallest hip grid the lattice accepts (LatticeSettings.n_theta)


@dataclass(frozen=True)
class LatticeSettings:
    """What the DP was asked to do. ``start`` None is a free start; a float fixes θ1(0) (rad) to the nearest j."""

    n_theta: int = 1024
    n_nodes: int = 125
    margin: float = 0.0  # stroke-end margin δ, m
    start: float | None = None
    cyclic: bool = False  # add j_0 = j_{N−1}
    model: Literal["P", "S"] = "P"
    W: int | None = None  # lattice velocity bound; None: sized from N_θ (§3.2)
    A: int | None = None  # lattice acceleration bound; None: sized from N_θ
    k_lim: float = K_LIM
    # Posture prior: J per rad² per s of deviation from a reference hip angle (solve_nodes' hip_reference). 0: off.
    # Guided labelling (hil.offline.dataset) uses it to pull the DP towards what a network can follow.
    reference_weight: float = 0.0
    # Fraction of a_max the lattice keeps free. The lattice checks s̈ as second differences over T (16 ms); the
    # expansion between nodes (interpolate_hip "spline") reaches up to ~1.2x that where s̈ turns within a node
    # (heldout-403-1: 0.568 m/s² between nodes whose differences are ≤ 0.5), so a reference DP keeps a margin.
    accel_margin: float = 0.0

    def __post_init__(self) -> None:
        if self.n_theta < MIN_N_THETA:
            raise ValueError(f"n_theta must be ≥ {MIN_N_THETA}, got {self.n_theta}")
        if self.n_nodes < 3:
            raise ValueError(f"n_nodes must be ≥ 3, got {self.n_nodes}")
        if not 0.0 <= self.accel_margin < 0.5:
            raise ValueError(f"accel_margin must be in [0, 0.5), got {self.accel_margin}")
        if not 0.0 <= self.margin < 0.035:
            raise ValueError(f"stroke margin must be in [0, 35) mm, got {self.margin * 1e3:g} mm")
        if self.model not in ("P", "S"):
            raise ValueError(f"model must be 'P' or 'S', got {self.model!r}")
        for name in ("W", "A"):
            value = getattr(self, name)
            if value is not None and not 1 <= value <= 127:
                raise ValueError(f"{name} must be in 1…127, got {value}")

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class LatticeResult:
    """Outcome of one DP run. When ``feasible`` is False, ``theta`` is all NaN and ``reason`` says why."""

    t: Array  # (N,) node times, s
    X: Array  # (N, 2) foot nodes, m
    theta: Array  # (N, 3) optimal joint angles at the nodes, rad
    j: NDArray[np.int64]  # (N,) hip grid indices (−1 when infeasible)
    cost: float  # DP value V_0: the node-grid energy in J (inf when infeasible)
    step_velocity: Array  # (N−1, 3) HDU velocity of each step, m/s
    node_acceleration: Array  # (N−1, 3) HDU acceleration at nodes 0…N−2 as the DP saw it (start at rest), m/s²
    feasible: bool
    reason: str
    settings: LatticeSettings
    W: int
    A: int
    seconds: float = 0.0  # wall time of the run (tables + recursion)
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def velocity_max(self) -> Array:
        """Per-HDU max |ṡ| over the steps, m/s."""
        return np.max(np.abs(self.step_velocity), axis=0)

    @property
    def acceleration_max(self) -> Array:
        """Per-HDU max |s̈| over the nodes, m/s²."""
        return np.max(np.abs(self.node_acceleration), axis=0)

    def hdu_travel(self, leg: Leg = LEG) -> Array:
        """Per-HDU total stroke travelled over the nodes, Σ|Δs|, m."""
        return np.sum(np.abs(self.step_velocity), axis=0) * self.step

    @property
    def step(self) -> float:
        return float(self.t[1] - self.t[0])

    def joint_trajectory(
        self, trajectory: Any, dt: float = 1e-3, interpolation: Literal["linear", "pchip", "spline"] = "linear",
        leg: Leg = LEG
    ) -> Any:
        """Dense ``JointTrajectory``: θ1 interpolated between the nodes, knee and ankle from IK case 1 at X(t).

        ``trajectory`` supplies ``position(t)``. "linear" is §3.2's execution rule; "pchip" (monotone cubic) gives
        a continuous θ̇1 and never overshoots the node values, so θ1 stays between its neighbouring nodes; "spline"
        keeps the DP's step rates and node accelerations (:func:`interpolate_hip`). Either
        way, feasibility between the nodes is checked, not assumed: ``feasible``/``reason`` of the result say.
        """
        if not self.feasible:
            raise ValueError(f"no joint trajectory from an infeasible DP result ({self.reason})")
        return dense_joint_trajectory(self.t, self.theta[:, 0], trajectory, f"dp-lattice-{self.settings.n_theta}",
                                      dt, interpolation, leg)


def dense_joint_trajectory(t_nodes: Array, theta1_nodes: Array, trajectory: Any, method: str, dt: float = 1e-3,
                           interpolation: str = "linear", leg: Leg = LEG) -> Any:
    """``JointTrajectory`` every ``dt`` s: θ1 interpolated between DP nodes, knee and ankle by IK case 1 at X(t)."""
    from hil.trajectory.joint import JointTrajectory, feasibility

    t = np.arange(t_nodes[0], t_nodes[-1] + 0.5 * dt, dt)
    t[-1] = min(t[-1], t_nodes[-1])
    X = np.asarray(trajectory.position(t), dtype=float)
    theta = ik_hip(X, interpolate_hip(t_nodes, theta1_nodes, t, interpolation), leg=leg)
    ok, reason = feasibility(t, theta, X, leg)
    return JointTrajectory(t=t, theta=theta, method=method, feasible=ok, reason=reason, leg=leg)


def interpolate_hip(t_nodes: Array, theta1_nodes: Array, t: Array, interpolation: str = "linear") -> Array:
    """θ1(t) between the DP nodes: piecewise linear, monotone cubic (PCHIP) without overshoot, or "spline".

    "spline" is the uniform quadratic B-spline with the node values as control points (the node before the first
    and after the last repeat them: at rest). Its θ̇1 at each mid-step is the DP step's rate and its θ̈1 over each
    node's interval is the node's second difference, so the expansion keeps the speeds and accelerations the DP
    checked; it passes within a·T²/8 of the node values. PCHIP does not: where the hip starts to move from rest
    it puts a zero slope at the node and makes up for it inside one interval, which is 3.5x the node's
    acceleration (heldout-403-2: 0.99 m/s² on the hip HDU against the DP's 0.28 m/s²)."""
    if interpolation == "linear":
        return np.interp(t, t_nodes, theta1_nodes)
    if interpolation == "pchip":
        from scipy.interpolate import PchipInterpolator

        return PchipInterpolator(t_nodes, theta1_nodes)(t)
    if interpolation == "spline":
        return _quadratic_bspline(np.asarray(t_nodes, float), np.asarray(theta1_nodes, float), np.asarray(t, float))
    raise ValueError(f"interpolation must be 'linear', 'pchip' or 'spline', got {interpolation!r}")


def _quadratic_bspline(t_nodes: Array, c: Array, t: Array) -> Array:
    T = float(t_nodes[1] - t_nodes[0])
    k = np.clip(np.rint((t - t_nodes[0]) / T).astype(np.int64), 0, len(c) - 1)
    s = (t - t_nodes[k]) / T + 0.5  # position inside node k's interval [t_k − T/2, t_k + T/2], 0…1
    padded = np.concatenate([c[:1], c, c[-1:]])
    before, here, after = padded[k], padded[k + 1], padded[k + 2]
    return 0.5 * (1.0 - s) ** 2 * before + 0.5 * (1.0 + 2.0 * s * (1.0 - s)) * here + 0.5 * s * s * after


def clamp_into_band(X: Array, theta1: Array, leg: Leg = LEG) -> Array:
    """θ1 moved to the nearest hip angle within every limit where the pose at X is outside them (between DP nodes
    the feasible band moves with the foot, and an expansion that was feasible at the nodes can graze its edge)."""
    from hil.leg.feasibility import feasibility_args, nearest_feasible_hip_kernel
    from hil.leg.kinematics import within_limits

    theta1 = np.array(theta1, dtype=float)
    X = np.asarray(X, dtype=float)
    args = feasibility_args(0.0, leg)
    for i in np.flatnonzero(~within_limits(ik_hip(X, theta1, leg=leg), leg=leg)):
        theta1[i] = nearest_feasible_hip_kernel(X[i, 0], X[i, 1], theta1[i], 32768, *args)
    return theta1


def _stage_inputs(
    tables: NodeTables, settings: LatticeSettings, leg: Leg, stage_power: StagePower | None
) -> tuple[StagePower, np.ndarray]:
    power = StagePower(settings.model, leg) if stage_power is None else stage_power
    if power.model != settings.model:
        raise ValueError(f"stage power is model {power.model} but the settings ask for model {settings.model}")
    if settings.model == "P":
        return power, np.zeros((0, 0, 0))
    try:
        from hil.leg.dynamics import cylinder_load
    except ImportError as exc:  # pragma: no cover - depends on the dynamics module being present
        raise ValueError("model S needs hil.leg.dynamics.cylinder_load (the §4.4 swing load)") from exc
    with np.errstate(invalid="ignore"):
        load = np.asarray(cylinder_load(np.nan_to_num(tables.theta), leg=leg), dtype=float)
    return power, np.ascontiguousarray(np.where(tables.feasible[..., None], load, 0.0))


def _describe_node(t: Array, X: Array, k: int) -> str:
    return f"node {k} (t={t[k]:.3f} s, X=({X[k, 0]:.3f}, {X[k, 1]:.3f}) m)"


def _infeasible(t: Array, X: Array, settings: LatticeSettings, W: int, A: int, reason: str, t0: float,
                **extra: Any) -> LatticeResult:
    n = len(t)
    nan3 = np.full((n, 3), np.nan)
    return LatticeResult(t=t, X=X, theta=nan3, j=np.full(n, -1, dtype=np.int64), cost=math.inf,
                         step_velocity=nan3[:-1], node_acceleration=nan3[:-1], feasible=False,
                         reason=f"infeasible: {reason}", settings=settings, W=W, A=A,
                         seconds=time.perf_counter() - t0, extra=extra)


def _path_kinematics(tables: NodeTables, path: NDArray[np.int64], T: float) -> tuple[Array, Array, Array]:
    k = np.arange(len(path))
    s = tables.s[k, path]
    theta = tables.theta[k, path]
    v = np.diff(s, axis=0) / T
    previous = np.concatenate([s[:1], s[:-2]])  # start at rest: the node before 0 is node 0 itself
    acc = (s[1:] - 2.0 * s[:-1] + previous) / (T * T)
    return theta, v, acc


def solve_nodes(
    t: Array,
    X: Array,
    settings: LatticeSettings = LatticeSettings(),
    leg: Leg = LEG,
    stage_power: StagePower | None = None,
    hip_reference: Array | None = None,
    keep_policy: bool = False,
) -> LatticeResult:
    """Run the lattice DP on foot nodes X (N, 2) at uniformly spaced times t (N,).

    ``hip_reference`` (N,) rad with ``settings.reference_weight`` > 0 adds w·T·(θ1 − ref_k)² at every node: the
    minimum of energy plus a posture prior (the reported ``cost`` includes it). ``keep_policy`` puts the optimal
    control a*(k, j, w) of every lattice state (``policy``, (N−1, N_θ, 2W+1) int8), the ``feasible`` table and the
    hip ``grid`` into ``extra``: the DP's answer from any state, not only along its optimum (hil.dp.policy)."""
    started = time.perf_counter()
    t = np.asarray(t, dtype=float)
    X = np.asarray(X, dtype=float)
    if t.ndim != 1 or len(t) < 3 or X.shape != (len(t), 2):
        raise ValueError(f"need node times (N,) and foot nodes (N, 2) with N ≥ 3, got {t.shape} and {X.shape}")
    steps = np.diff(t)
    T = float(steps.mean())
    if not T > 0.0 or np.max(np.abs(steps - T)) > 1e-9 * max(1.0, T):
        raise ValueError("the lattice DP needs uniformly spaced, increasing node times")
    W_auto, A_auto = lattice_size(settings.n_theta, T, leg)
    a_max = leg.limits.a_max * (1.0 - settings.accel_margin)
    W = settings.W if settings.W is not None else W_auto
    A = settings.A if settings.A is not None else A_auto
    tables = node_tables(X, settings.n_theta, settings.margin, leg)
    empty = np.flatnonzero(~tables.feasible.any(axis=1))
    if len(empty):
        k = int(empty[0])
        return _infeasible(t, X, settings, W, A, f"{_describe_node(t, X, k)} has no feasible hip angle "
                           f"(stroke margin {settings.margin * 1e3:g} mm; {len(empty)} such nodes)", started)
    power, load = _stage_inputs(tables, settings, leg, stage_power)
    table, v_lo, dv = power.kernel_args()
    delta = float(tables.theta1[1] - tables.theta1[0])
    node_cost = np.zeros((0, 0))
    if settings.reference_weight > 0.0 and hip_reference is not None:
        ref = np.asarray(hip_reference, dtype=float)
        if ref.shape != (len(t),) or not np.all(np.isfinite(ref)):
            raise ValueError(f"hip_reference must be (N,) = ({len(t)},) finite angles, got shape {ref.shape}")
        node_cost = np.ascontiguousarray(settings.reference_weight * T * (tables.theta1[None, :] - ref[:, None]) ** 2)

    def run(terminal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        V0, policy = backward_pass(tables.s, tables.feasible, terminal, T, W, A, table, v_lo, dv, load,
                                   settings.k_lim, leg.limits.v_max, a_max, node_cost)
        if node_cost.shape[0]:
            V0 = V0 + node_cost[0][:, None]
        return V0, policy

    fixed_j: int | None = None
    if settings.start is not None:
        fixed_j = round((settings.start - tables.theta1[0]) / delta)
        if not 0 <= fixed_j < settings.n_theta or not tables.feasible[0, fixed_j]:
            band = tables.theta1[tables.feasible[0]]
            return _infeasible(t, X, settings, W, A, f"the fixed start θ1(0)={math.degrees(settings.start):.2f}° "
                               f"is outside the feasible hip range [{math.degrees(band[0]):.2f}°, "
                               f"{math.degrees(band[-1]):.2f}°] at {_describe_node(t, X, 0)}", started)

    n_theta = settings.n_theta
    if not settings.cyclic:
        V0, policy = run(np.zeros(n_theta))
        values = V0[:, W]
        j0 = fixed_j if fixed_j is not None else int(np.argmin(values))
        best = float(values[j0])
    else:
        j0, best, policy = _cyclic_search(run, tables, fixed_j, W)
    if not math.isfinite(best):
        what = "the fixed start" if fixed_j is not None else "any start"
        loop = " with j_0 = j_{N−1}" if settings.cyclic else ""
        return _infeasible(t, X, settings, W, A, f"no lattice path from {what}{loop} stays on feasible hip angles "
                           f"(N_θ={n_theta}, W={W}, A={A}): the feasible band moves too fast or closes", started)
    path = forward_pass(policy, j0, W)
    theta, v, acc = _path_kinematics(tables, path, T)
    if best >= settings.k_lim:
        n_acc = int((np.abs(acc) > a_max).sum())
        n_vel = int((np.abs(v) > leg.limits.v_max).sum())
        unit = delta / (T * T) * leg.limits.a_max / hip_rate_bounds(leg)[1]
        return _infeasible(t, X, settings, W, A, f"HDU velocity/acceleration limits cannot be met with "
                           f"N_θ={n_theta}: the best path violates {n_acc} acceleration and {n_vel} velocity limits "
                           f"(one lattice acceleration unit moves the hip HDU by at least {unit:.2f} m/s²)", started)
    extra = {"policy": policy, "feasible": tables.feasible, "grid": tables.theta1} if keep_policy else {}
    return LatticeResult(t=t, X=X, theta=theta, j=path, cost=best, step_velocity=v, node_acceleration=acc,
                         feasible=True, reason="", settings=settings, W=W, A=A,
                         seconds=time.perf_counter() - started, extra=extra)


def _cyclic_search(run: Any, tables: NodeTables, fixed_j: int | None, W: int) -> tuple[int, float, np.ndarray]:
    """j_0 = j_{N−1}: one DP per candidate j_0 with the terminal set {j_0}.

    A fixed start needs one run. A free start scans 12 candidates over the hip angles feasible at both ends,
    then halves the spacing around the best (each probe is one full DP run, so this is an option, not a default).
    """
    n_theta = tables.theta1.size

    def probe(j0: int) -> tuple[float, np.ndarray]:
        terminal = np.full(n_theta, np.inf)
        terminal[j0] = 0.0
        V0, policy = run(terminal)
        return float(V0[j0, W]), policy

    if fixed_j is not None:
        value, policy = probe(fixed_j)
        return fixed_j, value, policy
    both = np.flatnonzero(tables.feasible[0] & tables.feasible[-1])
    if len(both) == 0:
        return 0, math.inf, np.zeros((tables.s.shape[0] - 1, n_theta, 2 * W + 1), dtype=np.int8)
    candidates = np.unique(np.linspace(both[0], both[-1], min(12, len(both))).round().astype(int))
    results = {int(j): probe(int(j)) for j in candidates}
    spacing = int(np.max(np.diff(candidates))) if len(candidates) > 1 else 0
    while spacing > 1:
        spacing //= 2
        centre = min(results, key=lambda j: results[j][0])
        for j in (centre - spacing, centre + spacing):
            if both[0] <= j <= both[-1] and j not in results:
                results[j] = probe(j)
    j0 = min(results, key=lambda j: results[j][0])
    return j0, results[j0][0], results[j0][1]


def solve(trajectory: Any, settings: LatticeSettings = LatticeSettings(), leg: Leg = LEG,
          stage_power: StagePower | None = None) -> LatticeResult:
    """Run the DP on a foot trajectory: its ``resample(settings.n_nodes)`` gives the nodes (``t``, ``X``)."""
    nodes = trajectory.resample(settings.n_nodes)
    return solve_nodes(nodes.t, nodes.X, settings, leg, stage_power)
