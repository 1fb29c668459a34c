"""Servo law of the three HDUs: position loop with velocity feed-forward through the inverted valve flow law.

Per HDU and cycle (arrays of 3, SI):

    v* = ff·v_ref + Kp·(x_ref − x̂) + Kv·(v_ref − v̂) + I,      I ← I + Ki·(x_ref − x̂)·dt  (|I| ≤ i_max)
    u  = valve_command_for_flow(g, p1, p2),  g = (v* − d̂ + κ̂·λ)/θ̂±   (hil/leg/valve.py, the plant's law inverted)

The inversion makes the valve deliver q1 = A1·v* through P→A (extension) or −q2 = A2·|v*| through P→B (retraction)
at the *measured* supply-side drop p_s − p1 or p_s − p2, floored at ``dp_floor``; so area asymmetry and load pressure
are compensated and the loop sees the piston as a near-ideal integrator ẋ ≈ v*. With failed pressure sensors the
no-load steady-state pressures (:func:`nominal_pressures`) stand in. The command saturates at ±u_max.

Gain choice (linear analysis). With the valve inverted, the open loop from x_ref to x is Kp/s times the hydraulic
resonance ω_h²/(s² + 2ζ_h ω_h s + ω_h²) times the one-period delay of the sampled loop.
- Hydraulic limit: the gain margin of an integrator + resonance is 2ζ_h ω_h / Kp. The worst case is the valve at
  null (no flow-pressure damping) and the heaviest reflected mass, where only the viscous term damps:
  ζ_h = B_p/(2·m·ω_h), hence 2ζ_h ω_h = B_p/m. With docs/model.md §4.3-4.4 (knee, m = 149.4 kg, ω_h,min = 379 rad/s)
  that is 2000/149.4 = 13.4 s⁻¹; hip (52.1 kg) 38 s⁻¹; ankle (7.9 kg) 253 s⁻¹. An open valve adds damping.
- Sampling limit: x_{k+1} = x_k + Kp·T·(x_ref − x_{k−1}) is stable only for Kp·T < 1 and well damped (real poles)
  for Kp·T ≤ 0.25. At 1 kHz that allows 250 s⁻¹, far above the hydraulic limit; at 5 Hz it allows only 1.25 s⁻¹, so
  the configuration refuses Kp ≥ rate (``hil.service.config``).
- Default Kp = 8 s⁻¹: gain margin 1.7 (4.5 dB) on the knee in its worst case. Tracking relies on the feed-forward
  (ff = 1): a 10 % flow-model error at v_max = 0.1 m/s leaves 0.01/8 = 1.3 mm of lag. Default Ki = 100 s⁻²
  removes that lag and the creep under gravity load through the internal leakage: with Kp = 8 the PI zero sits at
  12.5 rad/s, well below the hydraulic modes (≥ 60 Hz). In closed loop with the simulated rig it cuts the peak foot
  error on the Table-8 example from 1.8 % to 0.28 % of travel (tests/test_closed_loop.py). Kv defaults to 0: v̂
  from the filter lags.

Adaptation (the rig is not the model). A rig's valves, pump setting and seals differ from the nominal leg: a 30 %
smaller rated area or an 8 MPa supply took the Table-8 peak error to 4-5 % of travel with the nominal law alone. The
piston is modelled as ẋ = θ±·g + d − κ·λ: the valve delivers θ± times what the nominal law says for the command
(θ+ extending, θ− retracting; the rated area, the supply pressure the inversion believes, the discharge
coefficient), λ = C_ip·(p1 − p2)/A is the nominal internal leakage across the piston at the measured pressures over
the area the command meters (0 without trusted pressures) and κ the rig's leakage over it (worn seals: it changes
with the load, which a constant offset follows only at its rate), and d is what remains, over the piston area (a
disturbance flow). Per HDU, θ̂±, κ̂ and d̂ are estimated from what the last commands delivered (indirect
adaptive robust control, after Yao): with g the nominal-law velocity of the commands sent (the mean of the last two,
when they opened the same edge), λ theirs likewise, ε = (x̂_k − x̂_{k−2})/2T − (v*_{k−1} + v*_{k−2})/2 (the
measured mean velocity over the last two periods against the one the commands were to give), a normalised gradient
step

    θ̂± ← Proj[gain_min, gain_max](θ̂± + γ_θ·T·ε·g/N),   the other direction's θ̂ takes c times the step;
    d̂  ← Proj[±offset_max](d̂ + γ_d·T·ε·s²/N),   κ̂ ← Proj[0, leak_max](κ̂ − γ_κ·T·ε·r²·λ/N)

with N = g² + s² + r²λ² (s = adapt_speed, r = s over the leakage speed at p1 − p2 = p_s), so fast commands teach
the gain, slow ones the offset, and the load's changes tell the leakage from the offset (κ̂ starts at 1: the
nominal leakage is compensated from the first command). λ is low-passed (LEAK_FILTER_S): flow that followed the
measured pressures at once undid the damping that leakage lends the hydraulic resonance, and at 1 kHz the loop then
excited it (the knee's cap side reached 11.6 MPa in the approach, an over-pressure fault). Each step removes at
most γT ≤ ADAPT_STEP_MAX of the prediction error (a normalised gradient step is a contraction for γT < 2; the
coupling below makes the gain matrix [[1, c], [c, 1]], positive definite for c < 1, so it stays a gradient step);
it is frozen when one of the two commands saturated or was not finite (it did not deliver g), and forgotten with
the integrator whenever commands stop (inactive, fault): a re-armed leg starts from the nominal valve and leakage.
Why the margins hold. θ̂ enters the loop only as the inverse of the valve it measures, so the loop gain from x_ref
to x is Kp·θ/θ̂: Kp as argued above once θ̂ = θ, and in between it moves from Kp·θ (the nominal law on this rig,
which the gain margin must carry anyway) towards Kp, because θ̂ starts at 1 and is estimated from velocity, not from
the position error: the adaptation is not a loop around e, it adds no integrator to the position loop. The
bounds keep it so when the data mislead (a stuck reading, a blocked valve): θ/θ̂ ≤ 1/gain_min on a leg whose valve
is nominal, and the faults that detect those cases (motion mismatch, following error) act on the position error and
the readings, which the adaptation does not see. Two periods, not one: learnt from a single period, the
adaptation coupled with the loop's fastest (period-2) mode, and a rig at 12 MPa fell into a period-2 oscillation
at 100 Hz once γ_θ reached 35 s⁻¹ (the Kalman gate then ended it in stale_feedback); over two periods that ripple
cancels out of ε, and 60 s⁻¹ (γT capped at 0.5) ran clean. The rates: γ_θ = 40 s⁻¹ and γ_d = 50 s⁻¹ converge
within a fraction of a pass of the path (the approach to its start already teaches the gain of the direction it
moves in); at 100 Hz γT = 0.4, 0.5; at 1 kHz 0.04, 0.05, each step then averaging over the hydraulic transient.
The coupling c = 0.5 lets one direction's step start the other's, as a rated-area or supply error scales both.
The leakage term (γ_κ = 20 s⁻¹) brought the weak, heavy, leaky corner's gait from 1.03 % to 0.97 % of travel.
The mismatch campaign (hil.sim.mismatch, RELIABILITY.md) measures all of it over issue 22's ranges.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from hil.cycle.cycle_kernels import servo_kernel
from hil.cycle.tuning import ServoGains
from hil.leg.params import LEG, Hdu, Leg, Limits, Lines, Oil
from hil.leg.valve import flow_gain, valve_command_for_flow, valve_lines

Array = NDArray[np.float64]

LEAK_FILTER_S = 0.02
"""s, time constant of the leakage speed λ the inversion compensates (the load changes slower, the resonance faster)."""

ADAPT_STEP_MAX = 0.5
"""Largest fraction of a flow-gain error that one cycle corrects (γ·T, capped): a gradient step of 2 or more
would overshoot and grow; at the paper's 5 Hz the configured rate would ask for 8."""


