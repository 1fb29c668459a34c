"""The simulated rig's physics: the 3-link leg driven by three valve-controlled asymmetric cylinders (docs/model.md §4).

One ODE over the full coupled state, written once (:func:`plant_rhs`) as plain scalar/array arithmetic so that
``numba.njit`` compiles it; the fixed-step RK4 loop (:func:`rk4_advance`) runs compiled, and the stiff reference
(scipy Radau) calls the very same function. State vector ``y`` (``N_STATE`` floats):

    θ (3) | θ̇ (3) | p1 (3) | p2 (3) | z (3, LuGre bristle) | x_v (3, spool) | E_drawn (3, ∫ p_s q_s dt)

Rigid coupling: the joints *are* the piston states, x_i = s_i(θ_i) − L0, v_i = J_s,i θ̇_i. Per HDU

    F_i = p1 A1 − p2 A2 − B_p v − K x − F_f + F_stop,      τ_i = J_s,i F_i
    (M(θ) + diag(m_t J_s²)) θ̈ = τ − m_t J_s H_s θ̇² − C(θ, θ̇)θ̇ − G(θ)

(the m_t J_s H_s θ̇² term is the piston's own centripetal part: its acceleration is J_s θ̈ + H_s θ̇²).
Hydraulics, valve and LuGre as docs/model.md §4.2; each metering edge has its chamber's line in series (supply or
return hose and the valve↔chamber passage, model P's pipes and oil: hil.leg.valve.valve_flow_kernel), so the valve
sees the supply less the supply line's drop at its flow, and the chamber pressures depend on the oil's viscosity.
Modelling choices (see docs/firmware-sim.md):
- no cavitation or relief model: a pressure at 0 or at ``hdu.p_max`` may not move further out (its rate is
  zeroed there, and RK4 clips each step);
- end stops outside [0, L]: F_stop = −k_s·penetration − c_s·v (``hdu.k_stop``, ``hdu.c_stop``);
- a detached leg (link masses and gravity 0) leaves each piston with only m_t: the single-HDU bench mode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numba
import numpy as np
from numpy.typing import NDArray

from hil.energy.friction import lugre_rate_kernel
from hil.energy.hydraulics import line_coefficients
from hil.leg.drive import drive_constants, drive_kernel
from hil.leg.dynamics import chain_constants, coriolis_kernel, cylinder_load, gravity_kernel, mass_matrix_kernel
from hil.leg.params import GRAVITY, LEG, Leg, Masses
from hil.leg.valve import flow_gain, valve_flow_kernel

Array = NDArray[np.float64]

# state layout
THETA, OMEGA, P1, P2, Z, XV, E_DRAWN = 0, 3, 6, 9, 12, 15, 18
N_STATE = 21

# scalar parameter vector layout (one HDU parameter set shared by the three HDUs)
(
    I_KQ, I_PS, I_P0, I_A1, I_A2, I_V1, I_V2, I_L, I_L0, I_MT, I_BETA, I_K, I_BP, I_CIP, I_CEP, I_KXV, I_UMAX,
    I_WV, I_VALVE_DYN, I_KS, I_CS, I_PMAX, I_G, I_VS, I_FC, I_FS, I_S0, I_S1, I_S2, I_LINE1,
) = range(30)  # fmt: skip
I_LINE2 = I_LINE1 + 8  # each chamber's line: the 8 coefficients of hil.energy.hydraulics.line_coefficients
N_PARAM = I_LINE2 + 8

STEP = 20e-6
"""s, default RK4 step: 7× below the smallest RK4 stability limit of docs/model.md §4.3 (147 µs) and 1.6× below the
end-stop contact of the bare piston (c_s/m_t = 8.8e4 s⁻¹ → 32 µs). See docs/firmware-sim.md for the figures."""
MAX_STEP = 1e-4  # s, the coarsest step a PlantConfig accepts: below the stability limit of the full leg

_jit = numba.njit(cache=True, fastmath=False)  # cached: a firmware-sim start costs seconds, not 10+ s of compiling
_drive = _jit(drive_kernel)
_valve = _jit(valve_flow_kernel)
_lugre_rate = _jit(lugre_rate_kernel)
_mass = _jit(mass_matrix_kernel)
_coriolis = _jit(coriolis_kernel)
_gravity = _jit(gravity_kernel)


@dataclass(frozen=True)
class PlantConfig:
    """What the plant simulates: the leg parameters and the rig's mode."""

    leg: Leg = LEG
    detached: bool = False  # single-HDU bench mode: no links, no gravity, each piston carries only m_t
    valve_dynamics: bool = False  # first-order spool lag at hdu.valve_bandwidth instead of a static valve
    gravity: float = GRAVITY
    step: float = STEP

    def __post_init__(self) -> None:
        if not 0.0 < self.step <= MAX_STEP:
            raise ValueError(f"plant step must be in (0, {MAX_STEP * 1e6:g} µs] for RK4 stability "
                             f"(docs/model.md §4.3), got {self.step!r}")

    @property
    def effective_leg(self) -> Leg:
        return replace(self.leg, masses=Masses(m=(0.0, 0.0, 0.0), c=self.leg.masses.c)) if self.detached else self.leg

    @property
    def effective_gravity(self) -> float:
        return 0.0 if self.detached else self.gravity


