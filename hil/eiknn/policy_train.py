"""Training of the policy network's two MLPs (hil.eiknn.policy) in torch: full-batch Adam on the mean squared error
of the normalised output, cosine-decayed learning rate, deterministic for a seed (one thread)."""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from hil.eiknn.policy import Mlp

Array = NDArray[np.float64]


@dataclass(frozen=True)
class MlpSettings:
    hidden: tuple[int, int] = (32, 32)
    steps: int = 1500
    learning_rate: float = 1e-2
    final_learning_rate: float = 2e-4
    seed: int = 0

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def _ranges(x: Array) -> tuple[Array, Array]:
    lo, hi = x.min(axis=0), x.max(axis=0)
    span = np.maximum(hi - lo, 1e-6)
    return lo - 0.05 * span, hi + 0.05 * span


def fit_mlp(inputs: Array, targets: Array, settings: MlpSettings = MlpSettings(), start: Mlp | None = None,
            out_range: tuple[float, float] | None = None) -> tuple[Mlp, dict[str, float]]:  # fmt: skip
    """Fit inputs (n, d) → targets (n,). ``start``: warm start from these weights and normalisation (DAgger's
    rounds refine the last network instead of starting over). Returns the network and a small report."""
    t0 = time.perf_counter()
    x = np.asarray(inputs, dtype=float)
    y = np.asarray(targets, dtype=float)
    if x.ndim != 2 or y.shape != (len(x),) or len(x) < 2 or not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError(f"training data: need finite inputs (n, d) and targets (n,), n ≥ 2; got {x.shape}, {y.shape}")
    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(settings.seed)
    if start is not None:
        in_lo, in_hi, out_lo, out_hi = start.in_lo, start.in_hi, start.out_lo, start.out_hi
        params = [torch.tensor(a, dtype=torch.float32) for pair in zip(start.weights, start.biases, strict=True)
                  for a in pair]  # fmt: skip
    else:
        in_lo, in_hi = _ranges(x)
        if out_range is None:
            bound = float(np.max(np.abs(y))) * 1.1 + 1e-9
            out_range = (-bound, bound)
        out_lo, out_hi = out_range
        sizes = [x.shape[1], *settings.hidden, 1]
        params = []
        for n_in, n_out in itertools.pairwise(sizes):
            a = math.sqrt(6.0 / (n_in + n_out))
            params += [(torch.rand(n_out, n_in, generator=gen) * 2 - 1) * a, torch.zeros(n_out)]
    for p in params:
        p.requires_grad_(True)
    xn = torch.tensor(2.0 * (x - in_lo) / (in_hi - in_lo) - 1.0, dtype=torch.float32)
    yn = torch.tensor(2.0 * (y - out_lo) / (out_hi - out_lo) - 1.0, dtype=torch.float32)
    optimiser = torch.optim.Adam(params, lr=settings.learning_rate)
    ratio = settings.final_learning_rate / settings.learning_rate

    def forward() -> torch.Tensor:
        a = xn
        for i in range(0, len(params) - 2, 2):
            a = torch.tanh(a @ params[i].T + params[i + 1])
        return (a @ params[-2].T + params[-1])[:, 0]

    loss = torch.tensor(float("nan"))
    for step in range(settings.steps):
        for group in optimiser.param_groups:  # cosine from the first to the final learning rate
            group["lr"] = settings.learning_rate * (ratio + (1 - ratio) * 0.5 * (1 + math.cos(math.pi * step /
                                                                                         settings.steps)))
        optimiser.zero_grad()
        loss = torch.mean((forward() - yn) ** 2)
        loss.backward()
        optimiser.step()
    with torch.no_grad():
        final = float(torch.mean((forward() - yn) ** 2))
    arrays = [p.detach().numpy().astype(np.float64) for p in params]
    net = Mlp(weights=tuple(arrays[0::2]), biases=tuple(arrays[1::2]), in_lo=np.asarray(in_lo, float),
              in_hi=np.asarray(in_hi, float), out_lo=float(out_lo), out_hi=float(out_hi))
    rmse = float(np.sqrt(np.mean((net(x) - y) ** 2)))
    return net, {"samples": len(x), "mse_normalised": final, "rmse": rmse, "seconds": time.perf_counter() - t0}
