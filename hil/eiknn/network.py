"""The network itself (paper Eq. 52): 4 → h → 3, tanh hidden layer, linear output, inputs/outputs scaled to [−1, 1]."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

N_IN = 4  # (x_{k−1}, y_{k−1}, x_k, y_k)
N_OUT = 3  # (θ1, θ2, θ3)


@dataclass(frozen=True)
class Eiknn:
    """Trained weights with the normalisation they were trained under, and where they came from."""

    W1: Array  # (h, 4)
    b1: Array  # (h,)
    W2: Array  # (3, h)
    b2: Array  # (3,)
    in_lo: Array  # (4,) input range mapped to −1 … 1
    in_hi: Array
    out_lo: Array  # (3,) output range mapped from −1 … 1
    out_hi: Array
    provenance: dict[str, Any] = field(default_factory=dict)
    trained_leg: str | None = None  # the leg digest its model file records (None: not from a file, or none there)

    @property
    def hidden(self) -> int:
        return int(self.W1.shape[0])

    @property
    def n_parameters(self) -> int:
        return self.W1.size + self.b1.size + self.W2.size + self.b2.size

    def predict(self, inputs: ArrayLike) -> Array:
        """Joint angles (..., 3) in rad from network inputs (..., 4) in m."""
        x = np.asarray(inputs, dtype=float)
        xn = 2.0 * (x - self.in_lo) / (self.in_hi - self.in_lo) - 1.0
        yn = np.tanh(xn @ self.W1.T + self.b1) @ self.W2.T + self.b2
        return self.out_lo + 0.5 * (yn + 1.0) * (self.out_hi - self.out_lo)


def network_inputs(X_prev: ArrayLike, X: ArrayLike) -> Array:
    """Stack the previous and the current desired foot position into the network's input (..., 4)."""
    return np.concatenate([np.asarray(X_prev, dtype=float), np.asarray(X, dtype=float)], axis=-1)


def predict_kernel(
    xin: Array, W1: Array, b1: Array, W2: Array, b2: Array, in_lo: Array, in_hi: Array, out_lo: Array, out_hi: Array
) -> Array:
    """:meth:`Eiknn.predict` for one sample from plain arrays; numba compiles it for the control loop."""
    xn = 2.0 * (xin - in_lo) / (in_hi - in_lo) - 1.0
    yn = W2 @ np.tanh(W1 @ xn + b1) + b2
    return out_lo + 0.5 * (yn + 1.0) * (out_hi - out_lo)
