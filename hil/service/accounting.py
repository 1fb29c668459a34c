"""Energy accounting per HDU and per cycle, from what the controller senses (filtered velocity, measured pressures).

Model P loss power (docs/model.md §2.6, the paper's model) uses the same functions as the offline tools and the
simulated rig's ground truth, fed with the Kalman-filtered piston velocity; its friction runs the LuGre ODE on that
velocity.
Beside it: the hydraulic power delivered to the pistons by the measured chamber pressures, (p1·A1 − p2·A2)·v, and the
power drawn from the supply, p_s·q_in − p_0·q_out, with flows from the velocity.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from hil.energy.friction import lugre_step_compiled
from hil.energy.hydraulics import chamber_flows, hydraulic_loss_power
from hil.energy.losses import friction_loss_power
from hil.leg.params import LEG, Leg
from hil.service.cycle_kernels import energy_kernel

Array = NDArray[np.float64]


@dataclass
class EnergyTotals:
    valve: Array = field(default_factory=lambda: np.zeros(3))
    pipe: Array = field(default_factory=lambda: np.zeros(3))
    friction: Array = field(default_factory=lambda: np.zeros(3))
    piston: Array = field(default_factory=lambda: np.zeros(3))  # from measured pressures
    supply: Array = field(default_factory=lambda: np.zeros(3))

    @property
    def model_p(self) -> float:
        """Total model-P loss energy of the three HDUs, J."""
        return float(np.sum(self.valve + self.pipe + self.friction))


# The flow-dependent losses are smooth functions of v alone: tabulated once from the energy model so a cycle pays
# microseconds, not the model's few hundred. Spacing 0.1 mm/s keeps the interpolation error below 1e-6 relative.
_TABLE_SPAN = 0.6  # m/s, beyond the no-load full-opening speed (+0.408 m/s)
_TABLE_POINTS = 12001
_lugre_step = lugre_step_compiled  # plain floats, compiled once (hil.energy.friction)


class EnergyAccountant:
    """Integrates the loss and hydraulic powers with the cycle's own period (rectangle rule). The step is one
    compiled call (:func:`hil.service.cycle_kernels.energy_kernel`); beyond the tables, the model in numpy."""

    def __init__(self, leg: Leg = LEG) -> None:
        self.leg = leg
        self.z = np.zeros(3)  # LuGre bristle state per HDU
        self._totals = np.zeros((5, 3))  # valve, pipe, friction, piston, supply: EnergyTotals views its rows
        self.totals = EnergyTotals(*self._totals)
        self._power = np.zeros((5, 3))
        self.pressures_valid = True  # False once a cycle had to skip the measured-pressure terms
        self._v = np.linspace(-_TABLE_SPAN, _TABLE_SPAN, _TABLE_POINTS)
        self._valve, self._pipe = hydraulic_loss_power(self._v, leg)
        self._supply = self._supply_power(self._v)
        f = leg.friction
        self._lugre = (f.v_s, f.F_c, f.F_s, f.sigma0, f.sigma1, f.sigma2)
        self._viscous = leg.hdu.B_p if f.sigma2 == 0.0 else 0.0
        self._F_f = np.zeros(3)
        self._tables = np.stack([self._valve, self._pipe, self._supply])
        self._lugre_k = np.array(self._lugre)
        self._hdu_k = np.array([leg.hdu.A1, leg.hdu.A2, self._viscous])

    def _supply_power(self, v: Array) -> Array:
        q_in, q_out = chamber_flows(v, self.leg.hdu)
        return self.leg.hdu.p_s * q_in - self.leg.hdu.p_0 * q_out

    def _losses(self, v: Array, dt: float) -> tuple[Array, Array, Array, Array]:
        if np.any(np.abs(v) > _TABLE_SPAN):
            p_valve, p_pipe = hydraulic_loss_power(v, self.leg)
            p_supply = self._supply_power(v)
        else:
            p_valve, p_pipe = np.interp(v, self._v, self._valve), np.interp(v, self._v, self._pipe)
            p_supply = np.interp(v, self._v, self._supply)
        for i in range(3):
            self.z[i], self._F_f[i] = _lugre_step(self.z[i], v[i], dt, *self._lugre)
        return p_valve, p_pipe, friction_loss_power(v, self._F_f, self.leg), p_supply

    def update(self, v: Array, p1: Array, p2: Array, dt: float, pressures_ok: bool) -> dict[str, list[float]]:
        """Account one cycle of length ``dt`` at filtered velocity ``v`` (3,); returns the /energy record fields."""
        leg, tot = self.leg, self.totals
        if not pressures_ok:
            self.pressures_valid = False  # a failed pressure sensor: the piston term is unknown, not zero
        power = self._power
        if dt > 0.0 and energy_kernel(v, p1, p2, float(dt), pressures_ok, self._v, self._tables, self.z,
                                      self._lugre_k, self._hdu_k, self._totals, power):  # fmt: skip
            P, E = power.tolist(), self._totals.tolist()
            return {"p_valve": P[0], "p_pipe": P[1], "p_fric": P[2], "p_hyd_meas": P[3], "p_supply": P[4],
                    "e_valve": E[0], "e_pipe": E[1], "e_fric": E[2], "e_hyd_meas": E[3], "e_supply": E[4],
                    "pressures_valid": self.pressures_valid}  # fmt: skip
        if dt <= 0.0:  # nothing elapsed (the first frame): report the totals, no power
            v = np.zeros(3)
            dt = 0.0
            p_valve = p_pipe = p_fric = p_supply = np.zeros(3)
        else:
            p_valve, p_pipe, p_fric, p_supply = self._losses(v, dt)
        if pressures_ok:
            p_piston = (p1 * leg.hdu.A1 - p2 * leg.hdu.A2) * v
            tot.piston += p_piston * dt
        else:
            # a failed pressure sensor: this term is unknown, not zero; health says so
            p_piston = np.full(3, np.nan)
            self.pressures_valid = False
        tot.valve += p_valve * dt
        tot.pipe += p_pipe * dt
        tot.friction += p_fric * dt
        tot.supply += p_supply * dt
        return {
            "p_valve": p_valve.tolist(), "p_pipe": p_pipe.tolist(), "p_fric": p_fric.tolist(),
            "p_hyd_meas": p_piston.tolist(), "p_supply": p_supply.tolist(),
            "e_valve": tot.valve.tolist(), "e_pipe": tot.pipe.tolist(), "e_fric": tot.friction.tolist(),
            "e_hyd_meas": tot.piston.tolist(), "e_supply": tot.supply.tolist(),
            "pressures_valid": self.pressures_valid,
        }  # fmt: skip