DEFAULT_PLANT = PlantConfig()


def plant_arrays(config: PlantConfig = DEFAULT_PLANT) -> tuple[Array, Array]:
    """(P, D): the scalar parameter vector and the (7, 3) per-joint constants (a, b, κ, σ, lengths, m, c)."""
    leg = config.effective_leg
    h, f = leg.hdu, leg.friction
    P = np.zeros(N_PARAM)
    P[I_KQ], P[I_PS], P[I_P0] = flow_gain(h, leg.oil), h.p_s, h.p_0
    P[I_A1], P[I_A2] = h.A1, h.A2
    P[I_V1], P[I_V2] = h.V_g1 + h.V_d1, h.V_g2 + h.V_d2
    P[I_L], P[I_L0] = leg.limits.stroke, leg.limits.L0
    P[I_MT], P[I_BETA], P[I_K], P[I_BP] = h.m_t, h.beta_e, h.K, h.B_p
    P[I_CIP], P[I_CEP], P[I_KXV], P[I_UMAX] = h.C_ip, h.C_ep, h.K_xv, h.u_max
    P[I_WV], P[I_VALVE_DYN] = h.valve_bandwidth, 1.0 if config.valve_dynamics else 0.0
    P[I_KS], P[I_CS], P[I_PMAX] = h.k_stop, h.c_stop, h.p_max
    P[I_G] = config.effective_gravity
    P[I_VS], P[I_FC], P[I_FS], P[I_S0], P[I_S1], P[I_S2] = f.v_s, f.F_c, f.F_s, f.sigma0, f.sigma1, f.sigma2
    P[I_LINE1:N_PARAM] = line_coefficients(leg.lines, leg.oil).ravel()
    D = np.vstack([*drive_constants(leg), *chain_constants(leg)]).astype(np.float64)
    return P, np.ascontiguousarray(D)


def spool_target(u: float, P: Array) -> float:
    """K_xv·sat(u), m."""
    u_max = P[I_UMAX]
    return P[I_KXV] * min(max(u, -u_max), u_max)


