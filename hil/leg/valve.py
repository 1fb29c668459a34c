"""Servo-valve flow of one HDU (docs/model.md §4.2): a critically centred 4-way valve with turbulent metering edges.

Sign convention: q1 is the flow *into* chamber 1 (cap side, area A1) and q2 the flow *out of* chamber 2 (rod
side, area A2), so the pressure equations read ṗ1 ∝ q1 − A1·v and ṗ2 ∝ −q2 + A2·v.

    x_v = K_xv·sat(u),   K_q = C_q·w·sqrt(2/ρ)   (w = ``hdu.area_gradient``),   √*(Δ) = sgn(Δ)·sqrt(|Δ|)
    x_v ≥ 0:  q1 = K_q x_v √*(p_s − p1),   q2 = K_q x_v √*(p2 − p_0)
    x_v < 0:  q1 = K_q x_v √*(p1 − p_0),   q2 = K_q x_v √*(p_s − p2)

with, on the rig, each edge's pressure difference less the drop of the line in series with it at the edge's own
flow (supply hose or return hose, and the chamber's passage: model P's pipe loss, hil.energy.hydraulics), so
q = K_q·x_v·√*(Δ − Δp_line(q)), solved by :func:`metered_flow_kernel`. The pressures are the chambers', measured at
the cylinder; the line's drop is why the flow through a wide-open valve depends on the oil's viscosity ν.

No-load speeds at full command. docs/model.md's +0.408 m/s (extension) and −0.326 m/s (retraction) are the pure
valve limit: steady flow continuity q1 = A1·v, q2 = A2·v and the force balance p1·A1 = p2·A2 with **no viscous
damping, no friction, no leakage and no load** (B_p = 0, F_f = 0, C_ip = C_ep = 0), p_s = 10 MPa, p_0 = 0.5 MPa.
Solving those gives |v| = K_q·x_v,max·sqrt(F_eff/(A1³+A2³)) with F_eff = p_s·A1 − p_0·A2 (extension) or
p_s·A2 − p_0·A1 (retraction). With the rig's B_p = 2000 N·s/m the same balance gives +0.381 / −0.298 m/s, and
with the plausible LuGre Coulomb force as well +0.379 / −0.296 m/s (:func:`no_load_speeds`: the bare valve, no line).

:func:`valve_flow_kernel` is plain arithmetic that runs element-wise on numpy arrays and compiles with numba on
floats (the plant); :func:`valve_flows` is it on commands and pressures; :func:`supply_flow` its supply-side edge
(what the service's energy accounting draws from the supply); :func:`valve_command_for_flow` is its inverse for
the controller's feed-forward, through the model leg's lines (explicit: the flow is given; the line lowers the supply
the valve sees by 0.3 MPa at 0.1 m/s on nominal oil, which a law that ignored it left to the servo's adaptation, off
below 50 Hz).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba.extending import register_jitable
from numpy.typing import ArrayLike, NDArray

from hil.energy.hydraulics import line_coefficients, line_drop_kernel
from hil.leg.params import LEG, Hdu, Lines, Oil

Array = NDArray[np.float64]

DP_FLOOR = 1.0e5
"""Pa: smallest metering pressure drop the inverse divides by (keeps the feed-forward finite near p_s)."""


def flow_gain(hdu: Hdu = LEG.hdu, oil: Oil = LEG.oil) -> float:
    """K_q = C_q·w·sqrt(2/ρ) in m²/s per √Pa (flow per unit spool travel and √Pa)."""
    return hdu.C_q * hdu.area_gradient * math.sqrt(2.0 / oil.rho)


def spool_position(u: ArrayLike, hdu: Hdu = LEG.hdu) -> Array:
    """x_v = K_xv·sat(u) in m (static valve)."""
    return hdu.K_xv * np.clip(np.asarray(u, dtype=float), -hdu.u_max, hdu.u_max)


NEWTON_STEPS = 2
"""Newton steps on the line's full law after the laminar closed form (exact below Re 2300; above it, Blasius)."""


@register_jitable
def metered_flow_kernel(drop: Any, k: Any, line: Any) -> Any:
    """Flow (m³/s, the sign of ``drop``) through a metering edge of conductance k = K_q·|x_v| (m³/(s·√Pa)) with the
    chamber's line (a row of :func:`hil.energy.hydraulics.line_coefficients`) in series: the edge sees the pressure
    difference ``drop`` less the line's drop at its own flow, q = k·√(|drop| − Δp_line(q)).

    Δp_line = a·q + b·q² while laminar (a, b: the laminar and local coefficients of hose plus passage) gives
    (1 + b k²) q² + a k² q − k²|drop| = 0, solved in its cancellation-free form; NEWTON_STEPS Newton steps on
    q² + k²(Δp_line(q) − |drop|) then follow the turbulent branch where a pipe passes Re 2300. A line of zeros is
    the bare orifice q = k·√|drop|. Element-wise on numpy arrays, numba-compilable on floats.
    """
    a = np.abs(drop)
    lam = line[0] + line[4]
    loc = line[1] + line[5]
    kk = k * k
    q = 2.0 * a * k / (lam * k + np.sqrt(lam * lam * kk + 4.0 * (1.0 + loc * kk) * a) + 1e-300)
    for _ in range(NEWTON_STEPS):
        dp, slope = line_drop_kernel(q, line)
        q = np.maximum(q - (q * q + kk * (dp - a)) / (2.0 * q + kk * slope + 1e-300), 0.0)
    return np.sign(drop) * q


