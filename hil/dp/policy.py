"""The lattice DP's policy, queried from any state (labels for the policy network, hil.eiknn.policy).

The backward pass (hil.dp.recursion) stores the optimal control a*(k, j, w) of every lattice state: node k, hip index
j, last step w = j_k − j_{k−1}. From the state a leg is actually in (θ1 and its rate, both rounded onto the lattice)
the DP's next step is j + w + a*, i.e. the hip acceleration a*·Δ/T²: the minimum of stage cost plus cost-to-go for
that state, not only along the DP's own optimum. That is what a network that recovers from its own errors must
learn (DAgger).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.dp.lattice import LatticeResult, LatticeSettings, solve_nodes
from hil.leg.params import LEG, Leg

Array = NDArray[np.float64]


@dataclass(frozen=True)
class DpPolicy:
    """One path's DP: nodes, hip grid, feasibility, the stored controls and the optimal path."""

    name: str
    t: Array  # (N,) node times, s
    X: Array  # (N, 2)
    grid: Array  # (N_θ,) rad
    feasible: NDArray[np.bool_]  # (N, N_θ)
    policy: NDArray[np.int8]  # (N−1, N_θ, 2W+1)
    W: int
    j: NDArray[np.int64]  # (N,) the optimal path
    cost: float

    @property
    def T(self) -> float:
        return float(self.t[1] - self.t[0])

    @property
    def delta(self) -> float:
        return float(self.grid[1] - self.grid[0])

    @property
    def start(self) -> float:
        """θ1_0 of the DP's free start."""
        return float(self.grid[self.j[0]])

    def _nearest_feasible(self, k: NDArray[np.int64], j: NDArray[np.int64]) -> NDArray[np.int64]:
        j = j.copy()
        for n in np.flatnonzero(~self.feasible[k, j]):
            ok = np.flatnonzero(self.feasible[k[n]])
            if len(ok):
                j[n] = ok[np.argmin(np.abs(ok - j[n]))]
        return j

    def next_accel(self, k: NDArray[np.int64], theta1: Array, rate: Array) -> Array:
        """The DP's hip acceleration a*·Δ/T² (rad/s²) at node k (0 ≤ k ≤ N−2) from the state (θ1, θ̇1), both
        rounded onto the lattice (a θ1 outside the feasible band is moved to its nearest feasible index)."""
        k = np.asarray(k, dtype=np.int64)
        m = len(self.grid)
        j = np.clip(np.rint((theta1 - self.grid[0]) / self.delta).astype(np.int64), 0, m - 1)
        j = self._nearest_feasible(k, j)
        w = np.clip(np.rint(rate * self.T / self.delta).astype(np.int64), -self.W, self.W)
        w = np.where(k == 0, 0, w)  # node 0 is a start at rest: only w = 0 is evaluated there
        a = self.policy[k, j, w + self.W].astype(np.int64)
        return a * self.delta / self.T**2

    def optimal_states(self) -> tuple[NDArray[np.int64], Array, Array]:
        """(k, θ1_k, θ̇1_k) along the optimum, nodes 0…N−2 (θ̇1 the backward difference; 0 at the start)."""
        theta = self.grid[self.j]
        rate = np.concatenate([[0.0], np.diff(theta) / self.T])
        k = np.arange(len(self.j) - 1)
        return k, theta[:-1], rate[:-1]


def solve_policy(name: str, t: Array, X: Array, settings: LatticeSettings, leg: Leg = LEG) -> DpPolicy | str:
    """The DP with its policy kept, or the reason it has none (an infeasible path)."""
    result: LatticeResult = solve_nodes(t, X, settings, leg, keep_policy=True)
    if not result.feasible:
        return result.reason
    e: dict[str, Any] = result.extra
    return DpPolicy(name=name, t=result.t, X=result.X, grid=e["grid"], feasible=e["feasible"], policy=e["policy"],
                    W=result.W, j=result.j, cost=result.cost)
