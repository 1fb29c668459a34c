"""Training of the EIKNN network with Levenberg-Marquardt in torch, as MATLAB ``trainlm`` (paper Table 5).

LM is the right tool for ~100 weights: one Gauss-Newton step per epoch on the full batch, damped by μ. Settings follow
Table 5 (μ 1e-3, ×0.1 on success, ×10 on failure, μ_max 1e10, 1000 epochs, min_grad 1e-7, 6 validation failures),
with a 70/15/15 random split and the best-validation weights kept (MATLAB's early stopping).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from hil.eiknn.network import N_IN, N_OUT, Eiknn
from hil.leg.kinematics import joint_limits
from hil.leg.params import LEG, Leg

Array = NDArray[np.float64]


@dataclass(frozen=True)
class TrainSettings:
    hidden: int = 13  # paper Eq. 53: h = sqrt(4 + 3) + a, a ∈ [1, 10] → 4…13
    epochs: int = 1000
    mu: float = 1e-3
    mu_dec: float = 0.1
    mu_inc: float = 10.0
    mu_max: float = 1e10
    min_grad: float = 1e-7
    max_fail: int = 6
    split: tuple[float, float, float] = (0.70, 0.15, 0.15)
    restarts: int = 4  # independent initialisations; the best on validation is kept
    seed: int = 0


@dataclass
class TrainReport:
    epochs: int
    stop_reason: str
    mse_train: float  # in normalised output units (outputs scaled to [−1, 1])
    mse_val: float
    mse_test: float
    rmse_test_deg: list[float]
    seconds: float
    history: list[dict[str, float]] = field(default_factory=list)


def _forward(w: torch.Tensor, x: torch.Tensor, h: int) -> torch.Tensor:
    W1 = w[: h * N_IN].reshape(h, N_IN)
    b1 = w[h * N_IN : h * (N_IN + 1)]
    W2 = w[h * (N_IN + 1) : h * (N_IN + 1 + N_OUT)].reshape(N_OUT, h)
    b2 = w[h * (N_IN + 1 + N_OUT) :]
    return torch.tanh(x @ W1.T + b1) @ W2.T + b2


def _initial_weights(h: int, gen: torch.Generator) -> torch.Tensor:
    # Glorot-uniform per layer, zero biases: keeps tanh out of saturation on [−1, 1] inputs
    a1, a2 = (6.0 / (N_IN + h)) ** 0.5, (6.0 / (h + N_OUT)) ** 0.5
    W1 = (torch.rand(h * N_IN, generator=gen, dtype=torch.float64) * 2 - 1) * a1
    W2 = (torch.rand(N_OUT * h, generator=gen, dtype=torch.float64) * 2 - 1) * a2
    return torch.cat([W1, torch.zeros(h, dtype=torch.float64), W2, torch.zeros(N_OUT, dtype=torch.float64)])


def _levenberg_marquardt(
    w: torch.Tensor, sets: dict[str, tuple[torch.Tensor, torch.Tensor]], s: TrainSettings
) -> tuple[torch.Tensor, int, str, list[dict[str, float]]]:
    x, y = sets["train"]
    xv, yv = sets["val"]
    h = s.hidden

    def residual(wv: torch.Tensor) -> torch.Tensor:
        return (_forward(wv, x, h) - y).reshape(-1)

    def mse(wv: torch.Tensor, xs: torch.Tensor, ys: torch.Tensor) -> float:
        return float(torch.mean((_forward(wv, xs, h) - ys) ** 2))

    mu, fails, history = s.mu, 0, []
    best_w, best_val = w.clone(), mse(w, xv, yv)
    eye = torch.eye(w.numel(), dtype=torch.float64)
    reason, epoch = "max epochs", 0
    for epoch in range(1, s.epochs + 1):
        r = residual(w)
        J = torch.func.jacfwd(residual)(w)  # (n·3, P): forward mode, P ≈ 100 passes
        g = J.T @ r
        JtJ = J.T @ J
        loss = float(r @ r)
        if float(g.norm()) < s.min_grad:
            reason = "min_grad"
            break
        while True:
            step = torch.linalg.solve(JtJ + mu * eye, -g)
            trial = w + step
            if float(residual(trial).square().sum()) < loss:
                w, mu = trial, max(mu * s.mu_dec, 1e-20)
                break
            mu *= s.mu_inc
            if mu > s.mu_max:
                break
        if mu > s.mu_max:
            reason = "mu_max"
            break
        val = mse(w, xv, yv)
        history.append({"epoch": epoch, "mse_train": loss / r.numel(), "mse_val": val, "mu": mu})
        if val < best_val:
            best_w, best_val, fails = w.clone(), val, 0
        else:
            fails += 1
            if fails >= s.max_fail:
                reason = "validation"
                break
    return best_w, epoch, reason, history


def train(
    inputs: Array, targets: Array, settings: TrainSettings = TrainSettings(), provenance: dict[str, Any] | None = None,
    leg: Leg = LEG,
) -> tuple[Eiknn, TrainReport]:  # fmt: skip
    """Fit the network to DP labels: inputs (n, 4) m, targets (n, 3) rad. Deterministic for a given seed."""
    inputs, targets = np.asarray(inputs, dtype=float), np.asarray(targets, dtype=float)
    if inputs.ndim != 2 or inputs.shape[1] != N_IN or targets.shape != (len(inputs), N_OUT):
        raise ValueError(f"training data: expected inputs (n, 4), targets (n, 3); got {inputs.shape}, {targets.shape}")
    if len(inputs) < 20 or not (np.all(np.isfinite(inputs)) and np.all(np.isfinite(targets))):
        raise ValueError("training data: need at least 20 finite samples")
    t0 = time.perf_counter()
    torch.set_num_threads(1)
    # input range from the data, padded so online inputs near the edge stay in the tanh's linear region
    span = inputs.max(axis=0) - inputs.min(axis=0)
    in_lo, in_hi = inputs.min(axis=0) - 0.05 * span, inputs.max(axis=0) + 0.05 * span
    out_lo, out_hi = joint_limits(leg)  # outputs normalised over the joint box
    xn = 2.0 * (inputs - in_lo) / (in_hi - in_lo) - 1.0
    yn = 2.0 * (targets - out_lo) / (out_hi - out_lo) - 1.0

    rng = np.random.default_rng(settings.seed)
    order = rng.permutation(len(inputs))
    n_train = int(settings.split[0] * len(order))
    n_val = int(settings.split[1] * len(order))
    parts = {"train": order[:n_train], "val": order[n_train : n_train + n_val], "test": order[n_train + n_val :]}
    sets = {k: (torch.from_numpy(xn[i]), torch.from_numpy(yn[i])) for k, i in parts.items()}

    gen = torch.Generator().manual_seed(settings.seed)
    best: tuple[float, torch.Tensor, int, str, list[dict[str, float]]] | None = None
    for _ in range(settings.restarts):
        w, epochs, reason, hist = _levenberg_marquardt(_initial_weights(settings.hidden, gen), sets, settings)
        val = float(torch.mean((_forward(w, *sets["val"][:1], settings.hidden) - sets["val"][1]) ** 2))
        if best is None or val < best[0]:
            best = (val, w, epochs, reason, hist)
    assert best is not None
    _, w, epochs, reason, hist = best

    h = settings.hidden
    wn = w.numpy()
    net = Eiknn(
        W1=wn[: h * N_IN].reshape(h, N_IN).copy(),
        b1=wn[h * N_IN : h * (N_IN + 1)].copy(),
        W2=wn[h * (N_IN + 1) : h * (N_IN + 1 + N_OUT)].reshape(N_OUT, h).copy(),
        b2=wn[h * (N_IN + 1 + N_OUT) :].copy(),
        in_lo=in_lo, in_hi=in_hi, out_lo=out_lo.astype(float), out_hi=out_hi.astype(float),
        provenance={**(provenance or {}), "training": {**asdict(settings), "samples": len(inputs)}},
    )  # fmt: skip

    def set_mse(name: str) -> float:
        xs, ys = sets[name]
        return float(torch.mean((_forward(w, xs, h) - ys) ** 2))

    test_err = net.predict(inputs[parts["test"]]) - targets[parts["test"]]
    report = TrainReport(
        epochs=epochs, stop_reason=reason, mse_train=set_mse("train"), mse_val=set_mse("val"),
        mse_test=set_mse("test"), rmse_test_deg=list(np.degrees(np.sqrt(np.mean(test_err**2, axis=0)))),
        seconds=time.perf_counter() - t0, history=hist,
    )  # fmt: skip
    net.provenance["training"]["report"] = {k: v for k, v in asdict(report).items() if k != "history"}
    return net, report
