"""The valve and chamber parameters from flow continuity (docs/model.md §4.2): the rated area A0, the supply
pressure p_s, the internal leakage C_ip and the oil's viscosity ν.

Per HDU and chamber, integrated over a control interval k → k + 1 (the command u_k held; T its length):

    chamber 1:  A1·Δx + T·C_ip·(p̄1 − p̄2) + V1/β_e·Δp1 = T·q1(u_k, p̄1, p̄2)
    chamber 2:  A2·Δx + T·C_ip·(p̄1 − p̄2) − V2/β_e·Δp2 = T·q2(u_k, p̄1, p̄2)

with q1, q2 the valve law itself (hil.leg.valve.valve_flows, each edge through its chamber's line), p̄ the mean of
the interval's end pressures and V1 = V_g1 + A1·x̄, V2 = V_g2 + A2·(L − x̄). The integral form needs no
differentiated signal: Δx is exact up to the sensor's noise. What separates what:
- A0 scales every metered flow; p_s only the supply edge's (P→A extending, P→B retracting), whose drop p_s − p
  varies with the load, while the return edge (B→T, A→T) sees p − p_0 with p_0 known: A0 from the return flow,
  p_s from the supply flow's dependence on the chamber pressure;
- C_ip is the flow at rest: in the holds the valve supplies only the leak across the piston, proportional to p1 − p2;
- ν is in the lines' laminar drop, which grows with the edge's own flow on the return edge as on the supply edge,
  where p_s shifts only the supply edge's drop at any flow and A0 scales every flow alike: the speeds separate it,
  weakly (a few per cent of the flow at speed). At 100 Hz the interval's error is of that order (ν read 6-11 %
  high on held-out rigs, +0.9 to +3.5 % at 200 Hz on most: docs/identify.md "The rate");
- β_e (the compressibility term, kept at the leg's value) is not fitted: fitted as well, on the nominal rig at
  100 Hz it came out 1.94 times nominal with a ±6 % interval, a model error (the pressures inside an interval
  are not resolved; p̄ is only their ends' mean), not information.
Only C_q·A0/√ρ enters the law, so A0 stands for the flow coefficient with C_q and ρ nominal. The residuals are
weighted by the flow of a full-speed piston over the interval, so the two chambers count alike. Intervals where a
chamber pressure is near zero (cavitation, not modelled) or a piston at a stroke end are left out.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from hil.identify.lsq import Fit, fit
from hil.identify.signals import Array, Signals
from hil.leg.params import Leg
from hil.leg.valve import valve_flows

PARAMETERS = (("A0", "m²"), ("p_s", "Pa"), ("C_ip", "m³/(s·Pa)"), ("nu", "m²/s"))
P_MIN = 1.0e5  # Pa: below it a chamber may be cavitating (the model has no cavitation)
END_MARGIN = 5e-4  # m kept clear of each stroke end (the end stops are not part of these equations)


def flow_intervals(signals: Signals, leg: Leg) -> dict[str, Array]:
    """The interval quantities of the equations (module doc), only the usable intervals, each (m, 3)."""
    k = np.flatnonzero(signals.step)
    T = (signals.t[k + 1] - signals.t[k])[:, None]
    x0, x1 = signals.x[k], signals.x[k + 1]
    p1a, p1b, p2a, p2b = signals.p1[k], signals.p1[k + 1], signals.p2[k], signals.p2[k + 1]
    keep = (np.minimum.reduce([p1a, p1b, p2a, p2b]) > P_MIN) \
        & (np.minimum(x0, x1) > END_MARGIN) & (np.maximum(x0, x1) < leg.limits.stroke - END_MARGIN)  # fmt: skip
    return {"T": np.broadcast_to(T, x0.shape), "dx": x1 - x0, "x": 0.5 * (x0 + x1), "p1": 0.5 * (p1a + p1b),
            "p2": 0.5 * (p2a + p2b), "dp1": p1b - p1a, "dp2": p2b - p2a, "u": signals.u[k], "keep": keep}


def leg_with(leg: Leg, values: dict[str, float]) -> Leg:
    """``leg`` with these HDU (and oil: ``nu``) fields replaced."""
    oil = {k: v for k, v in values.items() if k == "nu"}
    hdu = {k: v for k, v in values.items() if k != "nu"}
    return replace(leg, hdu=replace(leg.hdu, **hdu), oil=replace(leg.oil, **oil))


def fit_flow(signals: Signals, leg: Leg, on_iteration: Callable[[], None] | None = None) -> Fit:
    """Least squares on both chambers of the three HDUs (module doc), from ``leg``'s values as the nominal."""
    d = flow_intervals(signals, leg)
    keep = d["keep"].T  # HDU-major, so that the residuals run in time order per HDU (lsq's autocorrelation)
    T, dx, x, p1, p2, dp1, dp2, u = (d[n].T[keep] for n in ("T", "dx", "x", "p1", "p2", "dp1", "dp2", "u"))
    h = leg.hdu
    names = [n for n, _ in PARAMETERS]
    nominal = np.array([leg.oil.nu if n == "nu" else getattr(h, n) for n in names])
    scale = h.A1 * leg.limits.v_max * T  # m³: a full-speed piston's flow over the interval
    V1 = (h.V_g1 + h.V_d1 + h.A1 * x) / h.beta_e
    V2 = (h.V_g2 + h.V_d2 + h.A2 * (leg.limits.stroke - x)) / h.beta_e
    dp = p1 - p2

    def residual(theta: Array) -> Array:
        A0, p_s, C_ip, nu = nominal * theta
        q1, q2 = valve_flows(u, p1, p2, replace(h, A0=A0, p_s=p_s), replace(leg.oil, nu=nu), leg.lines)
        r1 = h.A1 * dx + T * C_ip * dp + V1 * dp1 - T * q1
        r2 = h.A2 * dx + T * C_ip * dp - V2 * dp2 - T * q2
        return np.concatenate([r1 / scale, r2 / scale])

    return fit(residual, names, [unit for _, unit in PARAMETERS], nominal, on_iteration=on_iteration)
