"""The estimator's and the servo's tuning, apart from their compiled kernels.

``hil.service.config`` reads these sections; keeping them here means reading a configuration imports no compiler
stack (numba, filterpy, scipy): `hil run` says a wrong CAN channel within a second of starting (minutes of import
in the VM guest, docs/rig.md) instead of after the whole service is loaded. The modules that use them
(:mod:`hil.cycle.estimator`, :mod:`hil.cycle.servo`) say what each figure means.
"""

from __future__ import annotations

from dataclasses import dataclass

from hil.leg.params import LEG


@dataclass(frozen=True)
class EstimatorSettings:
    """Tuning of one HDU filter. Units: m, m/s, m/s², s."""

    quantum: float = 1.25e-6  # displacement LSB; the lead passes the CAN database's scale (one source)
    noise_sigma: float = 2.0e-6  # sensor noise on top of quantisation
    accel_sigma: float = LEG.limits.a_max  # process noise: expected acceleration
    gate: float = 25.0  # NIS threshold (5 σ): false rejections ~6e-7 per sample
    reinit_after: int = 5  # consecutive rejections that mean "a real jump"
    max_age_s: float = 0.005  # older accepted measurement -> stale
    v_sigma0: float = LEG.limits.v_max  # initial velocity uncertainty
    # "counter": each displacement frame at its sampling time, from its counter and the sender's learnt schedule
    # (hil.cycle.frame_clock; by arrival until that is learnt or when the sender keeps no schedule); "arrival":
    # always by arrival
    timing: str = "counter"

    @property
    def measurement_variance(self) -> float:
        """R = q²/12 + σ_n²: uniform quantisation error plus white sensor noise."""
        return self.quantum**2 / 12.0 + self.noise_sigma**2


@dataclass(frozen=True)
class ServoGains:
    """Gains of the servo law (same for the three HDUs); :mod:`hil.cycle.servo` gives the reasons for the defaults."""

    kp: float = 8.0  # 1/s position error → velocity demand
    kv: float = 0.0  # velocity error gain (dimensionless)
    ki: float = 100.0  # 1/s² integral of position error
    ff: float = 1.0  # velocity feed-forward weight
    dp_floor: float = 5.0e5  # Pa smallest drop the valve inversion divides by
    i_max: float = 0.01  # m/s largest integrator contribution (anti-windup clamp)
    position_margin: float = 0.5e-3  # m kept clear of each stroke end
    # adapted flow gain θ̂ per HDU and flow direction (hil.cycle.servo gives the argument for the rate and bounds)
    adapt_rate: float = 40.0  # 1/s, how fast θ̂ follows the measured flow (normalised gradient); 0: no adaptation
    adapt_coupling: float = 0.5  # of each step also taken by the other direction's θ̂ (a common valve or supply error)
    adapt_speed: float = 0.01  # m/s, normalising speed: commands much slower than it teach θ̂ little
    gain_min: float = 0.3  # projection bounds of θ̂ (the rig's valve flow over the nominal law's)
    gain_max: float = 2.0
    offset_rate: float = 50.0  # 1/s, how fast d̂ follows what the flow gain does not explain
    leak_rate: float = 20.0  # 1/s, how fast κ̂ (the rig's internal leakage over the nominal C_ip) follows
    leak_max: float = 10.0  # projection bound of κ̂ (0..leak_max)
    offset_max: float = 0.02  # m/s, projection bound of the adapted velocity offset d̂ (leakage, disturbance flow)
