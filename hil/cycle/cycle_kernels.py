"""The per-HDU arithmetic of a control cycle, compiled: servo law with valve inversion, energy accounting, forward
kinematics of the measured foot.

Each is one ``numba.njit(cache=True)`` call per cycle on the three HDUs at once, written as plain scalar loops.
The readable numpy forms stay the definitions (:func:`hil.cycle.servo.servo_law`,
:func:`hil.leg.valve.valve_command_for_flow`, :mod:`hil.energy`, :func:`hil.leg.kinematics.foot_position` of
:func:`hil.leg.drive.joint_angle`); tests/test_cycle_kernels.py holds each kernel to its definition, NaN handling
included. Why: in numpy each is a dozen ufunc calls on 3-element arrays, tens of µs of dispatch for nanoseconds of
arithmetic; the cycle's budget at 1 kHz is 300 µs, of which filterpy's filter takes about 40.

Arrays are float64; outputs are written into caller-owned arrays (no allocation on the cycle thread). NaN follows
numpy's rules: a NaN input gives NaN where numpy's clip/min/max would (comparisons against NaN are False).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from hil.energy.hydraulics import line_drop_kernel
from hil.leg.valve import metered_flow_kernel

Array = NDArray[np.float64]

_metered_flow = numba.njit(cache=True)(metered_flow_kernel)  # the valve law's edge with its line, on floats


@numba.njit(cache=True)
def servo_kernel(x_ref: Array, v_ref: Array, x_hat: Array, v_hat: Array, p1: Array, p2: Array,
                 pressures_ok: NDArray[np.bool_], integral: Array, flow_gain: Array, offset: Array,
                 leakage: Array, last: Array, dt: float, gains: Array, hdu: Array, out: Array) -> bool:  # fmt: skip
    """Adapt flow gain, offset and leakage from the last commands' outcome, limit the setpoint, run the servo law,
    invert the valve with them, update the integrator; ``out`` (16, 3): u, v_star, integral, saturated (0/1),
    θ̂ extend, θ̂ retract, d̂, κ̂, then the memory for the next cycle (g, x̂, v*, λ of this cycle, each followed by
    last cycle's). ``flow_gain`` (2, 3), ``offset`` (3), ``leakage`` (3) and ``last`` (8, 3) are last cycle's rows
    4-5, 6, 7 and 8-15. Returns False when some command was not finite (then 0).

    gains: kp, kv, ki, ff, dp_floor, i_max, position_margin, adapt_rate, adapt_speed, gain_min, gain_max,
    offset_max, the largest γ·T, adapt_coupling, offset_rate, leak_rate, leak_max, λ's time constant; hdu: stroke,
    v_max, A1, A2, p_s, K_q, K_xv, u_max, p1_ext, p2_ext, p1_ret, p2_ret (nominal pressures for failed sensors), C_ip,
    then the two chambers' line coefficients (hil.leg.valve.valve_lines: chamber 1's 8, chamber 2's 8).
    """
    kp, kv, ki, ff, dp_floor, i_max, margin = gains[0], gains[1], gains[2], gains[3], gains[4], gains[5], gains[6]
    rate, s2, g_min, g_max, d_max, step_max = gains[7], gains[8] ** 2, gains[9], gains[10], gains[11], gains[12]
    coupling, offset_rate, leak_rate, leak_max, leak_filter = gains[13], gains[14], gains[15], gains[16], gains[17]
    C_ip = hdu[12]
    r2 = (gains[8] / (C_ip * hdu[4] / hdu[2])) ** 2
    stroke, v_max, A1, A2, p_s, K_q, K_xv, u_max = hdu[0], hdu[1], hdu[2], hdu[3], hdu[4], hdu[5], hdu[6], hdu[7]
    lo, hi = margin, stroke - margin
    all_finite = True
    for i in range(3):
        out[4, i] = flow_gain[0, i]
        out[5, i] = flow_gain[1, i]
        d = offset[i]
        kappa = leakage[i]
        if rate != 0.0:  # servo_law's adaptation from the last commands
            g1, g2 = last[0, i], last[1, i]
            g0 = 0.5 * (g1 + g2) if (g1 >= 0.0) == (g2 >= 0.0) else np.nan
            lam = 0.5 * (last[6, i] + last[7, i])
            eps = (x_hat[i] - last[3, i]) / (2.0 * dt) - 0.5 * (last[4, i] + last[5, i])
            n = eps / (g0 * g0 + s2 + r2 * lam * lam)
            if math.isfinite(n):
                k = min(rate * dt, step_max) * n
                row = 4 if g0 >= 0.0 else 5
                for r, share in ((row, 1.0), (9 - row, coupling)):  # this direction's gain, then the other's
                    theta = out[r, i] + share * k * g0
                    if theta < g_min:
                        theta = g_min
                    if theta > g_max:
                        theta = g_max
                    out[r, i] = theta
                d = d + min(offset_rate * dt, step_max) * n * s2
                kappa = kappa - min(leak_rate * dt, step_max) * n * r2 * lam
            if d < -d_max:
                d = -d_max
            if d > d_max:
                d = d_max
            if kappa < 0.0:
                kappa = 0.0
            if kappa > leak_max:
                kappa = leak_max
        out[6, i] = d
        out[7, i] = kappa
        # limit_setpoint: clip (NaN stays NaN), no motion pushing into a clipped end
        x = x_ref[i]
        if x < lo:
            x = lo
        if x > hi:
            x = hi
        v = v_ref[i]
        if v < -v_max:
            v = -v_max
        if v > v_max:
            v = v_max
        if (x >= hi and v > 0.0) or (x <= lo and v < 0.0):
            v = 0.0
        e = x - x_hat[i]
        v_star = ff * v + kp * e + kv * (v - v_hat[i]) + integral[i]
        q = v_star - d
        ext = q >= 0.0
        lam_now = 0.0
        if pressures_ok[i]:
            q1, q2 = p1[i], p2[i]
            lam_now = C_ip * (q1 - q2) / (A1 if ext else A2)
            if not math.isfinite(lam_now):
                lam_now = 0.0
        elif ext:
            q1, q2 = hdu[8], hdu[9]
        else:
            q1, q2 = hdu[10], hdu[11]
        if math.isfinite(last[6, i]):  # servo_law's low-pass
            lam_now = last[6, i] + min(dt / leak_filter, 1.0) * (lam_now - last[6, i])
        q = q + kappa * lam_now
        ext = q >= 0.0
        g = q / (out[4, i] if ext else out[5, i])
        # valve_command_for_flow of g
        area = A1 if ext else A2
        drop = p_s - q1 if ext else p_s - q2
        # less the supply edge's line drop at the flow asked for (hdu[13:29]: valve_lines, row 0 then row 1)
        drop = drop - line_drop_kernel(abs(area * g), hdu[13:21] if ext else hdu[21:29])[0]
        if drop < dp_floor:  # np.maximum: NaN stays NaN
            drop = dp_floor
        u = area * g / (K_q * math.sqrt(drop)) / K_xv
        if u < -u_max:
            u = -u_max
        if u > u_max:
            u = u_max
        finite = math.isfinite(u)
        if not finite:
            u = 0.0
            all_finite = False
        saturated = abs(u) >= u_max
        out[8, i] = np.nan if saturated or not finite else g
        out[9, i] = last[0, i]
        out[10, i] = x_hat[i]
        out[11, i] = last[2, i]
        out[12, i] = v_star
        out[13, i] = last[4, i]
        out[14, i] = lam_now
        out[15, i] = last[6, i]
        z = integral[i]
        if ki != 0.0:
            winding = saturated and np.sign(e) == np.sign(u)
            step = 0.0 if winding or not math.isfinite(e) else ki * e * dt
            z = z + step
            if z < -i_max:
                z = -i_max
            if z > i_max:
                z = i_max
        out[0, i] = u
        out[1, i] = v_star
        out[2, i] = z
        out[3, i] = 1.0 if saturated else 0.0
    return all_finite


@numba.njit(cache=True)
def energy_kernel(v: Array, p1: Array, p2: Array, u: Array, dt: float, pressures_ok: bool, grid: Array,
                  tables: Array, z: Array, lugre: Array, hdu: Array, lines: Array, totals: Array,
                  out: Array) -> bool:  # fmt: skip
    """One accounting step of length dt > 0 at velocity v under valve command u: the tabulated flow losses (linear
    interpolation on the uniform ``grid``, as ``np.interp``), the LuGre step (``z`` in place), friction, the measured
    piston power and the power drawn from the supply (:func:`hil.leg.valve.supply_flow` at the measured pressures);
    adds power·dt to ``totals`` (5, 3: valve, pipe, friction, piston, drawn) and writes the powers to ``out`` (same
    rows; NaN in the measured rows when not ``pressures_ok``). Returns False, touching nothing, when some |v| is
    beyond the table (the caller evaluates the model).

    tables (2, n): valve, pipe loss power on the grid; lugre: v_s, F_c, F_s, σ0, σ1, σ2; hdu: A1, A2, the viscous
    coefficient counted with friction (B_p when σ2 = 0, else 0), K_q, K_xv, u_max, p_s; lines (2, 8): each
    chamber's line, :func:`hil.energy.hydraulics.line_coefficients`.
    """
    n = grid.shape[0]
    v0, dv = grid[0], (grid[n - 1] - grid[0]) / (n - 1)
    for i in range(3):
        if not abs(v[i]) <= grid[n - 1]:
            return False
    v_s, F_c, F_s, sigma0, sigma1, sigma2 = lugre[0], lugre[1], lugre[2], lugre[3], lugre[4], lugre[5]
    A1, A2, viscous, K_q, K_xv, u_max, p_s = hdu[0], hdu[1], hdu[2], hdu[3], hdu[4], hdu[5], hdu[6]
    for i in range(3):
        vi = v[i]
        k = int((vi - v0) / dv)
        if k > n - 2:
            k = n - 2
        if k < 0:
            k = 0
        f = (vi - grid[k]) / (grid[k + 1] - grid[k])
        for row in range(2):
            out[row, i] = tables[row, k] + f * (tables[row, k + 1] - tables[row, k])
        # lugre_step_kernel, inline
        r = vi / v_s
        g = (F_c + (F_s - F_c) * math.exp(-r * r)) / sigma0
        z_ss = g * np.sign(vi)
        z_next = z_ss + (z[i] - z_ss) * math.exp(-abs(vi) * dt / g)
        F_f = sigma0 * z_next + sigma1 * (z_next - z[i]) / dt + sigma2 * vi
        z[i] = z_next
        out[2, i] = F_f * vi + viscous * vi * vi
        if pressures_ok:
            out[3, i] = (p1[i] * A1 - p2[i] * A2) * vi
            # supply_flow: the supply-side edge, P→A (x_v ≥ 0) or P→B, through that chamber's line
            ui = u[i]
            if ui < -u_max:
                ui = -u_max
            if ui > u_max:
                ui = u_max
            x_v = K_xv * ui
            if x_v >= 0.0:
                out[4, i] = p_s * _metered_flow(p_s - p1[i], K_q * abs(x_v), lines[0])
            else:
                out[4, i] = p_s * _metered_flow(p_s - p2[i], K_q * abs(x_v), lines[1])
        else:
            out[3, i] = np.nan
            out[4, i] = np.nan
        for row in range(5):
            if row < 3 or pressures_ok:
                totals[row, i] += out[row, i] * dt
    return True


@numba.njit(cache=True)
def displacement_kernel(theta: Array, L0: float, drive: Array, out: Array) -> None:
    """Piston displacements into ``out`` from the joint angles: :func:`hil.leg.drive.hdu_displacement`."""
    for i in range(3):
        a, b, kappa, sigma = drive[0, i], drive[1, i], drive[2, i], drive[3, i]
        out[i] = math.sqrt(a * a + b * b - 2.0 * a * b * math.cos(kappa + sigma * theta[i])) - L0


@numba.njit(cache=True)
def angle_kernel(dx: Array, L0: float, drive: Array, out: Array) -> None:
    """Joint angles into ``out`` from the piston displacements: :func:`hil.leg.drive.joint_angle` of dx + L0 (NaN
    outside the drive triangles)."""
    for i in range(3):
        a, b, kappa, sigma = drive[0, i], drive[1, i], drive[2, i], drive[3, i]
        s = dx[i] + L0
        c = (a * a + b * b - s * s) / (2.0 * a * b)
        out[i] = (math.acos(c) - kappa) / sigma if abs(c) <= 1.0 else np.nan


@numba.njit(cache=True)
def foot_kernel(dx: Array, L0: float, drive: Array, links: Array, out: Array) -> None:
    """The foot (x, y) into ``out`` from the piston displacements: :func:`hil.leg.drive.joint_angle` of dx + L0,
    then :func:`hil.leg.kinematics.foot_position`; NaN outside the drive triangles. drive (4, 3): a, b, κ, σ."""
    t = 0.0
    x = 0.0
    y = 0.0
    for i in range(3):
        a, b, kappa, sigma = drive[0, i], drive[1, i], drive[2, i], drive[3, i]
        s = dx[i] + L0
        c = (a * a + b * b - s * s) / (2.0 * a * b)
        theta = (math.acos(c) - kappa) / sigma if abs(c) <= 1.0 else np.nan
        t += theta
        x += links[i] * math.cos(t)
        y += links[i] * math.sin(t)
    out[0] = x
    out[1] = y


def warm_up() -> None:
    """Compile (or load from the cache) every kernel for the argument types the cycle passes, before any cycle."""
    v3, ok3, out = np.zeros(3), np.ones(3, dtype=np.bool_), np.zeros((5, 3))
    hdu = np.ones(13)
    servo_kernel(v3, v3, v3, v3, v3, v3, ok3, v3.copy(), np.ones((2, 3)), v3.copy(), np.ones(3),
                 np.full((8, 3), np.nan), 1e-3, np.ones(18), hdu, np.zeros((16, 3)))
    grid = np.linspace(-1.0, 1.0, 3)
    energy_kernel(v3, v3, v3, v3, 1e-3, True, grid, np.zeros((2, 3)), np.zeros(3), np.ones(6), np.ones(7),
                  np.zeros((2, 8)), np.zeros((5, 3)), out)  # fmt: skip
    foot_kernel(v3, 0.2, np.ones((4, 3)), np.ones(3), np.zeros(2))
    displacement_kernel(v3, 0.2, np.ones((4, 3)), np.zeros(3))
    angle_kernel(v3, 0.2, np.ones((4, 3)), np.zeros(3))