@dataclass(frozen=True)
class Setpoint:
    """HDU-space setpoints of one cycle, (3,) each: piston displacement x_p (m), velocity (m/s), acceleration."""

    position: Array
    velocity: Array
    acceleration: Array


@dataclass(frozen=True)
class ServoOutput:
    u: Array  # (3,) V valve commands, within ±u_max, always finite
    v_star: Array  # (3,) m/s demanded piston velocity
    integral: Array  # (3,) m/s integrator state after this cycle
    saturated: NDArray[np.bool_]  # (3,) command hit ±u_max
    finite: bool  # False when some input was NaN/inf: those commands were set to 0
    flow_gain: Array = field(default_factory=lambda: np.ones((2, 3)))  # (2, 3) θ̂ after this cycle: extend, retract
    offset: Array = field(default_factory=lambda: np.zeros(3))  # (3,) m/s adapted velocity offset d̂
    leakage: Array = field(default_factory=lambda: np.ones(3))  # (3,) κ̂: the rig's internal leakage over C_ip
    last: Array = field(default_factory=lambda: np.full((8, 3), np.nan))  # (8, 3) what the next cycle learns from


def nominal_pressures(hdu: Hdu = LEG.hdu) -> tuple[tuple[float, float], tuple[float, float]]:
    """No-load steady-state (p1, p2) while extending and while retracting, in Pa.

    From flow continuity through the two metering edges and the force balance p1·A1 = p2·A2 (r = A1/A2):
    extending p1 = (p_s + r²·p_0)/(1 + r³), p2 = r·p1; retracting p2 = r·(r²·p_s + p_0)/(1 + r³), p1 = p2/r.
    Used when the pressure sensors are flagged failed. Independent of the valve opening.
    """
    r = hdu.A1 / hdu.A2
    p1_ext = (hdu.p_s + r * r * hdu.p_0) / (1.0 + r**3)
    p2_ret = r * (r * r * hdu.p_s + hdu.p_0) / (1.0 + r**3)
    return (p1_ext, r * p1_ext), (p2_ret / r, p2_ret)


