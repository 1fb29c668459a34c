"""Energy-loss power of the HDUs (docs/model.md §2.6): model P (paper-faithful) and model S (load-aware), a tabulated
steady-state stage power for the DP, and the energy of a sampled joint trajectory.

Power is in W, energy in J. Velocities are piston velocities ṡ in m/s, element-wise over any shape (usually
(..., 3) for hip, knee, ankle; all three HDUs share one parameter set).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hil.energy.friction import lugre_friction, steady_state_friction
from hil.energy.hydraulics import chamber_flows, hydraulic_loss_power
from hil.leg.drive import hdu_length, hdu_velocity
from hil.leg.dynamics import cylinder_load
from hil.leg.params import LEG, Leg, LuGre

Array = NDArray[np.float64]

LOSS_KINDS = ("valve", "pipe", "friction")


@dataclass(frozen=True)
class LossPower:
    """Model P loss power split by kind, W, each the shape of the velocities."""

    valve: Array
    pipe: Array
    friction: Array

    @property
    def total(self) -> Array:
        return self.valve + self.pipe + self.friction


def friction_loss_power(v: ArrayLike, F_f: ArrayLike, leg: Leg = LEG, friction: LuGre | None = None) -> Array:
    """F_f·v, plus B_p·v² when the LuGre set carries no viscous term (σ2 = 0), so viscosity is counted once.

    The plausible set has σ2 = 0 and puts the viscous friction into B_p (Table 6); the printed set has its own σ2
    and then B_p is not added (this reproduces both friction columns of docs/model.md §5.6).
    """
    friction = leg.friction if friction is None else friction
    v = np.asarray(v, dtype=float)
    power = np.asarray(F_f, dtype=float) * v
    if friction.sigma2 == 0.0:
        power = power + leg.hdu.B_p * v * v
    return power


def model_p_power(
    v: ArrayLike, F_f: ArrayLike | None = None, leg: Leg = LEG, friction: LuGre | None = None
) -> LossPower:
    """Model P loss power per HDU: valve and pipe (Σ Δp·q) and friction.

    F_f is the friction force in N (e.g. from the LuGre ODE); None uses the steady-state F_ss(v), as the DP does.
    """
    friction = leg.friction if friction is None else friction
    v = np.asarray(v, dtype=float)
    valve, pipe = hydraulic_loss_power(v, leg)
    F_f = steady_state_friction(v, friction) if F_f is None else F_f
    return LossPower(valve=valve, pipe=pipe, friction=friction_loss_power(v, F_f, leg, friction))


def model_s_power(v: ArrayLike, F_L: ArrayLike = 0.0, leg: Leg = LEG) -> Array:
    """Model S per HDU: P_S = p_s·q_in − p_0·q_out − F_L·v, W (hydraulic power drawn minus power into the load).

    F_L is the cylinder load in N, + when the HDU must push (``hil.leg.dynamics.cylinder_load``).
    """
    v = np.asarray(v, dtype=float)
    q_in, q_out = chamber_flows(v, leg.hdu)
    return leg.hdu.p_s * q_in - leg.hdu.p_0 * q_out - np.asarray(F_L, dtype=float) * v


class StagePower:
    """Steady-state power P(v) of one HDU tabulated on a uniform velocity grid, for the DP's stage cost.

    ``StagePower()(v)`` is model P with F_ss, linearly interpolated (the grid holds v = 0, where P has its kink).
    ``StagePower("S")(v, F_L)`` is model S: the table holds the no-load part p_s q_in − p_0 q_out and the load term
    −F_L·v, which depends on the pose and not only on v, is added exactly from the caller's F_L.
    Velocities outside ±v_span are evaluated exactly, so the table never clips.
    """

    def __init__(
        self,
        model: Literal["P", "S"] = "P",
        leg: Leg = LEG,
        friction: LuGre | None = None,
        v_span: float | None = None,
        n: int = 4001,
    ) -> None:
        if model not in ("P", "S"):
            raise ValueError(f"StagePower model must be 'P' or 'S', got {model!r}")
        if n < 3 or n % 2 == 0:
            raise ValueError(f"StagePower needs an odd grid size n ≥ 3 (so that v = 0 is a node), got {n}")
        self.model = model
        self.leg = leg
        self.friction = leg.friction if friction is None else friction
        self.v_span = 2.0 * leg.limits.v_max if v_span is None else float(v_span)
        if not self.v_span > 0.0:
            raise ValueError(f"StagePower v_span must be > 0 m/s, got {v_span!r}")
        half = n // 2
        self.dv = self.v_span / half
        self.velocity = np.arange(-half, half + 1) * self.dv
        self.power = self.exact(self.velocity)

    def exact(self, v: ArrayLike) -> Array:
        """The tabulated function itself (model P total, or model S without load), W."""
        if self.model == "P":
            return model_p_power(v, leg=self.leg, friction=self.friction).total
        return model_s_power(v, 0.0, self.leg)

    def kernel_args(self) -> tuple[Array, float, float]:
        """(P table, v_lo, dv): the table as the compiled kernels read it (hil.dp.recursion._power)."""
        return np.ascontiguousarray(self.power), float(self.velocity[0]), float(self.dv)

    def __call__(self, v: ArrayLike, F_L: ArrayLike | None = None) -> Array:
        """P(v) in W, same shape as v; for model S, F_L (N, broadcast to v) adds −F_L·v."""
        v = np.asarray(v, dtype=float)
        x = (v + self.v_span) / self.dv
        i = np.clip(np.floor(x), 0, self.velocity.size - 2).astype(np.intp)
        frac = x - i
        p = self.power[i] + frac * (self.power[i + 1] - self.power[i])
        outside = np.abs(v) > self.v_span
        if np.any(outside):
            p = np.where(outside, self.exact(np.where(outside, v, 0.0)), p)
        if F_L is not None:
            if self.model != "S":
                raise ValueError("a load F_L only enters model S; model P has no load term")
            p = p - np.asarray(F_L, dtype=float) * v
        return p


@dataclass(frozen=True)
class EnergyReport:
    """Energy of a sampled joint trajectory: series (N, 3) per sample and HDU (hip, knee, ankle), energies in J.

    ``energy_P[kind]`` is (3,) per HDU for kind in ``LOSS_KINDS``; ``energy_S`` is (3,) per HDU.
    """

    t: Array  # (N,) s
    hdu_velocity: Array  # (N, 3) m/s
    friction_force: Array  # (N, 3) N, LuGre
    load_force: Array  # (N, 3) N, the F_L used by model S
    power_P: LossPower  # (N, 3) W each
    power_S: Array  # (N, 3) W
    energy_P: dict[str, Array]
    energy_S: Array

    @property
    def E_P(self) -> float:
        """Model P total loss energy, J."""
        return float(sum(e.sum() for e in self.energy_P.values()))

    @property
    def E_S(self) -> float:
        """Model S total energy, J."""
        return float(self.energy_S.sum())

    @property
    def energy_P_hdu(self) -> Array:
        """Model P energy per HDU (3,), J."""
        return sum(self.energy_P.values(), np.zeros(3))


def trajectory_energy(
    t: ArrayLike,
    theta: ArrayLike,
    leg: Leg = LEG,
    friction: LuGre | None = None,
    F_L: ArrayLike | None = None,
    theta_dot: ArrayLike | None = None,
) -> EnergyReport:
    """Model P and model S energies of a joint trajectory sampled at times t (N,), theta (N, 3) rad.

    HDU velocities are J_s·θ̇ when theta_dot (N, 3) is given, else second-order finite differences of the HDU
    lengths over the samples (``np.gradient``). Friction comes from the LuGre ODE with z = 0 at t[0], each step
    holding the velocity of the sample it ends on (``lugre_friction``). F_L defaults to the swing gravity load
    ``cylinder_load(theta)``. Powers are integrated with the trapezoid rule over the samples.
    """
    friction = leg.friction if friction is None else friction
    t = np.asarray(t, dtype=float)
    theta = np.asarray(theta, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"trajectory_energy needs t of shape (N,) with N ≥ 2 samples, got shape {t.shape}")
    if theta.shape != (t.size, 3):
        raise ValueError(f"theta must have shape (N, 3) = ({t.size}, 3) matching t, got {theta.shape}")
    if not np.all(np.diff(t) > 0.0):
        raise ValueError("sample times t must be strictly increasing")
    if not np.all(np.isfinite(theta)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(theta), axis=1))[0])
        raise ValueError(f"theta has non-finite samples (first at index {bad}, t = {t[bad]:g} s): IK infeasible there?")
    if theta_dot is None:
        v = np.gradient(hdu_length(theta, leg), t, axis=0)
    else:
        theta_dot = np.asarray(theta_dot, dtype=float)
        if theta_dot.shape != theta.shape:
            raise ValueError(f"theta_dot must have the shape of theta {theta.shape}, got {theta_dot.shape}")
        v = hdu_velocity(theta, theta_dot, leg)
    load = cylinder_load(theta, leg=leg) if F_L is None else np.broadcast_to(np.asarray(F_L, dtype=float), v.shape)
    F_f = lugre_friction(v, np.diff(t), friction)
    power_P = model_p_power(v, F_f, leg, friction)
    power_S = model_s_power(v, load, leg)
    energy_P = {kind: np.trapezoid(getattr(power_P, kind), t, axis=0) for kind in LOSS_KINDS}
    return EnergyReport(
        t=t,
        hdu_velocity=v,
        friction_force=F_f,
        load_force=np.asarray(load),
        power_P=power_P,
        power_S=power_S,
        energy_P=energy_P,
        energy_S=np.trapezoid(power_S, t, axis=0),
    )
