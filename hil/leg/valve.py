"""Servo-valve flow of one HDU (docs/model.md §4.2): a critically centred 4-way valve with turbulent metering edges.

Sign convention: q1 is the flow *into* chamber 1 (cap side, area A1) and q2 the flow *out of* chamber 2 (rod
side, area A2), so the pressure equations read ṗ1 ∝ q1 − A1·v and ṗ2 ∝ −q2 + A2·v.

    x_v = K_xv·sat(u),   K_q = C_q·w·sqrt(2/ρ)   (w = ``hdu.area_gradient``),   √*(Δ) = sgn(Δ)·sqrt(|Δ|)
    x_v ≥ 0:  q1 = K_q x_v √*(p_s − p1),   q2 = K_q x_v √*(p2 − p_0)
    x_v < 0:  q1 = K_q x_v √*(p1 − p_0),   q2 = K_q x_v √*(p_s − p2)

No-load speeds at full command. docs/model.md's +0.408 m/s (extension) and −0.326 m/s (retraction) are the pure
valve limit: steady flow continuity q1 = A1·v, q2 = A2·v and the force balance p1·A1 = p2·A2 with **no viscous
damping, no friction, no leakage and no load** (B_p = 0, F_f = 0, C_ip = C_ep = 0), p_s = 10 MPa, p_0 = 0.5 MPa.
Solving those gives |v| = K_q·x_v,max·sqrt(F_eff/(A1³+A2³)) with F_eff = p_s·A1 − p_0·A2 (extension) or
p_s·A2 − p_0·A1 (retraction). With the rig's B_p = 2000 N·s/m the same balance gives +0.381 / −0.298 m/s, and
with the plausible LuGre Coulomb force as well +0.379 / −0.296 m/s.

:func:`valve_flow_kernel` is plain scalar ``math`` arithmetic on floats so that ``numba.njit`` compiles it for the
plant; :func:`valve_flows` is the vectorised numpy form of the same law; :func:`supply_flow` its supply-side edge
(what the service's energy accounting draws from the supply); :func:`valve_command_for_flow` is its inverse for the
controller's feed-forward.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hil.leg.params import LEG, Hdu, Oil

Array = NDArray[np.float64]

DP_FLOOR = 1.0e5
"""Pa: smallest metering pressure drop the inverse divides by (keeps the feed-forward finite near p_s)."""


def flow_gain(hdu: Hdu = LEG.hdu, oil: Oil = LEG.oil) -> float:
    """K_q = C_q·w·sqrt(2/ρ) in m²/s per √Pa (flow per unit spool travel and √Pa)."""
    return hdu.C_q * hdu.area_gradient * math.sqrt(2.0 / oil.rho)


def spool_position(u: ArrayLike, hdu: Hdu = LEG.hdu) -> Array:
    """x_v = K_xv·sat(u) in m (static valve)."""
    return hdu.K_xv * np.clip(np.asarray(u, dtype=float), -hdu.u_max, hdu.u_max)


def valve_flow_kernel(x_v: float, p1: float, p2: float, K_q: float, p_s: float, p_0: float) -> tuple[float, float]:
    """(q1, q2) in m³/s for spool position x_v (m). Scalar, numba-compilable; saturation is the caller's job."""
    if x_v >= 0.0:
        d1 = p_s - p1
        d2 = p2 - p_0
    else:
        d1 = p1 - p_0
        d2 = p_s - p2
    q1 = K_q * x_v * math.copysign(math.sqrt(abs(d1)), d1)
    q2 = K_q * x_v * math.copysign(math.sqrt(abs(d2)), d2)
    return q1, q2


def _signed_sqrt(d: Array) -> Array:
    return np.sign(d) * np.sqrt(np.abs(d))


def valve_flows(
    u: ArrayLike, p1: ArrayLike, p2: ArrayLike, hdu: Hdu = LEG.hdu, oil: Oil = LEG.oil
) -> tuple[Array, Array]:
    """(q1, q2) in m³/s for valve command u (V, saturated at ±u_max) and chamber pressures p1, p2 (Pa). Broadcasts."""
    x_v = spool_position(u, hdu)
    p1 = np.asarray(p1, dtype=float)
    p2 = np.asarray(p2, dtype=float)
    K_q = flow_gain(hdu, oil)
    ext = x_v >= 0.0
    d1 = np.where(ext, hdu.p_s - p1, p1 - hdu.p_0)
    d2 = np.where(ext, p2 - hdu.p_0, hdu.p_s - p2)
    return K_q * x_v * _signed_sqrt(d1), K_q * x_v * _signed_sqrt(d2)


def supply_flow(u: ArrayLike, p1: ArrayLike, p2: ArrayLike, hdu: Hdu = LEG.hdu, oil: Oil = LEG.oil) -> Array:
    """q_s in m³/s: the flow out of the supply, through the supply-side metering edge of :func:`valve_flows`.

    x_v ≥ 0: P→A, q_s = q1 = K_q x_v √*(p_s − p1);  x_v < 0: P→B, q_s = −q2 = K_q |x_v| √*(p_s − p2).
    Negative only where the chamber is above p_s (flow pushed back into the supply line). Broadcasts.
    """
    x_v = spool_position(u, hdu)
    drop = np.where(x_v >= 0.0, hdu.p_s - np.asarray(p1, dtype=float), hdu.p_s - np.asarray(p2, dtype=float))
    return flow_gain(hdu, oil) * np.abs(x_v) * _signed_sqrt(drop)


def valve_command_for_flow(
    v: ArrayLike,
    p1: ArrayLike,
    p2: ArrayLike,
    hdu: Hdu = LEG.hdu,
    oil: Oil = LEG.oil,
    dp_floor: float = DP_FLOOR,
) -> Array:
    """Valve command u (V) that makes the *receiving* chamber's flow match a desired piston velocity v (m/s).

    Extension (v ≥ 0): q1 = A1·v through the P→A edge, whose drop is p_s − p1.
    Retraction (v < 0): −q2 = A2·|v| through the P→B edge, whose drop is p_s − p2.
    The drop is floored at ``dp_floor`` (Pa) so the division stays finite when the measured pressure reaches p_s;
    the result is clipped to ±u_max. Exact inverse of :func:`valve_flows` wherever the drop exceeds the floor and
    the command is within range.
    """
    v = np.asarray(v, dtype=float)
    K_q = flow_gain(hdu, oil)
    ext = v >= 0.0
    area = np.where(ext, hdu.A1, hdu.A2)
    drop = np.where(ext, hdu.p_s - np.asarray(p1, dtype=float), hdu.p_s - np.asarray(p2, dtype=float))
    x_v = area * v / (K_q * np.sqrt(np.maximum(drop, dp_floor)))
    return np.clip(x_v / hdu.K_xv, -hdu.u_max, hdu.u_max)


def no_load_speeds(hdu: Hdu = LEG.hdu, oil: Oil = LEG.oil) -> tuple[float, float]:
    """(v_extend, v_retract) in m/s at full command, with no damping, friction, leakage or load (see module doc)."""
    X = flow_gain(hdu, oil) * hdu.K_xv * hdu.u_max
    A1, A2 = hdu.A1, hdu.A2
    k = A1**3 + A2**3
    v_ext = X * math.sqrt((hdu.p_s * A1 - hdu.p_0 * A2) / k)
    v_ret = -X * math.sqrt((hdu.p_s * A2 - hdu.p_0 * A1) / k)
    return v_ext, v_ret