def hydraulic_natural_frequency(x_p: float, m: float, hdu: Hdu = LEG.hdu, stroke: float = LEG.limits.stroke) -> float:
    """ω_h = sqrt(β_e/m·(A1²/V1 + A2²/V2)) in rad/s at piston position x_p with moving mass m (docs/model.md §4.3)."""
    V1 = hdu.V_g1 + hdu.V_d1 + hdu.A1 * x_p
    V2 = hdu.V_g2 + hdu.V_d2 + hdu.A2 * (stroke - x_p)
    return math.sqrt(hdu.beta_e / m * (hdu.A1**2 / V1 + hdu.A2**2 / V2))


def hydraulic_gain_limit(m: float, hdu: Hdu = LEG.hdu) -> float:
    """Largest Kp (1/s) with gain margin 1 at the valve null: 2ζ_h·ω_h = B_p/m (see module docstring)."""
    return hdu.B_p / m


def limit_setpoint(sp: Setpoint, limits: Limits = LEG.limits, margin: float = ServoGains.position_margin) -> Setpoint:
    """Clip to the stroke [margin, stroke − margin], |v| ≤ v_max, |a| ≤ a_max; no motion pushing into a clipped end.
    Non-finite entries stay non-finite (the servo law and the lifecycle report them)."""
    lo, hi = margin, limits.stroke - margin
    # np.minimum(np.maximum(·)) is np.clip (NaN stays NaN) without its dispatch: a few µs per call on (3,) arrays
    x = np.minimum(np.maximum(sp.position, lo), hi)
    v = np.minimum(np.maximum(sp.velocity, -limits.v_max), limits.v_max)
    a = np.minimum(np.maximum(sp.acceleration, -limits.a_max), limits.a_max)
    outward = ((x >= hi) & (v > 0.0)) | ((x <= lo) & (v < 0.0))
    v = np.where(outward, 0.0, v)
    a = np.where(outward, 0.0, a)
    return Setpoint(x, v, a)