def hdu_forces(y: Array, P: Array, D: Array, out: Array) -> None:
    """Per-HDU rows (x, v, F_f, ż, F_stop, J_s, H_s) into out (7, 3) from the state: the RHS and the truth
    recorder share it, so the friction and stop forces are computed in one place."""
    for i in range(3):
        s, J, H = _drive(y[THETA + i], D[0, i], D[1, i], D[2, i], D[3, i])
        x = s - P[I_L0]
        v = J * y[OMEGA + i]
        z_dot, F_f = _lugre_rate(y[Z + i], v, P[I_VS], P[I_FC], P[I_FS], P[I_S0], P[I_S1], P[I_S2])
        if x < 0.0:
            F_stop = -P[I_KS] * x - P[I_CS] * v
        elif x > P[I_L]:
            F_stop = -P[I_KS] * (x - P[I_L]) - P[I_CS] * v
        else:
            F_stop = 0.0
        out[0, i], out[1, i], out[2, i], out[3, i], out[4, i], out[5, i], out[6, i] = x, v, F_f, z_dot, F_stop, J, H


def plant_rhs(y: Array, u: Array, P: Array, D: Array, dy: Array, work: Array) -> None:
    """dy = f(y, u): the coupled leg + 3 HDU ODE (module docstring). u: valve commands (V), held by the caller.

    ``work`` is a (7, 3) scratch array (no allocation in the inner loop beyond the dynamics kernels' results).
    """
    A1, A2, beta, p_s, p_0, p_max = P[I_A1], P[I_A2], P[I_BETA], P[I_PS], P[I_P0], P[I_PMAX]
    hdu_forces(y, P, D, work)
    theta = y[THETA : THETA + 3]
    omega = y[OMEGA : OMEGA + 3]
    M = _mass(theta, D[4], D[5], D[6])
    Cw = _coriolis(theta, omega, D[4], D[5], D[6])
    G = _gravity(theta, D[4], D[5], D[6], P[I_G])
    for i in range(3):
        x, v, F_f, z_dot, F_stop = work[0, i], work[1, i], work[2, i], work[3, i], work[4, i]
        J, H = work[5, i], work[6, i]
        p1, p2 = y[P1 + i], y[P2 + i]
        target = spool_target(u[i], P)
        if P[I_VALVE_DYN] > 0.0:
            x_v = y[XV + i]
            dy[XV + i] = P[I_WV] * (target - x_v)
        else:
            x_v = target
            dy[XV + i] = 0.0
        # each edge through its chamber's line (hose and passage): the valve sees p_s less the supply line's drop
        q1, q2 = _valve(x_v, p1, p2, P[I_KQ], p_s, p_0, P[I_LINE1:I_LINE2], P[I_LINE2:N_PARAM])
        # V stays positive even deep in an end stop (penetration is µm at k_s = 1e8 N/m)
        V1 = max(P[I_V1] + A1 * x, 0.1 * P[I_V1])
        V2 = max(P[I_V2] + A2 * (P[I_L] - x), 0.1 * P[I_V2])
        leak = P[I_CIP] * (p1 - p2)
        dp1 = beta / V1 * (q1 - A1 * v - leak - P[I_CEP] * p1)
        dp2 = beta / V2 * (-q2 + A2 * v + leak - P[I_CEP] * p2)
        # no cavitation / relief model: a pressure at a bound stays there until its rate turns inward
        if (p1 <= 0.0 and dp1 < 0.0) or (p1 >= p_max and dp1 > 0.0):
            dp1 = 0.0
        if (p2 <= 0.0 and dp2 < 0.0) or (p2 >= p_max and dp2 > 0.0):
            dp2 = 0.0
        dy[P1 + i], dy[P2 + i], dy[Z + i] = dp1, dp2, z_dot
        # the energy drawn from the supply, p_s·q_s, through the supply-side edge (x_v ≥ 0: P→A; x_v < 0: P→B). The
        # return flow at p_0 is not credited: its back-pressure is spent in the return line on the way to the tank,
        # and no pump gets it back (docs/model.md §2.6, the service's accounting counts the same)
        q_s = q1 if x_v >= 0.0 else -q2
        dy[E_DRAWN + i] = p_s * q_s
        F = p1 * A1 - p2 * A2 - P[I_BP] * v - P[I_K] * x - F_f + F_stop
        # reuse row 0 of work as the joint-space right-hand side
        work[0, i] = J * F - P[I_MT] * J * H * omega[i] ** 2 - Cw[i] - G[i]
        M[i, i] += P[I_MT] * J * J
        dy[THETA + i] = omega[i]
    _solve3(M, work[0], dy[OMEGA : OMEGA + 3])


