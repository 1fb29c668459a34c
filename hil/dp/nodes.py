"""Node tables of the DP (docs/model.md §3.2): the θ1 grid, HDU lengths and feasibility at every (node, θ1) pair.

Pure numpy: the foot positions X_k and the hip grid in, tables out. IK case 1, branch +1 (the physical one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hil.leg.drive import hdu_length, moment_arm
from hil.leg.kinematics import ik_hip, joint_limits, within_limits
from hil.leg.params import LEG, Leg

Array = NDArray[np.float64]


def hip_grid(n_theta: int, leg: Leg = LEG) -> Array:
    """θ1_j = θ1min + j·Δ, j = 0…N_θ−1, over the whole hip range."""
    if n_theta < 2:
        raise ValueError(f"the hip grid needs N_θ ≥ 2 points, got {n_theta}")
    lo, hi = joint_limits(leg)
    return np.linspace(lo[0], hi[0], n_theta)


def hip_rate_bounds(leg: Leg = LEG, samples: int = 2048) -> tuple[float, float]:
    """(θ̇1max, θ̈1max) in rad/s, rad/s²: the HDU limits divided by the smallest hip moment arm min|J_s1|.

    No hip motion faster than this can respect |ṡ1| ≤ v_max (or |s̈1| ≤ a_max at low speed), so they size the lattice.
    """
    grid = hip_grid(samples, leg)
    theta = np.zeros((samples, 3))
    theta[:, 0] = grid
    arm = float(np.min(np.abs(moment_arm(theta, leg)[:, 0])))
    return leg.limits.v_max / arm, leg.limits.a_max / arm


def lattice_size(n_theta: int, step: float, leg: Leg = LEG) -> tuple[int, int]:
    """(W, A) of §3.2 for a node spacing ``step`` (s): W = ceil(θ̇1max·T/Δ) + 1, A = floor(θ̈1max·T²/Δ).

    A is raised to at least 1: with A = 0 the hip could never move and a trajectory whose hip band shifts would be
    reported as unreachable instead of as "acceleration limits cannot be met" (the penalty then says which).
    """
    grid = hip_grid(n_theta, leg)
    delta = float(grid[1] - grid[0])
    rate, accel = hip_rate_bounds(leg)
    W = math.ceil(rate * step / delta) + 1
    A = max(1, math.floor(accel * step * step / delta))
    return W, A


@dataclass(frozen=True)
class NodeTables:
    """Everything the recursion needs about the poses: θ (N, N_θ, 3), s (N, N_θ, 3) and feasibility (N, N_θ)."""

    theta1: Array  # (N_θ,) hip grid, rad
    theta: Array  # (N, N_θ, 3) IK case-1 pose at each node and hip angle (NaN where none)
    s: Array  # (N, N_θ, 3) HDU pin lengths, m (0 where infeasible, never read there)
    feasible: NDArray[np.bool_]  # (N, N_θ) IK exists ∧ HDU stroke within [s_min + δ, s_max − δ]


def node_tables(X: Array, n_theta: int, margin: float = 0.0, leg: Leg = LEG) -> NodeTables:
    """Tables at the foot positions X (N, 2) over an N_θ-point hip grid, with stroke margin δ = ``margin`` (m)."""
    X = np.asarray(X, dtype=float)
    if X.ndim != 2 or X.shape[1] != 2:
        raise ValueError(f"foot positions must have shape (N, 2), got {X.shape}")
    grid = hip_grid(n_theta, leg)
    theta = ik_hip(X[:, None, :], grid[None, :], leg=leg)
    feasible = within_limits(theta, margin, leg)
    with np.errstate(invalid="ignore"):
        s = hdu_length(theta, leg)
    s = np.where(feasible[..., None], s, 0.0)
    return NodeTables(theta1=grid, theta=theta, s=np.ascontiguousarray(s), feasible=np.ascontiguousarray(feasible))
