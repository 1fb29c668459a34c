"""The link masses and the piston friction from the force balance of each cylinder (docs/model.md §4.2, §4.4).

Per HDU i and sample k, with the rigid-body load of hil.leg.dynamics (τ = M θ̈ + C θ̇ + G, F_L = τ / J_s):

    p1·A1 − p2·A2 = m_t·ẍ + B_p·ẋ + F_f(ẋ; F_c, F_s) + Σ_j m_j·F_L,i(θ, θ̇, θ̈; unit mass on link j)

The load is linear in each link's mass (the centres of mass stay nominal), friction is LuGre's steady state
(hil.energy.friction.steady_state_friction) with v_s, σ0, σ1 nominal. The displacement is smoothed and
differentiated once and twice by a Savitzky-Golay filter over SMOOTH_S, and the pressure force by the same filter,
so that both sides see the same band. What separates what:
- masses from the posture: the gravity loads of the three links differ in how they vary over the tour's postures
  (the hip carries all three, the knee two, the ankle one); the inertial part adds little at these accelerations;
- B_p from speed (a force proportional to it), F_c from direction (a force that changes sign with it), F_s from
  slow sliding: F_f falls from F_s to F_c as the speed passes v_s (10 mm/s), so only samples below about 20 mm/s
  tell F_s from F_c;
- samples below V_MIN, or within a smoothing window of one, are left out: the piston is then sticking or
  reversing, the bristles are not in steady state and the friction force is anywhere within ±F_s.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np
from scipy.ndimage import minimum_filter1d
from scipy.signal import savgol_filter

from hil.energy.friction import steady_state_friction
from hil.identify.flow import END_MARGIN, P_MIN
from hil.identify.lsq import Fit, fit
from hil.identify.signals import Array, Signals
from hil.leg.drive import joint_angle, moment_arm, moment_arm_derivative
from hil.leg.dynamics import cylinder_load
from hil.leg.params import Leg, Masses

PARAMETERS = (("m1", "kg"), ("m2", "kg"), ("m3", "kg"), ("F_c", "N"), ("F_s", "N"), ("B_p", "N·s/m"))
SMOOTH_S = 0.07  # s, Savitzky-Golay window (7 samples at 100 Hz): the derivatives' noise against their lag
V_MIN = 2e-3  # m/s: slower, the piston may be sticking (the bristle deflection is then not F_f/σ0)
FORCE_SCALE = 100.0  # N, residual weight (the order of the loads)


def runs(step: Array) -> list[tuple[int, int]]:
    """(first, last + 1) of every run of consecutive usable intervals: samples first..last are contiguous."""
    edges = np.diff(np.concatenate([[0], step.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return [(int(a), int(b) + 1) for a, b in zip(starts, ends, strict=True)]


def smoothed(signals: Signals, leg: Leg) -> dict[str, Array]:
    """Per sample of the contiguous runs long enough to filter: x, ẋ, ẍ and the pressure force, smoothed, and
    the mask of samples the force balance may use (module doc); each (n, 3)."""
    dt = float(np.median(np.diff(signals.t)[signals.step[:-1]]))
    window = max(5, round(SMOOTH_S / dt) | 1)
    h = leg.hdu
    out = {name: [] for name in ("x", "v", "a", "F", "keep")}
    for a, b in runs(signals.step):
        if b - a < 2 * window:
            continue
        x = signals.x[a:b]
        force = signals.p1[a:b] * h.A1 - signals.p2[a:b] * h.A2
        for name, value in (("x", savgol_filter(x, window, 3, axis=0)),
                            ("v", savgol_filter(x, window, 3, deriv=1, delta=dt, axis=0)),
                            ("a", savgol_filter(x, window, 3, deriv=2, delta=dt, axis=0)),
                            ("F", savgol_filter(force, window, 3, axis=0))):  # fmt: skip
            out[name].append(value)
        slow = minimum_filter1d(np.abs(out["v"][-1]), window, axis=0) < V_MIN
        low = minimum_filter1d(np.minimum(signals.p1[a:b], signals.p2[a:b]), window, axis=0) < P_MIN
        ends = (x < END_MARGIN) | (x > leg.limits.stroke - END_MARGIN)
        keep = ~(slow | low | ends)
        keep[: window // 2] = keep[-(window // 2):] = False  # the filter's edges extrapolate
        out["keep"].append(keep)
    if not out["x"]:
        return {name: np.empty((0, 3)) for name in out}
    return {name: np.concatenate(values) for name, values in out.items()}


def fit_force(signals: Signals, leg: Leg, on_iteration: Callable[[], None] | None = None) -> Fit:
    """Least squares on the force balance of the three HDUs (module doc), from ``leg``'s values as the nominal."""
    d = smoothed(signals, leg)
    theta = joint_angle(d["x"] + leg.limits.L0, leg)
    J, H = moment_arm(theta, leg), moment_arm_derivative(theta, leg)
    omega = d["v"] / J
    alpha = (d["a"] - H * omega**2) / J
    # the load of a unit mass on each link in turn (the centres of mass nominal): the load is linear in the masses
    unit = [cylinder_load(theta, omega, alpha, leg=replace(leg, masses=Masses(m=tuple(float(i == j) for i in range(3)),
                                                                              c=leg.masses.c)))
            for j in range(3)]  # fmt: skip
    keep = d["keep"].T  # HDU-major: residuals in time order per HDU
    v, a, F = d["v"].T[keep], d["a"].T[keep], d["F"].T[keep]
    load = np.stack([u.T[keep] for u in unit])
    f = leg.friction
    names = [n for n, _ in PARAMETERS]
    nominal = np.array([*leg.masses.m, f.F_c, f.F_s, leg.hdu.B_p])
    m_t = leg.hdu.m_t

    def residual(theta_: Array) -> Array:
        m1, m2, m3, F_c, F_s, B_p = nominal * theta_
        F_f = steady_state_friction(v, replace(f, F_c=F_c, F_s=F_s))
        r = F - m_t * a - B_p * v - F_f - (m1 * load[0] + m2 * load[1] + m3 * load[2])
        return r / FORCE_SCALE

    return fit(residual, names, [unit_ for _, unit_ in PARAMETERS], nominal, on_iteration=on_iteration)