def _solve3(M: Array, b: Array, x: Array) -> None:
    """x = M⁻¹ b for a 3×3 matrix by cofactors (no LAPACK call in the 200 k/s inner loop)."""
    m00, m01, m02 = M[0, 0], M[0, 1], M[0, 2]
    m10, m11, m12 = M[1, 0], M[1, 1], M[1, 2]
    m20, m21, m22 = M[2, 0], M[2, 1], M[2, 2]
    i00, i01, i02 = m11 * m22 - m12 * m21, m02 * m21 - m01 * m22, m01 * m12 - m02 * m11
    i10, i11, i12 = m12 * m20 - m10 * m22, m00 * m22 - m02 * m20, m02 * m10 - m00 * m12
    i20, i21, i22 = m10 * m21 - m11 * m20, m01 * m20 - m00 * m21, m00 * m11 - m01 * m10
    inv_det = 1.0 / (m00 * i00 + m01 * i10 + m02 * i20)
    b0, b1, b2 = b[0], b[1], b[2]
    x[0] = (i00 * b0 + i01 * b1 + i02 * b2) * inv_det
    x[1] = (i10 * b0 + i11 * b1 + i12 * b2) * inv_det
    x[2] = (i20 * b0 + i21 * b1 + i22 * b2) * inv_det