def no_command() -> Array:
    """The servo's memory of the last two commands when there is none to learn from: (8, 3) NaN (rows g, x̂, v*, λ
    of the last cycle, each followed by the same of the cycle before)."""
    return np.full((8, 3), np.nan)


def servo_law(
    gains: ServoGains,
    sp: Setpoint,
    x_hat: Array,
    v_hat: Array,
    p1: Array,
    p2: Array,
    pressures_ok: NDArray[np.bool_],
    integral: Array,
    dt: float,
    hdu: Hdu = LEG.hdu,
    oil: Oil = LEG.oil,
    flow_gain: Array | None = None,
    offset: Array | None = None,
    last: Array | None = None,
    leakage: Array | None = None,
    lines: Lines | None = LEG.lines,
) -> ServoOutput:
    """Valve commands for one cycle (pure). ``sp`` should already be limited (:func:`limit_setpoint`);
    ``pressures_ok[i]`` False makes HDU i use :func:`nominal_pressures`. Last cycle's state: ``integral``,
    ``flow_gain`` (2, 3: θ̂ of extension and of retraction; None: all 1, the nominal valve), ``offset`` (3: d̂;
    None: 0), ``leakage`` (3: κ̂; None: 1, the nominal leakage) and ``last`` (8, 3: of the last cycle and the one
    before, the nominal-law velocity g of the command sent, NaN where it teaches nothing; x̂; the velocity v* it was
    meant to give; the leakage speed λ; None: no command before this one)."""
    theta = np.ones((2, 3)) if flow_gain is None else np.array(flow_gain, dtype=float)
    d = np.zeros(3) if offset is None else np.array(offset, dtype=float)
    kappa = np.ones(3) if leakage is None else np.array(leakage, dtype=float)
    cols = np.arange(3)
    before = no_command() if last is None else last
    if gains.adapt_rate != 0.0:  # what the valve delivered for the last commands (module docstring)
        g1, g2, _, x2, meant1, meant2, lam1, lam2 = before
        # over the last two periods: a period-2 ripple (the loop's fastest mode) cancels out of what is learnt
        g0 = np.where((g1 >= 0.0) == (g2 >= 0.0), 0.5 * (g1 + g2), np.nan)
        lam = 0.5 * (lam1 + lam2)
        eps = (x_hat - x2) / (2.0 * dt) - 0.5 * (meant1 + meant2)
        s2 = gains.adapt_speed**2
        r2 = (gains.adapt_speed / (hdu.C_ip * hdu.p_s / hdu.A1)) ** 2
        normalised = eps / (g0 * g0 + s2 + r2 * lam * lam)
        learn = np.isfinite(normalised)
        normalised = np.where(learn, normalised, 0.0)
        rate = min(gains.adapt_rate * dt, ADAPT_STEP_MAX) * normalised
        row = np.where(g0 >= 0.0, 0, 1)
        step = rate * np.where(learn, g0, 0.0)
        for r, share in ((row, 1.0), (1 - row, gains.adapt_coupling)):  # this direction's gain, then the other's
            moved = np.minimum(np.maximum(theta[r, cols] + share * step, gains.gain_min), gains.gain_max)
            theta[r, cols] = np.where(learn, moved, theta[r, cols])
        d = np.minimum(np.maximum(d + min(gains.offset_rate * dt, ADAPT_STEP_MAX) * normalised * s2,
                                  -gains.offset_max), gains.offset_max)  # fmt: skip
        kappa = np.minimum(np.maximum(kappa - min(gains.leak_rate * dt, ADAPT_STEP_MAX) * normalised * r2
                                      * np.where(learn, lam, 0.0), 0.0), gains.leak_max)  # fmt: skip
    e = sp.position - x_hat
    v_star = gains.ff * sp.velocity + gains.kp * e + gains.kv * (sp.velocity - v_hat) + integral
    (p1_ext, p2_ext), (p1_ret, p2_ret) = nominal_pressures(hdu)
    # the valve must deliver v* − d̂ plus the leakage κ̂·λ; the nominal law asked for g = that/θ̂ of its direction
    q = v_star - d
    ext = q >= 0.0
    lam_now = hdu.C_ip * (p1 - p2) / np.where(ext, hdu.A1, hdu.A2)
    lam_now = np.where(pressures_ok & np.isfinite(lam_now), lam_now, 0.0)  # no leakage term without pressures
    # low-passed: flow that follows the measured pressures at once would undo the leakage's damping of the
    # hydraulic resonance (≥ 60 Hz), which a 1 kHz loop then excites
    lam_now = np.where(np.isfinite(before[6]), before[6] + min(dt / LEAK_FILTER_S, 1.0) * (lam_now - before[6]),
                       lam_now)  # fmt: skip
    p1 = np.where(pressures_ok, p1, np.where(ext, p1_ext, p1_ret))
    p2 = np.where(pressures_ok, p2, np.where(ext, p2_ext, p2_ret))
    q = q + kappa * lam_now
    ext = q >= 0.0
    g = q / np.where(ext, theta[0], theta[1])
    u = valve_command_for_flow(g, p1, p2, hdu, oil, gains.dp_floor, lines)
    finite = np.isfinite(u)
    all_finite = bool(finite.all())
    if not all_finite:
        u = np.where(finite, u, 0.0)
    saturated = np.abs(u) >= hdu.u_max
    # a saturated or failed command does not deliver g: the next cycle learns nothing from it
    memory = np.stack([np.where(saturated | ~finite, np.nan, g), before[0], x_hat, before[2], v_star, before[4],
                       lam_now, before[6]])  # fmt: skip
    # conditional integration: freeze while the valve is saturated in the direction the error asks for
    if gains.ki != 0.0:
        winding = saturated & (np.sign(e) == np.sign(u))
        step = np.where(winding | ~np.isfinite(e), 0.0, gains.ki * e * dt)
        integral = np.minimum(np.maximum(integral + step, -gains.i_max), gains.i_max)
    return ServoOutput(u=u, v_star=v_star, integral=integral, saturated=saturated, finite=all_finite,
                       flow_gain=theta, offset=d, last=memory, leakage=kappa)


