"""The paper's Algorithm 1 made consistent (docs/model.md §3.4), kept to reproduce the paper, not for labels.

State x_k = [θ1, θ̇1] on an N_θ × N_ω grid (256 × 41 over ±1.2 rad/s); control u = θ̈1 from {−3, −1, 1, 3} rad/s²;
transition θ1⁺ = θ1 + Tθ̇1 + T²u/2, θ̇1⁺ = θ̇1 + Tu (Eq. 45/46 with the missing T restored); stage cost
T·Σ_i P_i(ṡ_i) with θ̇2, θ̇3 from Eq. 47 and the HDU accelerations from Eq. 48; penalty k_lim per violated HDU limit
(an infeasible pose counts as one); V_{k+1} interpolated bilinearly at the off-grid successor. The forward pass runs
in the continuous state, choosing u by the same one-step look-ahead. Plain numpy, vectorised over the grid.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.dp.lattice import K_LIM, dense_joint_trajectory
from hil.dp.nodes import hip_grid
from hil.energy.losses import StagePower
from hil.leg.drive import moment_arm, moment_arm_derivative
from hil.leg.kinematics import ik_hip, jacobian, jacobian_dot_qdot, within_limits
from hil.leg.params import LEG, Leg

Array = NDArray[np.float64]


@dataclass(frozen=True)
class PaperSettings:
    n_theta: int = 256
    n_omega: int = 41
    omega_max: float = 1.2  # rad/s
    controls: tuple[float, ...] = (-3.0, -1.0, 1.0, 3.0)  # rad/s², the paper's N_u = 4 (no zero)
    n_nodes: int = 125
    k_lim: float = K_LIM


@dataclass(frozen=True)
class PaperResult:
    t: Array
    X: Array
    theta: Array  # (N, 3), NaN when infeasible
    theta1_dot: Array  # (N,)
    cost: float  # energy of the forward path on the nodes, J (inf when infeasible)
    feasible: bool
    reason: str
    settings: PaperSettings
    seconds: float

    def joint_trajectory(self, trajectory: Any, dt: float = 1e-3, interpolation: str = "linear",
                         leg: Leg = LEG) -> Any:
        if not self.feasible:
            raise ValueError(f"no joint trajectory from an infeasible DP result ({self.reason})")
        return dense_joint_trajectory(self.t, self.theta[:, 0], trajectory, "dp-paper", dt, interpolation, leg)


class _Stage:
    """Stage cost at node k for arbitrary (θ1, θ̇1) and all controls: (cost (n, n_u), pose (n, 3))."""

    def __init__(self, X: Array, X_dot: Array, X_ddot: Array, T: float, power: StagePower,
                 settings: PaperSettings, leg: Leg) -> None:
        self.X, self.X_dot, self.X_ddot, self.T = X, X_dot, X_ddot, T
        self.power, self.settings, self.leg = power, settings, leg
        self.u = np.asarray(settings.controls, dtype=float)

    def __call__(self, k: int, theta1: Array, omega: Array) -> tuple[Array, Array]:
        leg, u = self.leg, self.u
        theta = ik_hip(self.X[k], theta1, leg=leg)
        ok = within_limits(theta, 0.0, leg) & (theta[:, 2] > 1e-3)  # θ3 ≈ 0 makes Eq. 47 singular (§6 #21)
        pose = np.where(ok[:, None], theta, np.array([-0.5, -1.5, 0.7]))  # any regular pose; penalised below
        J = jacobian(pose, leg)
        J1, J23 = J[:, :, 0], J[:, :, 1:]
        inv = np.linalg.inv(J23)
        rate23 = np.einsum("nij,nj->ni", inv, self.X_dot[k] - J1 * omega[:, None])
        rate = np.concatenate([omega[:, None], rate23], axis=1)
        Js, Hs = moment_arm(pose, leg), moment_arm_derivative(pose, leg)
        v = Js * rate
        energy = self.T * self.power(v).sum(axis=1)
        lim = leg.limits
        fixed = (np.abs(v) > lim.v_max).sum(axis=1) + (~ok)
        bias = self.X_ddot[k] - jacobian_dot_qdot(pose, rate, leg)  # (n, 2)
        acc23 = np.einsum("nij,nuj->nui", inv, bias[:, None, :] - J1[:, None, :] * u[None, :, None])
        acc = np.concatenate([np.broadcast_to(u[None, :, None], (acc23.shape[0], len(u), 1)), acc23], axis=2)
        s_ddot = Js[:, None, :] * acc + (Hs * rate * rate)[:, None, :]
        violated = fixed[:, None] + (np.abs(s_ddot) > lim.a_max).sum(axis=2)
        return energy[:, None] + self.settings.k_lim * violated, theta


def _bilinear(V: Array, usable: NDArray[np.bool_], theta1: Array, omega: Array, grid: Array, omegas: Array) -> Array:
    """V interpolated at (θ1, θ̇1) from the corners whose hip angle is feasible (weights renormalised); inf outside
    the grid or with no usable corner. Excluding infeasible corners lets the path ride a stroke end, as the
    lattice does, instead of being repelled by the penalty one cell away."""
    x = (theta1 - grid[0]) / (grid[1] - grid[0])
    y = (omega - omegas[0]) / (omegas[1] - omegas[0])
    inside = (x >= 0) & (x <= len(grid) - 1) & (y >= 0) & (y <= len(omegas) - 1)
    i = np.clip(np.floor(x), 0, len(grid) - 2).astype(int)
    j = np.clip(np.floor(y), 0, len(omegas) - 2).astype(int)
    fx, fy = np.clip(x - i, 0, 1), np.clip(y - j, 0, 1)
    total = np.zeros(np.shape(x))
    weight = np.zeros(np.shape(x))
    for di, dj, w in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        w = np.where(usable[i + di], w, 0.0)
        with np.errstate(invalid="ignore"):
            total += np.where(w > 0.0, w * V[i + di, j + dj], 0.0)
        weight += w
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(inside & (weight > 0.0), total / weight, np.inf)


def _successor(stage_X: Array, theta1: Array, V: Array, usable: NDArray[np.bool_], omega: Array, grid: Array,
               omegas: Array, k_lim: float, leg: Leg) -> Array:
    """Interpolated value of the successor states plus k_lim where the successor pose itself is infeasible."""
    ok = within_limits(ik_hip(stage_X, theta1, leg=leg), 0.0, leg)
    return _bilinear(V, usable, theta1, omega, grid, omegas) + np.where(ok, 0.0, k_lim)


def solve_paper(trajectory: Any, settings: PaperSettings = PaperSettings(), leg: Leg = LEG) -> PaperResult:
    """Run §3.4's DP on ``trajectory.resample(settings.n_nodes)`` (which must carry X_dot and X_ddot)."""
    started = time.perf_counter()
    nodes = trajectory.resample(settings.n_nodes)
    t, X = np.asarray(nodes.t, float), np.asarray(nodes.X, float)
    T = float(t[1] - t[0])
    grid = hip_grid(settings.n_theta, leg)
    omegas = np.linspace(-settings.omega_max, settings.omega_max, settings.n_omega)
    u = np.asarray(settings.controls, dtype=float)
    stage = _Stage(X, np.asarray(nodes.X_dot, float), np.asarray(nodes.X_ddot, float), T, StagePower("P", leg),
                   settings, leg)
    th1 = np.repeat(grid, len(omegas))
    om = np.tile(omegas, len(grid))
    n_nodes = len(t)
    usable = within_limits(ik_hip(X[:, None, :], grid[None, :], leg=leg), 0.0, leg)  # (N, N_θ)
    V = np.where(usable[-1], 0.0, settings.k_lim)[:, None] * np.ones(len(omegas))
    values = [V]
    for k in range(n_nodes - 2, -1, -1):
        cost, _ = stage(k, th1, om)
        nxt = _successor(X[k + 1], th1[:, None] + T * om[:, None] + 0.5 * T * T * u, V, usable[k + 1],
                         om[:, None] + T * u, grid, omegas, settings.k_lim, leg)
        V = np.min(cost + nxt, axis=1).reshape(len(grid), len(omegas))
        values.append(V)
    values.reverse()
    zero = int(np.argmin(np.abs(omegas)))
    j0 = int(np.argmin(values[0][:, zero]))
    theta1, omega = np.empty(n_nodes), np.empty(n_nodes)
    theta1[0], omega[0] = grid[j0], omegas[zero]
    energy = 0.0
    for k in range(n_nodes - 1):
        cost, _ = stage(k, theta1[k : k + 1], omega[k : k + 1])
        nxt = _successor(X[k + 1], theta1[k] + T * omega[k] + 0.5 * T * T * u, values[k + 1], usable[k + 1],
                         omega[k] + T * u, grid, omegas, settings.k_lim, leg)
        best = int(np.argmin(cost[0] + nxt))
        energy += float(cost[0, best])
        theta1[k + 1] = theta1[k] + T * omega[k] + 0.5 * T * T * u[best]
        omega[k + 1] = omega[k] + T * u[best]
    theta = ik_hip(X, theta1, leg=leg)
    ok = within_limits(theta, 0.0, leg)
    reason = ""
    if not math.isfinite(energy) or energy >= settings.k_lim or not ok.all():
        reason = (f"infeasible: the paper-form DP path violates HDU limits (cost {energy:.3g} J with k_lim = "
                  f"{settings.k_lim:g}; {int((~ok).sum())} nodes outside the strokes)")
        theta = np.full_like(theta, np.nan)
        energy = math.inf
    return PaperResult(t=t, X=X, theta=theta, theta1_dot=omega, cost=energy, feasible=not reason, reason=reason,
                       settings=settings, seconds=time.perf_counter() - started)


def settings_dict(settings: PaperSettings) -> dict[str, Any]:
    return asdict(settings)