def rk4_advance(y: Array, u: Array, P: Array, D: Array, h: float, n: int) -> None:
    """n fixed RK4 steps of length h in place, u held (zero-order hold); pressures clipped to [0, p_max]."""
    work = np.empty((7, 3))
    k1 = np.empty_like(y)
    k2 = np.empty_like(y)
    k3 = np.empty_like(y)
    k4 = np.empty_like(y)
    tmp = np.empty_like(y)
    m = y.size
    for _ in range(n):
        plant_rhs(y, u, P, D, k1, work)
        for j in range(m):
            tmp[j] = y[j] + 0.5 * h * k1[j]
        plant_rhs(tmp, u, P, D, k2, work)
        for j in range(m):
            tmp[j] = y[j] + 0.5 * h * k2[j]
        plant_rhs(tmp, u, P, D, k3, work)
        for j in range(m):
            tmp[j] = y[j] + h * k3[j]
        plant_rhs(tmp, u, P, D, k4, work)
        for j in range(m):
            y[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        for j in range(P1, Z):
            y[j] = min(max(y[j], 0.0), P[I_PMAX])


spool_target = _jit(spool_target)
hdu_forces_jit = _jit(hdu_forces)
_solve3 = _jit(_solve3)
plant_rhs_jit = _jit(plant_rhs)
# nogil: the integration releases the interpreter lock, so a rig thread beside the controller (hil demo) runs on the
# other core instead of taking turns with the control cycle
rk4_advance_jit = numba.njit(cache=True, fastmath=False, nogil=True)(rk4_advance)
# the names the kernels call resolve at compile time to the compiled versions above
hdu_forces = hdu_forces_jit
plant_rhs = plant_rhs_jit


def reference_rhs(P: Array, D: Array, command: object) -> object:
    """f(t, y) for ``scipy.integrate.solve_ivp``: the same compiled RHS, with u = command(t, y) (a callable)."""

    work = np.empty((7, 3))

    def f(t: float, y: Array) -> Array:
        dy = np.empty_like(y)
        plant_rhs_jit(np.ascontiguousarray(y), np.asarray(command(t, y), dtype=float), P, D, dy, work)  # type: ignore[operator]
        return dy

    return f


def equilibrium_pressures(F: Array, leg: Leg = LEG) -> tuple[Array, Array]:
    """(p1, p2) at rest with a null valve carrying HDU force F (N, + = pushing).

    A critically centred valve at null leaves the pressure level undetermined; this picks the level the valve
    itself settles to for a vanishing extension, (p_s − p1)/A1² = (p2 − p_0)/A2², so a first command moves the
    piston without a pressure transient. With p1 A1 − p2 A2 = F.
    """
    h = leg.hdu
    F = np.asarray(F, dtype=float)
    r = (h.A2 / h.A1) ** 2  # p2 − p_0 = r (p_s − p1)
    # p1 A1 − (p_0 + r (p_s − p1)) A2 = F
    p1 = (F + h.p_0 * h.A2 + r * h.p_s * h.A2) / (h.A1 + r * h.A2)
    p2 = h.p_0 + r * (h.p_s - p1)
    return np.clip(p1, 0.0, h.p_max), np.clip(p2, 0.0, h.p_max)


def initial_state(theta: Array, config: PlantConfig = DEFAULT_PLANT) -> Array:
    """A state at rest in pose θ, pressures holding the static load (gravity), null spool, zero bristles."""
    leg = config.effective_leg
    theta = np.asarray(theta, dtype=float)
    y = np.zeros(N_STATE)
    y[THETA : THETA + 3] = theta
    F = cylinder_load(theta, leg=leg) * (config.effective_gravity / GRAVITY)
    y[P1 : P1 + 3], y[P2 : P2 + 3] = equilibrium_pressures(F, leg)
    return y


@dataclass
class PlantState:
    """A readable view of one state vector."""

    t: float
    theta: Array
    theta_dot: Array
    x: Array  # piston displacement s − L0, m
    v: Array  # piston velocity, m/s
    p1: Array
    p2: Array
    F_f: Array  # LuGre friction force, N
    x_v: Array  # spool position, m (the static valve's value under the last command)
    E_drawn: Array  # ∫ p_s q_s dt per HDU (energy drawn from the supply), J


class Plant:
    """The coupled plant as an object driven by time: set the valve commands, advance, read the true state."""

    def __init__(self, theta0: Array, config: PlantConfig = DEFAULT_PLANT) -> None:
        self.config = config
        self.P, self.D = plant_arrays(config)
        self.y = initial_state(theta0, config)
        self.u = np.zeros(3)
        self.steps = 0  # time is counted in whole steps so that it never drifts
        self._hf = np.empty((7, 3))
        # compile now (numba is lazy), not inside the first real-time period: a zero-step call changes nothing
        rk4_advance_jit(self.y, self.u, self.P, self.D, config.step, 0)
        hdu_forces_jit(self.y, self.P, self.D, self._hf)

    def set_command(self, u: Array) -> None:
        """Valve commands in V (saturated inside at ±u_max), held until the next call."""
        self.u = np.asarray(u, dtype=float).copy()
        if not self.P[I_VALVE_DYN]:
            for i in range(3):
                self.y[XV + i] = spool_target(float(self.u[i]), self.P)

    def advance_to(self, t: float) -> None:
        """Integrate to time t (s) in whole steps; a remainder below one step is carried to the next call."""
        n = math.floor(t / self.config.step + 1e-9) - self.steps
        if n > 0:
            rk4_advance_jit(self.y, self.u, self.P, self.D, self.config.step, n)
            self.steps += n

    @property
    def t(self) -> float:
        """Simulated time, s."""
        return self.steps * self.config.step

    def state(self) -> PlantState:
        hdu_forces_jit(self.y, self.P, self.D, self._hf)
        y = self.y
        return PlantState(
            t=self.t,
            theta=y[THETA : THETA + 3].copy(),
            theta_dot=y[OMEGA : OMEGA + 3].copy(),
            x=self._hf[0].copy(),
            v=self._hf[1].copy(),
            p1=y[P1 : P1 + 3].copy(),
            p2=y[P2 : P2 + 3].copy(),
            F_f=self._hf[2].copy(),
            x_v=y[XV : XV + 3].copy(),
            E_drawn=y[E_DRAWN : E_DRAWN + 3].copy(),
        )