@register_jitable
def valve_flow_kernel(x_v: Any, p1: Any, p2: Any, K_q: float, p_s: float, p_0: float, line1: Any,
                      line2: Any) -> tuple[Any, Any]:  # fmt: skip
    """(q1, q2) in m³/s for spool position x_v (m), each edge through its chamber's line (``line1``, ``line2``:
    rows of :func:`hil.energy.hydraulics.line_coefficients`; zeros for the bare valve). Element-wise on arrays and
    numba-compilable on floats (the rig's plant); saturation is the caller's job."""
    ext = 1.0 * (x_v >= 0.0)
    d1 = ext * (p_s - p1) + (1.0 - ext) * (p1 - p_0)
    d2 = ext * (p2 - p_0) + (1.0 - ext) * (p_s - p2)
    k = K_q * np.abs(x_v)
    sign = np.sign(x_v)
    return sign * metered_flow_kernel(d1, k, line1), sign * metered_flow_kernel(d2, k, line2)


def valve_lines(lines: Lines | None = LEG.lines, oil: Oil = LEG.oil) -> Array:
    """(2, 8): the line coefficients of each chamber's edges, zeros for None (the bare valve, no line)."""
    return np.zeros((2, 8)) if lines is None else line_coefficients(lines, oil)


def valve_flows(u: ArrayLike, p1: ArrayLike, p2: ArrayLike, hdu: Hdu = LEG.hdu, oil: Oil = LEG.oil,
                lines: Lines | None = LEG.lines) -> tuple[Array, Array]:  # fmt: skip
    """(q1, q2) in m³/s for valve command u (V, saturated at ±u_max) and chamber pressures p1, p2 (Pa), through the
    leg's lines (None: the bare valve). Broadcasts."""
    x_v, p1, p2 = np.broadcast_arrays(spool_position(u, hdu), np.asarray(p1, dtype=float), np.asarray(p2, dtype=float))
    c = valve_lines(lines, oil)
    return valve_flow_kernel(x_v, p1, p2, flow_gain(hdu, oil), hdu.p_s, hdu.p_0, c[0], c[1])


def supply_flow(u: ArrayLike, p1: ArrayLike, p2: ArrayLike, hdu: Hdu = LEG.hdu, oil: Oil = LEG.oil,
                lines: Lines | None = LEG.lines) -> Array:  # fmt: skip
    """q_s in m³/s: the flow out of the supply, through the supply-side metering edge of :func:`valve_flows`.

    x_v ≥ 0: P→A, q_s = q1, drop p_s − p1 through chamber 1's line;  x_v < 0: P→B, q_s = −q2, drop p_s − p2 through
    chamber 2's. Negative only where the chamber is above p_s (flow pushed back into the supply line). Broadcasts.
    """
    x_v, p1, p2 = np.broadcast_arrays(spool_position(u, hdu), np.asarray(p1, dtype=float), np.asarray(p2, dtype=float))
    c = valve_lines(lines, oil)
    ext = x_v.ravel() >= 0.0
    drop = np.where(ext, hdu.p_s - p1.ravel(), hdu.p_s - p2.ravel())
    line = np.where(ext, c[0][:, None], c[1][:, None])  # (8, n): each sample's supply-side line
    q_s = metered_flow_kernel(drop, flow_gain(hdu, oil) * np.abs(x_v.ravel()), line)
    return q_s.reshape(x_v.shape)


def valve_command_for_flow(
    v: ArrayLike,
    p1: ArrayLike,
    p2: ArrayLike,
    hdu: Hdu = LEG.hdu,
    oil: Oil = LEG.oil,
    dp_floor: float = DP_FLOOR,
    lines: Lines | None = None,
) -> Array:
    """Valve command u (V) that makes the *receiving* chamber's flow match a desired piston velocity v (m/s).

    Extension (v ≥ 0): q1 = A1·v through the P→A edge, whose drop is p_s − p1.
    Retraction (v < 0): −q2 = A2·|v| through the P→B edge, whose drop is p_s − p2.
    The drop is floored at ``dp_floor`` (Pa) so the division stays finite when the measured pressure reaches p_s;
    the result is clipped to ±u_max. ``lines``: the edge sees the drop less its chamber's line drop at the flow
    asked for (explicit: the flow is given), the inverse of :func:`valve_flows` with those lines; None: the bare
    valve. Exact inverse wherever the drop exceeds the floor and the command is within range.
    """
    v = np.asarray(v, dtype=float)
    K_q = flow_gain(hdu, oil)
    ext = v >= 0.0
    area = np.where(ext, hdu.A1, hdu.A2)
    drop = np.where(ext, hdu.p_s - np.asarray(p1, dtype=float), hdu.p_s - np.asarray(p2, dtype=float))
    if lines is not None:
        c = valve_lines(lines, oil)
        q = np.abs(area * v)
        drop = drop - np.where(ext, line_drop_kernel(q, c[0])[0], line_drop_kernel(q, c[1])[0])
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