class LegServo:
    """The servo law with its integrator state, for the three HDUs of a leg: :func:`limit_setpoint` and
    :func:`servo_law` in one compiled call (:func:`hil.cycle.cycle_kernels.servo_kernel`, held to them by the
    tests). ``adapt`` False: the nominal law alone, as before the adaptation (no learning, no leakage term: κ̂ = 0),
    for rates too low to learn from (hil.cycle.controller.ADAPT_MIN_RATE_HZ)."""

    def __init__(self, gains: ServoGains = ServoGains(), leg: Leg = LEG, adapt: bool = True) -> None:
        if not adapt:
            gains = replace(gains, adapt_rate=0.0, offset_rate=0.0, leak_rate=0.0)
        self.gains = gains
        self.leg = leg
        self._kappa0 = 1.0 if adapt else 0.0  # κ̂ at start: the nominal leakage compensated, or none
        self.integral = np.zeros(3)
        self.flow_gain = np.ones((2, 3))
        self.offset = np.zeros(3)
        self.leakage = np.full(3, self._kappa0)
        self.last = no_command()
        g, h, lim = gains, leg.hdu, leg.limits
        (p1_ext, p2_ext), (p1_ret, p2_ret) = nominal_pressures(h)
        self._gains = np.array([g.kp, g.kv, g.ki, g.ff, g.dp_floor, g.i_max, g.position_margin, g.adapt_rate,
                                g.adapt_speed, g.gain_min, g.gain_max, g.offset_max, ADAPT_STEP_MAX, g.adapt_coupling,
                                g.offset_rate, g.leak_rate, g.leak_max, LEAK_FILTER_S])  # fmt: skip
        self._hdu = np.array([lim.stroke, lim.v_max, h.A1, h.A2, h.p_s, flow_gain(h, leg.oil), h.K_xv, h.u_max,
                              p1_ext, p2_ext, p1_ret, p2_ret, h.C_ip,
                              *valve_lines(leg.lines, leg.oil).ravel()])  # fmt: skip
        self._out = np.zeros((16, 3))

    def kernel_arrays(self) -> tuple[Array, ...]:
        """The state (updated in place), constants and output :func:`servo_kernel` takes after its inputs (for the
        control cycle's one compiled call, hil.cycle.cycle_call)."""
        return (self.integral, self.flow_gain, self.offset, self.leakage, self.last, self._gains, self._hdu,
                self._out)  # fmt: skip

    @property
    def kernel_out(self) -> Array:
        """The last compiled step's output rows (servo_kernel's ``out``: u, v*, integral, saturated, ...)."""
        return self._out

    def reset(self) -> None:
        """Forget the integrator and the adapted values (call whenever commands stop: inactive, fault)."""
        self.integral = np.zeros(3)
        self.flow_gain = np.ones((2, 3))
        self.offset = np.zeros(3)
        self.leakage = np.full(3, self._kappa0)
        self.last = no_command()

    def forget_commands(self) -> None:
        """Learn nothing from the commands sent so far, keep what was learnt: the adaptation compares the motion over
        the last two periods with what their commands asked for, which holds only over regular periods (a cycle that
        came late or after skipped deadlines would read as a flow-gain error)."""
        self.last = no_command()

    def command(
        self,
        sp: Setpoint,
        x_hat: Array,
        v_hat: Array,
        p1: Array,
        p2: Array,
        pressures_ok: NDArray[np.bool_],
        dt: float,
    ) -> ServoOutput:
        """Limit the setpoint to the HDU limits, run the law, keep the integrator and the adapted flow gains."""
        out = self._out
        finite = servo_kernel(sp.position, sp.velocity, x_hat, v_hat, p1, p2, pressures_ok, self.integral,
                              self.flow_gain, self.offset, self.leakage, self.last, float(dt), self._gains,
                              self._hdu, out)  # fmt: skip
        self.integral = out[2].copy()
        self.flow_gain = out[4:6].copy()
        self.offset = out[6].copy()
        self.leakage = out[7].copy()
        self.last = out[8:16].copy()
        return ServoOutput(u=out[0].copy(), v_star=out[1].copy(), integral=self.integral, saturated=out[3] > 0.0,
                           finite=finite, flow_gain=self.flow_gain, offset=self.offset,
                           last=self.last, leakage=self.leakage)  # fmt: skip


def measure(cycles: int = 20000) -> dict[str, float]:
    """Per-cycle cost (µs) of :meth:`LegServo.command` (limits + law + inversion) for three HDUs."""
    rng = np.random.default_rng(0)
    servo = LegServo(ServoGains(ki=5.0))
    x = rng.uniform(0.0, 0.07, (cycles, 3))
    v = rng.uniform(-0.1, 0.1, (cycles, 3))
    p = rng.uniform(1e6, 9e6, (cycles, 2, 3))
    ok = np.ones(3, dtype=bool)
    zeros = np.zeros(3)
    costs = np.empty(cycles)
    for k in range(cycles):
        t0 = time.perf_counter()
        servo.command(Setpoint(x[k], v[k], zeros), x[k - 1], v[k - 1], p[k, 0], p[k, 1], ok, 1e-3)
        costs[k] = time.perf_counter() - t0
    costs *= 1e6
    return {"servo_leg_command_us_median": float(np.median(costs)), "servo_leg_command_us_p99": float(
        np.percentile(costs, 99))}


if __name__ == "__main__":
    for key, value in measure().items():
        print(f"{key}: {value:.1f}")
