"""Energy accounting per HDU and per cycle, from what the controller senses and sends (filtered velocity, measured
pressures, valve commands).

Model P loss power (docs/model.md §2.6, the paper's model) uses the same functions as the offline tools and the
simulated rig's ground truth, fed with the Kalman-filtered piston velocity; its friction runs the LuGre ODE on that
velocity.
Beside it, from the measured chamber pressures: the hydraulic power delivered to the pistons, (p1·A1 − p2·A2)·v, and
the power drawn from the supply, p_s·q_s, with q_s the flow through the supply-side metering edge given by the valve
law (:func:`hil.leg.valve.supply_flow`, through the leg's supply line, whose drop at the flow is the pipe loss model
P counts) at the command the valves hold and the measured pressure of the chamber that edge feeds. What the rig
spends, not what a model of it would: a leg with more friction or damping holds higher pressures for the same
motion, and q_s follows them (docs/model.md §2.6, "Drawn from the supply").
The return flow's p_0 is not credited (p_s·q_s, not p_s·q_s − p_0·q_t): the return line's back-pressure is spent on
the way to the tank and no pump gets it back; the rig's ground truth counts the same (firmware_sim/plant.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from hil.cycle.cycle_kernels import energy_kernel
from hil.energy.friction import lugre_step_compiled
from hil.energy.hydraulics import hydraulic_loss_power, line_coefficients
from hil.energy.losses import friction_loss_power
from hil.leg.params import LEG, Leg
from hil.leg.valve import flow_gain, supply_flow

Array = NDArray[np.float64]


@dataclass
class EnergyTotals:
    valve: Array = field(default_factory=lambda: np.zeros(3))
    pipe: Array = field(default_factory=lambda: np.zeros(3))
    friction: Array = field(default_factory=lambda: np.zeros(3))
    piston: Array = field(default_factory=lambda: np.zeros(3))  # from measured pressures
    drawn: Array = field(default_factory=lambda: np.zeros(3))  # from the supply: valve law, commands, pressures

    @property
    def model_p(self) -> float:
        """Total model-P loss energy of the three HDUs, J."""
        return float(np.sum(self.valve + self.pipe + self.friction))

    @property
    def drawn_total(self) -> float:
        """Total hydraulic energy drawn from the supply by the three HDUs, J."""
        return float(np.sum(self.drawn))


# The flow-dependent losses are smooth functions of v alone: tabulated once from the energy model so a cycle pays
# microseconds, not the model's few hundred. Spacing 0.1 mm/s keeps the interpolation error below 1e-6 relative.
_TABLE_SPAN = 0.6  # m/s, beyond the no-load full-opening speed (+0.408 m/s)
_TABLE_POINTS = 12001
_lugre_step = lugre_step_compiled  # plain floats, compiled once (hil.energy.friction)


class EnergyAccountant:
    """Integrates the loss and hydraulic powers with the cycle's own period (rectangle rule). The step is one
    compiled call (:func:`hil.cycle.cycle_kernels.energy_kernel`); beyond the tables, the model in numpy.
    ``leg``: the service's leg (the valve constants and p_s of the drawn power, the loss model's parameters)."""

    def __init__(self, leg: Leg = LEG) -> None:
        self.leg = leg
        self.z = np.zeros(3)  # LuGre bristle state per HDU
        self._totals = np.zeros((5, 3))  # valve, pipe, friction, piston, drawn: EnergyTotals views its rows
        self.totals = EnergyTotals(*self._totals)
        self._power = np.zeros((5, 3))
        self.pressures_valid = True  # False once a cycle had to skip the measured-pressure terms
        self._v = np.linspace(-_TABLE_SPAN, _TABLE_SPAN, _TABLE_POINTS)
        self._valve, self._pipe = hydraulic_loss_power(self._v, leg)
        f, h = leg.friction, leg.hdu
        self._lugre = (f.v_s, f.F_c, f.F_s, f.sigma0, f.sigma1, f.sigma2)
        self._viscous = h.B_p if f.sigma2 == 0.0 else 0.0
        self._F_f = np.zeros(3)
        self._tables = np.stack([self._valve, self._pipe])
        self._lugre_k = np.array(self._lugre)
        self._hdu_k = np.array([h.A1, h.A2, self._viscous, flow_gain(h, leg.oil), h.K_xv, h.u_max, h.p_s])
        self._lines_k = line_coefficients(leg.lines, leg.oil)

    def _losses(self, v: Array, dt: float) -> tuple[Array, Array, Array]:
        if np.any(np.abs(v) > _TABLE_SPAN):
            p_valve, p_pipe = hydraulic_loss_power(v, self.leg)
        else:
            p_valve, p_pipe = np.interp(v, self._v, self._valve), np.interp(v, self._v, self._pipe)
        for i in range(3):
            self.z[i], self._F_f[i] = _lugre_step(self.z[i], v[i], dt, *self._lugre)
        return p_valve, p_pipe, friction_loss_power(v, self._F_f, self.leg)

    def drawn_power(self, u: Array, p1: Array, p2: Array) -> Array:
        """p_s·q_s per HDU, W: the supply's power at valve command u (V) and measured pressures (the numpy form)."""
        return self.leg.hdu.p_s * supply_flow(u, p1, p2, self.leg.hdu, self.leg.oil, self.leg.lines)

    def update(self, v: Array, p1: Array, p2: Array, u: Array, dt: float,
               pressures_ok: bool) -> dict[str, list[float]]:  # fmt: skip
        """Account one interval of length ``dt`` at filtered velocity ``v`` (3,), measured pressures p1, p2 and the
        valve command ``u`` (3, V) the valves held through it; returns the /energy record fields."""
        leg, tot = self.leg, self.totals
        if not pressures_ok:
            self.pressures_valid = False  # a failed pressure sensor: the measured terms are unknown, not zero
        power = self._power
        if dt > 0.0 and energy_kernel(v, p1, p2, u, float(dt), pressures_ok, self._v, self._tables, self.z,
                                      self._lugre_k, self._hdu_k, self._lines_k, self._totals, power):  # fmt: skip
            P, E = power.tolist(), self._totals.tolist()
            return {"p_valve": P[0], "p_pipe": P[1], "p_fric": P[2], "p_hyd_meas": P[3], "p_drawn": P[4],
                    "e_valve": E[0], "e_pipe": E[1], "e_fric": E[2], "e_hyd_meas": E[3], "e_drawn": E[4],
                    "pressures_valid": self.pressures_valid}  # fmt: skip
        if dt <= 0.0:  # nothing elapsed (the first frame): report the totals, no power
            v = np.zeros(3)
            dt = 0.0
            p_valve = p_pipe = p_fric = np.zeros(3)
        else:
            p_valve, p_pipe, p_fric = self._losses(v, dt)
        if pressures_ok:
            p_piston = (p1 * leg.hdu.A1 - p2 * leg.hdu.A2) * v
            p_drawn = self.drawn_power(u, p1, p2) if dt > 0.0 else np.zeros(3)
            tot.piston += p_piston * dt
            tot.drawn += p_drawn * dt
        else:
            # a failed pressure sensor: these terms are unknown, not zero; health says so
            p_piston = p_drawn = np.full(3, np.nan)
            self.pressures_valid = False
        tot.valve += p_valve * dt
        tot.pipe += p_pipe * dt
        tot.friction += p_fric * dt
        return {
            "p_valve": p_valve.tolist(), "p_pipe": p_pipe.tolist(), "p_fric": p_fric.tolist(),
            "p_hyd_meas": p_piston.tolist(), "p_drawn": p_drawn.tolist(),
            "e_valve": tot.valve.tolist(), "e_pipe": tot.pipe.tolist(), "e_fric": tot.friction.tolist(),
            "e_hyd_meas": tot.piston.tolist(), "e_drawn": tot.drawn.tolist(),
            "pressures_valid": self.pressures_valid,
        }  # fmt: skip
