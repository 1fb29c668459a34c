"""Least squares with intervals and an identifiability test: the one fitting routine of hil.identify.

Parameters are fitted as factors θ_j = value_j / nominal_j (all near 1, so one scale serves every unit), with
``scipy.optimize.least_squares`` (trust-region reflective, bounded to [MIN_FACTOR, MAX_FACTOR]). At the optimum:

    s² = Σr² / (m − p),   cov = s²·(JᵀJ)⁻¹ · κ,   95 % interval = value ± 1.96·sqrt(cov_jj)

where κ = (1 + ρ)/(1 − ρ) corrects for residuals that are not independent: ρ is the residuals' lag-one
autocorrelation along time (consecutive control cycles share model errors; with ρ = 0.9 the samples carry a
nineteenth of the information that m independent ones would).

What the data cannot separate. After a fit, a parameter is left at its nominal value when its relative 95 %
half-width exceeds MAX_RELATIVE_INTERVAL, or when it is correlated beyond MAX_CORRELATION with another free one
(then the one of the two with the wider interval goes). One such parameter is fixed at a time, the worst first,
and the fit is repeated on the rest until every free parameter passes: a direction the data cannot see is not
spread over its neighbours (a parameter that cannot be separated from another leaves the other to carry both:
the reason says so). A parameter left nominal for its wide interval is itself uncertain (PRIOR_FACTOR, ±50 %):
the others' optimum moves with it, so their covariance gains S·σ²·Sᵀ with S = (JᵀJ)⁻¹Jᵀ·J_fixed, the
sensitivity of their optimum to it. Without that, m2 left nominal on a 6 s Table-8 demo log moved m3 49 % off
the truth with a ±7 % interval; with it, the neighbours' intervals widen past the limit and they are left
nominal too (the force balance of one line determines none of its parameters; the flow balance all three).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

Array = NDArray[np.float64]

Z95 = 1.959964  # two-sided 95 % quantile of the normal distribution
MIN_FACTOR, MAX_FACTOR = 0.05, 20.0  # bounds of value/nominal: a physical parameter stays positive
MAX_RELATIVE_INTERVAL = 0.25  # a 95 % half-width beyond 25 % of the value: not determined by these data
MAX_CORRELATION = 0.99
NULL_EIGENVALUE = 1e-12  # of JᵀJ, relative to its largest: a direction no equation sees
PRIOR_FACTOR = 0.5  # a parameter left nominal may be off by ±50 % (1 σ): issue 22's ranges reach ×0.5 and ×2
FIXED_STEP = 1e-4  # finite-difference step of a fixed factor


@dataclass(frozen=True)
class Estimate:
    """One parameter: its fitted ``value`` with the 95 % ``half_width`` (same unit), or, when ``identified`` is
    False, its ``nominal`` value kept and ``reason`` saying why."""

    name: str
    unit: str
    nominal: float
    value: float
    half_width: float
    identified: bool
    reason: str = ""

    @property
    def interval(self) -> tuple[float, float]:
        return (self.value - self.half_width, self.value + self.half_width)

    def as_dict(self) -> dict[str, object]:
        return {"name": self.name, "unit": self.unit, "nominal": self.nominal, "value": self.value,
                "ci95": list(self.interval) if self.identified else None, "identified": self.identified,
                "reason": self.reason}  # fmt: skip


@dataclass(frozen=True)
class Fit:
    """The estimates of one set of equations, and what the fit saw."""

    estimates: tuple[Estimate, ...]
    residuals: int  # equations used
    rms: float  # of the weighted residuals at the optimum
    condition: float  # of JᵀJ over the parameters left free (in factors)
    evaluations: int


Residual = Callable[[Array], Array]
"""Weighted residuals (m,) from the factors of *all* parameters (p,)."""


def _autocorrelation(r: Array) -> float:
    r = r - r.mean()
    denom = float(r @ r)
    return 0.0 if denom == 0.0 else float(np.clip((r[1:] @ r[:-1]) / denom, 0.0, 0.99))


def fit(residual: Residual, names: Sequence[str], units: Sequence[str], nominal: Sequence[float],
        on_iteration: Callable[[], None] | None = None) -> Fit:  # fmt: skip
    """Fit every parameter, then fix the ones the data cannot separate (module doc). ``residual`` returns its
    residuals in time order per signal (the autocorrelation is taken along that order)."""
    p = len(names)
    free = np.ones(p, dtype=bool)
    fixed_reason: dict[int, str] = {}
    undetermined: set[int] = set()  # fixed for a wide interval: its prior spreads into the others'
    evaluations = 0
    while True:
        idx = np.flatnonzero(free)
        if len(idx) == 0:  # nothing left free: every parameter nominal
            result, r, JtJ, sd = None, residual(np.ones(p)), np.eye(1), np.zeros(0)
            break

        def sub(theta_free: Array, idx: Array = idx) -> Array:
            theta = np.ones(p)
            theta[idx] = theta_free
            return residual(theta)

        result = least_squares(sub, np.ones(len(idx)), bounds=(MIN_FACTOR, MAX_FACTOR), x_scale=1.0,
                               callback=(lambda _: on_iteration()) if on_iteration else None)  # fmt: skip
        evaluations += result.nfev
        r, J = result.fun, result.jac
        s2 = float(r @ r) / max(len(r) - len(idx), 1)
        rho = _autocorrelation(r)
        JtJ = J.T @ J
        w, V = np.linalg.eigh(JtJ)
        null = w <= NULL_EIGENVALUE * max(float(w.max()), 1e-300)
        inverse = (V[:, ~null] / w[~null]) @ V[:, ~null].T
        cov = inverse * s2 * (1.0 + rho) / (1.0 - rho)
        if undetermined:  # what a parameter left nominal may be off by moves the optimum of the others
            fixed = sorted(undetermined)
            theta = np.ones(p)
            theta[idx] = result.x
            columns = []
            for j in fixed:
                shifted = theta.copy()
                shifted[j] += FIXED_STEP
                columns.append((residual(shifted) - r) / FIXED_STEP)
            sensitivity = inverse @ (J.T @ np.stack(columns, axis=1))  # ∂θ_free/∂θ_fixed at the optimum
            cov = cov + PRIOR_FACTOR**2 * sensitivity @ sensitivity.T
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
        rel = Z95 * sd / np.maximum(result.x, 1e-12)
        corr = cov / np.outer(np.maximum(sd, 1e-300), np.maximum(sd, 1e-300))
        np.fill_diagonal(corr, 0.0)
        worst, why = None, ""
        if null.any():  # a direction the data do not see at all: its largest parameter goes
            v = np.abs(V[:, int(np.argmin(w))])
            worst = int(np.argmax(v))
            others = [names[idx[j]] for j in np.flatnonzero(v > 0.1) if j != worst]
            why = (f"these data cannot separate it from {', '.join(others)} (kept)" if others
                   else "these data do not determine it (no equation depends on it)")
        elif rel.max() > MAX_RELATIVE_INTERVAL:
            worst = int(np.argmax(rel))
            why = f"95 % interval ±{100 * rel[worst]:.0f} % of the value: these data do not determine it"
        elif len(idx) > 1 and np.abs(corr).max() > MAX_CORRELATION:
            a, b = np.unravel_index(int(np.argmax(np.abs(corr))), corr.shape)
            worst = int(a if rel[a] >= rel[b] else b)
            other = int(b if worst == a else a)
            why = (f"correlated {corr[a, b]:+.3f} with {names[idx[other]]}: these data cannot separate the two "
                   f"(the other is kept)")
        if worst is None:
            break
        if why.startswith("95 %"):
            undetermined.add(int(idx[worst]))
        free[idx[worst]] = False
        fixed_reason[int(idx[worst])] = why
    theta = np.ones(p)
    if result is not None:
        theta[idx] = result.x
    half = np.zeros(p)
    half[idx] = Z95 * sd
    eig = np.linalg.eigvalsh(JtJ) if result is not None else np.full(1, np.nan)
    estimates = tuple(
        Estimate(names[j], units[j], float(nominal[j]), float(nominal[j] * theta[j]), float(nominal[j] * half[j]),
                 bool(free[j]), fixed_reason.get(j, ""))
        for j in range(p))  # fmt: skip
    condition = float(eig.max() / max(eig.min(), 1e-300))
    return Fit(estimates, len(r), float(np.sqrt(np.mean(r * r))), condition, evaluations)
