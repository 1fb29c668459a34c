"""The Bellman recursion of the second-order lattice DP (docs/model.md §3.2), compiled with numba.

State at node k: (j, w) with w = j_k − j_{k−1} ∈ [−W, W]; control a ∈ [−A, A]; dynamics w⁺ = w + a, j⁺ = j + w⁺.
The stage cost is T·Σ_i P_i(v_i) (+ the model-S load term) plus k_lim per HDU velocity or acceleration limit
violated, where v and s̈ are exact finite differences on the node tables (the previous node is encoded in w).

Plain arrays in, plain arrays out; everything about legs and trajectories is decided by the caller.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True, inline="always")
def _power(v: float, table: np.ndarray, v_lo: float, dv: float) -> float:
    """Linear interpolation of the tabulated P(v); clamped at the table ends.

    Only speeds far beyond v_max reach the clamp, and those steps already carry the k_lim penalty.
    """
    x = (v - v_lo) / dv
    n = table.shape[0]
    if x <= 0.0:
        return table[0]
    if x >= n - 1:
        return table[n - 1]
    i = int(x)
    f = x - i
    return table[i] + f * (table[i + 1] - table[i])


@njit(cache=True, parallel=True)
def backward_pass(
    s: np.ndarray,
    feasible: np.ndarray,
    terminal: np.ndarray,
    T: float,
    W: int,
    A: int,
    table: np.ndarray,
    v_lo: float,
    dv: float,
    load: np.ndarray,
    k_lim: float,
    v_max: float,
    a_max: float,
    node_cost: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """V_0 (N_θ, 2W+1) and the policy a*(k, j, w) (N−1, N_θ, 2W+1) as int8.

    s: (N, N_θ, 3) HDU lengths; feasible: (N, N_θ); terminal: (N_θ,) V_{N−1}(j) (0 or inf, any w);
    load: (N, N_θ, 3) model-S cylinder loads F_L, or shape (0, 0, 0) for none. At k = 0 only w = 0 (start at
    rest, previous node = the node itself) is evaluated; the other columns of V_0 stay inf. node_cost: (N, N_θ)
    J added on entering each node (a posture prior), or shape (0, 0) for none; node 0's is the caller's to add.
    """
    n_nodes, m, _ = s.shape
    nw = 2 * W + 1
    use_load = load.shape[0] > 0
    use_node_cost = node_cost.shape[0] > 0
    acc_bound = a_max * T * T  # |s̈| ≤ a_max ⇔ |Δs_forward − Δs_backward| ≤ a_max·T²
    v_next = np.empty((m, nw))
    for j in range(m):
        for c in range(nw):
            v_next[j, c] = terminal[j] if feasible[n_nodes - 1, j] else np.inf
    policy = np.zeros((max(n_nodes - 1, 0), m, nw), dtype=np.int8)
    for k in range(n_nodes - 2, -1, -1):
        v_now = np.full((m, nw), np.inf)
        kp = k - 1 if k > 0 else 0
        for j in prange(m):
            if not feasible[k, j]:
                continue
            # cost of moving j → j + d plus the value there does not depend on w: computed once per d
            ahead = np.full(nw, np.inf)
            forward = np.zeros((nw, 3))
            for d in range(-W, W + 1):
                jn = j + d
                if jn < 0 or jn >= m or not feasible[k + 1, jn]:
                    continue
                tail = v_next[jn, d + W]
                if tail == np.inf:
                    continue
                power = 0.0
                violations = 0
                for i in range(3):
                    ds = s[k + 1, jn, i] - s[k, j, i]
                    forward[d + W, i] = ds
                    v = ds / T
                    power += _power(v, table, v_lo, dv)
                    if use_load:
                        power -= load[k, j, i] * v
                    if abs(v) > v_max:
                        violations += 1
                ahead[d + W] = T * power + k_lim * violations + tail
                if use_node_cost:
                    ahead[d + W] += node_cost[k + 1, jn]
            w_lo, w_hi = (0, 0) if k == 0 else (-W, W)
            for w in range(w_lo, w_hi + 1):
                jp = j - w
                if jp < 0 or jp >= m or not feasible[kp, jp]:
                    continue
                b0 = s[k, j, 0] - s[kp, jp, 0]
                b1 = s[k, j, 1] - s[kp, jp, 1]
                b2 = s[k, j, 2] - s[kp, jp, 2]
                best = np.inf
                best_a = 0
                for a in range(max(-A, -W - w), min(A, W - w) + 1):
                    c = w + a + W
                    total = ahead[c]
                    if total == np.inf:
                        continue
                    violations = 0
                    if abs(forward[c, 0] - b0) > acc_bound:
                        violations += 1
                    if abs(forward[c, 1] - b1) > acc_bound:
                        violations += 1
                    if abs(forward[c, 2] - b2) > acc_bound:
                        violations += 1
                    total += k_lim * violations
                    if total < best:
                        best = total
                        best_a = a
                v_now[j, w + W] = best
                policy[k, j, w + W] = best_a
        v_next = v_now
    return v_next, policy


@njit(cache=True)
def forward_pass(policy: np.ndarray, j0: int, W: int) -> np.ndarray:
    """Node indices j_k following the stored argmin from (j0, w = 0)."""
    n_steps = policy.shape[0]
    path = np.empty(n_steps + 1, dtype=np.int64)
    j = j0
    w = 0
    path[0] = j
    for k in range(n_steps):
        w += policy[k, j, w + W]
        j += w
        path[k + 1] = j
    return path
