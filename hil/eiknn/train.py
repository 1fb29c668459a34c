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
    # Weight (1/m) of the foot-position residual FK(θ̂) − X_k beside the joint residual: the pure-network mode is
    # judged by foot error (paper Table 7), and joint errors along the leg's self-motion cost no foot error.
    # 0 trains on joint angles only, as the paper.
    fk_weight: float = 0.0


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


def _unpack(w: torch.Tensor, h: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    W1 = w[: h * N_IN].reshape(h, N_IN)
    b1 = w[h * N_IN : h * (N_IN + 1)]
    W2 = w[h * (N_IN + 1) : h * (N_IN + 1 + N_OUT)].reshape(N_OUT, h)
    b2 = w[h * (N_IN + 1 + N_OUT) :]
    return W1, b1, W2, b2


def _forward(w: torch.Tensor, x: torch.Tensor, h: int) -> torch.Tensor:
    W1, b1, W2, b2 = _unpack(w, h)
    return torch.tanh(x @ W1.T + b1) @ W2.T + b2


def _forward_jacobian(w: torch.Tensor, x: torch.Tensor, h: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Outputs (n, 3) and their analytic Jacobian (n, 3, P) in the order of the flat weight vector.

    For a 4-h-3 tanh network this is a few batched products; autodiff (``torch.func.jacfwd``) took ~1 s per epoch.
    """
    W1, b1, W2, _ = _unpack(w, h)
    a = torch.tanh(x @ W1.T + b1)  # (n, h)
    y = a @ W2.T + w[h * (N_IN + 1 + N_OUT) :]
    n = x.shape[0]
    back = W2[None, :, :] * (1.0 - a * a)[:, None, :]  # ∂y_k/∂(hidden pre-activation j): (n, 3, h)
    eye = torch.eye(N_OUT, dtype=x.dtype)
    J = torch.cat([
        (back[:, :, :, None] * x[:, None, None, :]).reshape(n, N_OUT, h * N_IN),  # W1 (j, i)
        back,  # b1
        (eye[None, :, :, None] * a[:, None, None, :]).reshape(n, N_OUT, N_OUT * h),  # W2 (k', j)
        eye.expand(n, N_OUT, N_OUT),  # b2
    ], dim=2)  # fmt: skip
    return y, J


def _foot(theta: torch.Tensor, links: tuple[float, float, float]) -> tuple[torch.Tensor, torch.Tensor]:
    """Forward kinematics (n, 2) and its Jacobian (n, 2, 3), as :mod:`hil.leg.kinematics` (tested equal)."""
    l1, l2, l3 = links
    t1 = theta[:, 0]
    t12 = t1 + theta[:, 1]
    t123 = t12 + theta[:, 2]
    c = torch.stack([l1 * torch.cos(t1), l2 * torch.cos(t12), l3 * torch.cos(t123)], dim=1)
    s = torch.stack([l1 * torch.sin(t1), l2 * torch.sin(t12), l3 * torch.sin(t123)], dim=1)
    X = torch.stack([c.sum(1), s.sum(1)], dim=1)
    # ∂x/∂θ_j = −Σ_{m≥j} s_m, ∂y/∂θ_j = Σ_{m≥j} c_m
    cs = torch.flip(torch.cumsum(torch.flip(c, [1]), 1), [1])
    ss = torch.flip(torch.cumsum(torch.flip(s, [1]), 1), [1])
    return X, torch.stack([-ss, cs], dim=1)


class _Residuals:
    """Residuals of one data set: normalised joint error, plus foot-position error (weighted) when asked."""

    def __init__(self, x: torch.Tensor, y: torch.Tensor, foot: torch.Tensor, h: int, fk_weight: float,
                 out_lo: torch.Tensor, out_span: torch.Tensor, links: tuple[float, float, float]) -> None:  # fmt: skip
        self.x, self.y, self.foot, self.h, self.fk_weight = x, y, foot, h, fk_weight
        self.out_lo, self.out_span, self.links = out_lo, out_span, links

    def __call__(self, w: torch.Tensor, jacobian: bool = False) -> tuple[torch.Tensor, torch.Tensor | None]:
        if jacobian:
            yn, Jy = _forward_jacobian(w, self.x, self.h)
        else:
            yn, Jy = _forward(w, self.x, self.h), None
        parts = [(yn - self.y).reshape(-1)]
        jac = [Jy.reshape(-1, w.numel())] if Jy is not None else []
        if self.fk_weight > 0.0:
            theta = self.out_lo + 0.5 * (yn + 1.0) * self.out_span
            X, Jfk = _foot(theta, self.links)
            parts.append((self.fk_weight * (X - self.foot)).reshape(-1))
            if Jy is not None:
                dtheta = (0.5 * self.out_span)[None, :, None] * Jy  # (n, 3, P)
                jac.append((self.fk_weight * torch.einsum("nab,nbp->nap", Jfk, dtheta)).reshape(-1, w.numel()))
        return torch.cat(parts), (torch.cat(jac) if jac else None)

    def mse(self, w: torch.Tensor) -> float:
        r, _ = self(w)
        return float(torch.mean(r * r))


def _initial_weights(h: int, gen: torch.Generator) -> torch.Tensor:
    # Glorot-uniform per layer, zero biases: keeps tanh out of saturation on [−1, 1] inputs
    a1, a2 = (6.0 / (N_IN + h)) ** 0.5, (6.0 / (h + N_OUT)) ** 0.5
    W1 = (torch.rand(h * N_IN, generator=gen, dtype=torch.float64) * 2 - 1) * a1
    W2 = (torch.rand(N_OUT * h, generator=gen, dtype=torch.float64) * 2 - 1) * a2
    return torch.cat([W1, torch.zeros(h, dtype=torch.float64), W2, torch.zeros(N_OUT, dtype=torch.float64)])


def _levenberg_marquardt(
    w: torch.Tensor, train_set: _Residuals, val_set: _Residuals, s: TrainSettings
) -> tuple[torch.Tensor, int, str, list[dict[str, float]]]:
    mu, fails, history = s.mu, 0, []
    best_w, best_val = w.clone(), val_set.mse(w)
    eye = torch.eye(w.numel(), dtype=torch.float64)
    reason, epoch = "max epochs", 0
    for epoch in range(1, s.epochs + 1):
        r, J = train_set(w, jacobian=True)
        assert J is not None
        g = J.T @ r
        JtJ = J.T @ J
        loss = float(r @ r)
        if float(g.norm()) < s.min_grad:
            reason = "min_grad"
            break
        while True:
            step = torch.linalg.solve(JtJ + mu * eye, -g)
            trial = w + step
            if float(train_set(trial)[0].square().sum()) < loss:
                w, mu = trial, max(mu * s.mu_dec, 1e-20)
                break
            mu *= s.mu_inc
            if mu > s.mu_max:
                break
        if mu > s.mu_max:
            reason = "mu_max"
            break
        val = val_set.mse(w)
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
    h = settings.hidden
    lo_t, span_t = torch.from_numpy(out_lo.astype(float)), torch.from_numpy((out_hi - out_lo).astype(float))
    sets = {k: _Residuals(torch.from_numpy(xn[i]), torch.from_numpy(yn[i]), torch.from_numpy(inputs[i, 2:]), h,
                          settings.fk_weight, lo_t, span_t, leg.geometry.links)
            for k, i in parts.items()}  # fmt: skip

    gen = torch.Generator().manual_seed(settings.seed)
    best: tuple[float, torch.Tensor, int, str, list[dict[str, float]]] | None = None
    for _ in range(settings.restarts):
        w, epochs, reason, hist = _levenberg_marquardt(_initial_weights(h, gen), sets["train"], sets["val"], settings)
        val = sets["val"].mse(w)
        if best is None or val < best[0]:
            best = (val, w, epochs, reason, hist)
    assert best is not None
    _, w, epochs, reason, hist = best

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
        # the joint part only, in normalised output units, comparable with and without the foot residual
        rs = sets[name]
        return float(torch.mean((_forward(w, rs.x, h) - rs.y) ** 2))

    test_err = net.predict(inputs[parts["test"]]) - targets[parts["test"]]
    report = TrainReport(
        epochs=epochs, stop_reason=reason, mse_train=set_mse("train"), mse_val=set_mse("val"),
        mse_test=set_mse("test"), rmse_test_deg=list(np.degrees(np.sqrt(np.mean(test_err**2, axis=0)))),
        seconds=time.perf_counter() - t0, history=hist,
    )  # fmt: skip
    net.provenance["training"]["report"] = {k: v for k, v in asdict(report).items() if k != "history"}
    return net, report
