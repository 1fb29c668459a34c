"""LuGre piston friction (docs/model.md §2.7) in the paper's normalisation, where g(v) is a bristle deflection in m.

The per-step math lives in kernels of plain floats so that the plant's numba kernel can call them
(``numba.njit(lugre_step_kernel)``). They are written with numpy ufuncs only, so the same kernels also run
element-wise on arrays; the public wrappers below take a :class:`~hil.leg.params.LuGre` and broadcast.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from hil.leg.params import LEG, LuGre

Array = NDArray[np.float64]


def stribeck_deflection_kernel(v: float, v_s: float, F_c: float, F_s: float, sigma0: float) -> float:
    """g(v) = [F_c + (F_s − F_c)·exp(−(v/v_s)²)] / σ0, in m (> 0 for positive F_c, F_s)."""
    r = v / v_s
    return (F_c + (F_s - F_c) * np.exp(-r * r)) / sigma0


def lugre_step_kernel(
    z: float, v: float, h: float, v_s: float, F_c: float, F_s: float, sigma0: float, sigma1: float, sigma2: float
) -> tuple[float, float]:
    """One step of length h > 0 with v held constant: (z_next, F_f at the end of the step).

    The bristle ODE ż = v − |v| z / g(v) is linear in z for constant v, so its exact solution
    z⁺ = g·sgn(v) + (z − g·sgn(v))·exp(−|v| h / g) is used: unconditionally stable, where explicit Euler would
    need h ≪ g/|v| (about 1 ms at 0.04 m/s for the plausible set). At v = 0 it keeps z (sgn 0 = 0, exp 0 = 1).
    ż is the step's own mean rate (z⁺ − z)/h, so σ1·ż·v integrates to exactly what the step did.
    """
    # g(v) inline (same formula as stribeck_deflection_kernel): njit compiles one function without its callees;
    # the tests pin the two together through the steady state.
    r = v / v_s
    g = (F_c + (F_s - F_c) * np.exp(-r * r)) / sigma0
    z_ss = g * np.sign(v)
    z_next = z_ss + (z - z_ss) * np.exp(-np.abs(v) * h / g)
    z_dot = (z_next - z) / h
    return z_next, sigma0 * z_next + sigma1 * z_dot + sigma2 * v


lugre_step_compiled = numba.njit(cache=True)(lugre_step_kernel)  # the step on plain floats (the accounting's too)


@numba.njit(cache=True, nogil=True)  # scored beside the control cycle too (a loaded path's start search)
def _lugre_series_kernel(v, steps, z, v_s, F_c, F_s, sigma0, sigma1, sigma2):  # fmt: skip
    """lugre_friction's loop over the samples, compiled: v (N, M), steps (N−1,), z (M,) in place."""
    n, m = v.shape
    F_f = np.empty((n, m))
    for j in range(m):
        F_f[0, j] = sigma0 * z[j] + sigma2 * v[0, j]
    for k in range(1, n):
        h = steps[k - 1]
        for j in range(m):
            z[j], F_f[k, j] = lugre_step_compiled(z[j], v[k, j], h, v_s, F_c, F_s, sigma0, sigma1, sigma2)
    return F_f


def lugre_rate_kernel(
    z: float, v: float, v_s: float, F_c: float, F_s: float, sigma0: float, sigma1: float, sigma2: float
) -> tuple[float, float]:
    """Continuous LuGre for an ODE solver (the plant): (ż, F_f) with ż = v − |v| z / g(v), F_f = σ0 z + σ1 ż + σ2 v.

    Scalar arguments (numba compiles it for the plant's RHS). σ0 = 0 means no bristles: ż = 0.
    """
    if sigma0 > 0.0:
        r = v / v_s  # g(v) inline, as in lugre_step_kernel
        g = (F_c + (F_s - F_c) * np.exp(-r * r)) / sigma0
        z_dot = v - abs(v) * z / g
    else:
        z_dot = 0.0
    return z_dot, sigma0 * z + sigma1 * z_dot + sigma2 * v


def stribeck_deflection(v: ArrayLike, friction: LuGre = LEG.friction) -> Array:
    """g(v) in m, element-wise."""
    f = friction
    return np.asarray(stribeck_deflection_kernel(np.asarray(v, dtype=float), f.v_s, f.F_c, f.F_s, f.sigma0))


def steady_state_friction(v: ArrayLike, friction: LuGre = LEG.friction) -> Array:
    """F_ss(v) = σ0·g(v)·sgn(v) + σ2·v in N: the sliding friction once the bristles have settled (DP stage cost)."""
    v = np.asarray(v, dtype=float)
    return friction.sigma0 * stribeck_deflection(v, friction) * np.sign(v) + friction.sigma2 * v


def lugre_step(z: ArrayLike, v: ArrayLike, h: float, friction: LuGre = LEG.friction) -> tuple[Array, Array]:
    """Broadcasting wrapper of :func:`lugre_step_kernel`: (z_next in m, F_f in N)."""
    if not h > 0.0:
        raise ValueError(f"LuGre step h must be > 0 s, got {h!r}")
    f = friction
    z_next, F_f = lugre_step_kernel(
        np.asarray(z, dtype=float), np.asarray(v, dtype=float), h, f.v_s, f.F_c, f.F_s, f.sigma0, f.sigma1, f.sigma2
    )
    return np.asarray(z_next), np.asarray(F_f)


def lugre_friction(v: ArrayLike, h: ArrayLike, friction: LuGre = LEG.friction, z0: ArrayLike = 0.0) -> Array:
    """Friction force series F_f (N, ...) of the LuGre ODE driven by velocities v (N, ...).

    Sample k ≥ 1 is the end of the step from t_{k−1} to t_k of length h[k−1] (h: (N−1,) or a scalar), taken with
    v[k] held over the step (a backward hold: the stiff bristle sees the velocity it settles towards). Sample 0 is
    the initial state z0 with ż = 0: F_f[0] = σ0·z0 + σ2·v[0].
    """
    v = np.asarray(v, dtype=float)
    n = v.shape[0]
    steps = np.broadcast_to(np.asarray(h, dtype=float), (max(n - 1, 0),))
    if np.any(steps <= 0.0):
        raise ValueError("LuGre time steps must be > 0 s: pass strictly increasing sample times")
    if n == 0:
        return np.empty_like(v)
    # compiled (evaluate scores every method with it, the start search tens of rollouts: ~30 µs a step from Python)
    z = np.ascontiguousarray(np.broadcast_to(np.asarray(z0, dtype=float), v.shape[1:]), dtype=float).reshape(-1).copy()
    f = friction
    F_f = _lugre_series_kernel(np.ascontiguousarray(v.reshape(n, -1)), np.ascontiguousarray(steps, dtype=float), z,
                               f.v_s, f.F_c, f.F_s, f.sigma0, f.sigma1, f.sigma2)  # fmt: skip
    return F_f.reshape(v.shape)
