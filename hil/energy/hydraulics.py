"""Flow-dependent hydraulic loss of one HDU (docs/model.md §2.6, paper Eqs. 36–38): model P's valve and pipe parts.

Velocities v are piston velocities ṡ in m/s (+ = extension), element-wise over any shape. The valve is model P's
fixed orifice A0 per metering edge; each flow path is a hose, one metering edge and one valve↔chamber passage.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hil.leg.params import LEG, Hdu, Leg, Oil, Pipe

Array = NDArray[np.float64]

RE_TURBULENT = 2300.0  # above it λ follows Blasius [A]; the leg's flows stay below 500


def chamber_flows(v: ArrayLike, hdu: Hdu = LEG.hdu) -> tuple[Array, Array]:
    """(q_in, q_out) in m³/s, both ≥ 0: supply → receiving chamber, emptying chamber → tank.

    Extending fills the cap side (A1) and empties the rod side (A2); retracting the reverse.
    """
    v = np.asarray(v, dtype=float)
    speed = np.abs(v)
    extending = v >= 0.0
    q_in = np.where(extending, hdu.A1, hdu.A2) * speed
    q_out = np.where(extending, hdu.A2, hdu.A1) * speed
    return q_in, q_out


def valve_pressure_drop(q: ArrayLike, hdu: Hdu = LEG.hdu, oil: Oil = LEG.oil) -> Array:
    """Eq. 36, one metering edge of fixed area A0: Δp = (ρ/2)^(1/(2m)) · (|q|/(C_q A0))^(1/m), Pa."""
    m = hdu.throttle_index
    return (oil.rho / 2.0) ** (1.0 / (2.0 * m)) * (np.abs(np.asarray(q, dtype=float)) / (hdu.C_q * hdu.A0)) ** (1.0 / m)


def reynolds_number(q: ArrayLike, pipe: Pipe, oil: Oil = LEG.oil) -> Array:
    """Re = |q|·d / (A_p·ν)."""
    return np.abs(np.asarray(q, dtype=float)) * pipe.d / (pipe.area * oil.nu)


def local_pressure_drop(q: ArrayLike, pipe: Pipe, oil: Oil = LEG.oil) -> Array:
    """Eq. 37: Δp = ζ·ρ·q² / (2 A_p²), Pa."""
    q = np.asarray(q, dtype=float)
    return pipe.zeta * oil.rho * q * q / (2.0 * pipe.area**2)


def along_pressure_drop(q: ArrayLike, pipe: Pipe, oil: Oil = LEG.oil) -> Array:
    """Eq. 38: Δp = λ(Re)·(L/d)·ρ q² / (2 A_p²), Pa, with λ = C/Re (Table 3) or Blasius 0.3164·Re^−0.25 above 2300.

    The laminar branch is written as C·μ·L·|q| / (2 d² A_p), which is the same law without dividing by Re at q = 0.
    """
    q = np.abs(np.asarray(q, dtype=float))
    laminar = pipe.lam_C * oil.mu * pipe.length * q / (2.0 * pipe.d**2 * pipe.area)
    re = reynolds_number(q, pipe, oil)
    blasius = (
        0.3164 * np.maximum(re, RE_TURBULENT) ** -0.25 * (pipe.length / pipe.d) * oil.rho * q * q / (2.0 * pipe.area**2)
    )
    return np.where(re < RE_TURBULENT, laminar, blasius)


def pipe_pressure_drop(q: ArrayLike, pipe: Pipe, oil: Oil = LEG.oil) -> Array:
    """Local plus along-path drop of one pipe segment, Pa."""
    return local_pressure_drop(q, pipe, oil) + along_pressure_drop(q, pipe, oil)


@dataclass(frozen=True)
class FlowPaths:
    """Flows (m³/s) and pressure drops (Pa) of the in-path and the out-path of one HDU, element-wise."""

    q_in: Array
    q_out: Array
    dp_hose_in: Array  # supply hose
    dp_valve_in: Array  # metering edge P→A (extending) or P→B (retracting)
    dp_passage_in: Array  # passage of the receiving chamber
    dp_passage_out: Array  # passage of the emptying chamber
    dp_valve_out: Array  # metering edge A→T or B→T
    dp_hose_out: Array  # return hose

    @property
    def valve_power(self) -> Array:
        """Σ Δp·q over the two metering edges, W."""
        return self.dp_valve_in * self.q_in + self.dp_valve_out * self.q_out

    @property
    def pipe_power(self) -> Array:
        """Σ Δp·q over hoses and passages, W."""
        in_path = (self.dp_hose_in + self.dp_passage_in) * self.q_in
        return in_path + (self.dp_passage_out + self.dp_hose_out) * self.q_out


def flow_paths(v: ArrayLike, leg: Leg = LEG) -> FlowPaths:
    """Both flow paths of one HDU at piston velocity v (m/s)."""
    v = np.asarray(v, dtype=float)
    q_in, q_out = chamber_flows(v, leg.hdu)
    lines, oil = leg.lines, leg.oil
    cap_in, rod_in = pipe_pressure_drop(q_in, lines.passage1, oil), pipe_pressure_drop(q_in, lines.passage2, oil)
    cap_out, rod_out = pipe_pressure_drop(q_out, lines.passage1, oil), pipe_pressure_drop(q_out, lines.passage2, oil)
    extending = v >= 0.0
    return FlowPaths(
        q_in=q_in,
        q_out=q_out,
        dp_hose_in=pipe_pressure_drop(q_in, lines.hose, oil),
        dp_valve_in=valve_pressure_drop(q_in, leg.hdu, oil),
        dp_passage_in=np.where(extending, cap_in, rod_in),
        dp_passage_out=np.where(extending, rod_out, cap_out),
        dp_valve_out=valve_pressure_drop(q_out, leg.hdu, oil),
        dp_hose_out=pipe_pressure_drop(q_out, lines.hose, oil),
    )


def hydraulic_loss_power(v: ArrayLike, leg: Leg = LEG) -> tuple[Array, Array]:
    """Model P's hydraulic loss power of one HDU split as (valve, pipe), W, element-wise in v."""
    paths = flow_paths(v, leg)
    return paths.valve_power, paths.pipe_power
