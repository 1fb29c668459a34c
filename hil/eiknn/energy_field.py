"""Energy fitting of the hip-angle field that exact closure follows (beyond the paper).

DP labels are each path's optimum, and one network input (X_{k−1}, X_k) lies on many paths whose optima differ, so a
fit to DP labels learns their average, which is no path's optimum. Exact closure only takes θ1 from the network, so
what it needs is the field θ1(X_{k−1}, X_k) with the least energy over the paths it will drive. This module fits that
field directly: θ1 from the network, clamped into the feasible band as online, θ2 and θ3 from IK case 1, HDU speeds
by finite differences, and the DP's stage power (model P with steady-state friction) summed over the samples, all in
torch, so the energy's gradient reaches the weights. The pure-network outputs θ2, θ3 are not trained here:
:func:`field_labels` turns the field into labels (θ1 from the field, θ2 and θ3 from IK) and ``hil train`` fits a
network to them, which is then consistent in both modes.

The fitted field is as close to the DP as exact closure gets with these inputs, up to the optimiser (a field with
three times the hidden units ends at the same energy): docs/offline.md compares the two.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace

import numpy as np
import torch
from numpy.typing import NDArray

from hil.eiknn.network import Eiknn
from hil.energy.losses import StagePower
from hil.leg.drive import drive_constants
from hil.leg.kinematics import hip_band, ik_hip
from hil.leg.params import LEG, Leg
from hil.trajectory.foot import FootTrajectory

Array = NDArray[np.float64]


@dataclass(frozen=True)
class FieldSettings:
    sample_dt: float = 0.01  # s between the samples the energy is summed over
    online_period: float = 1e-3  # s: X_{k−1} is the desired position one control period before X_k
    iterations: int = 600  # Adam steps, full batch
    learning_rate: float = 3e-3
    band_weight: float = 1.0  # pull of a θ1 outside the feasible band back into it (rad⁻²), so its gradient lives
    band_resolution: int = 256  # hip angles scanned for the band edges (then refined by bisection)
    # The field is kept this far (m of stroke) inside the HDU strokes on the fitting paths: an HDU parked at its
    # stroke end moves no oil, so the bare energy optimum rides the band edge, where the limiting stroke can switch
    # from one HDU to another within a sample and the other two would have to jump (beyond their speed limit).
    stroke_margin: float = 1e-3
    label_dt: float = 0.01  # s between the labels written from the fitted field
    # how far back X_{k−1} lies in the labels (s), cycled over the samples; the default is the fitting's period
    label_spacings: tuple[float, ...] = (1e-3,)

    def __post_init__(self) -> None:
        if not (self.sample_dt > 0 and self.label_dt > 0 and self.online_period > 0 and self.learning_rate > 0
                and self.band_weight >= 0 and self.label_spacings and min(self.label_spacings) > 0
                and self.stroke_margin >= 0):
            raise ValueError(f"field settings must be positive: {self}")
        if self.iterations < 1 or self.band_resolution < 16:
            raise ValueError(f"field settings: iterations ≥ 1 and band_resolution ≥ 16, got {self}")

    def as_dict(self) -> dict[str, float | int]:
        return asdict(self)


@dataclass(frozen=True)
class FieldReport:
    energy_before_J: float  # summed over the fitting paths, at the start weights
    energy_after_J: float
    iterations: int
    seconds: float
    history: list[tuple[int, float]]  # (iteration, energy J)


def _samples(trajectories: Sequence[FootTrajectory], settings: FieldSettings) -> tuple[Array, NDArray[np.intp]]:
    """Network inputs (n, 4) on every path's sample grid, and the path index of each sample."""
    inputs, index = [], []
    for i, foot in enumerate(trajectories):
        t = np.arange(0.0, foot.duration, settings.sample_dt)
        X_prev = foot.position(np.maximum(t - settings.online_period, 0.0))
        inputs.append(np.concatenate([X_prev, foot.position(t)], axis=1))
        index.append(np.full(len(t), i))
    return np.concatenate(inputs), np.concatenate(index)


def feasible_band(X: Array, resolution: int, margin: float = 0.0, leg: Leg = LEG,
                  chunk: int = 2000) -> tuple[Array, Array]:  # fmt: skip
    """The hip band at each position (n, 2) with a stroke ``margin`` (m), in chunks (a chunk's scan holds
    chunk × resolution poses)."""
    parts = [hip_band(X[i : i + chunk], margin, resolution, leg) for i in range(0, len(X), chunk)]
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def field_band(X: Array, settings: FieldSettings, leg: Leg = LEG) -> tuple[Array, Array]:
    """The band the field is kept in: with the stroke margin, or the whole band where the margin leaves none."""
    lo, hi = feasible_band(X, settings.band_resolution, settings.stroke_margin, leg)
    empty = ~np.isfinite(lo)
    if np.any(empty):
        lo[empty], hi[empty] = feasible_band(X[empty], settings.band_resolution, 0.0, leg)
    return lo, hi


class ExactClosureEnergy:
    """Model-P energy of exact closure along fixed paths, as a differentiable function of the network weights."""

    def __init__(self, trajectories: Sequence[FootTrajectory], net: Eiknn, settings: FieldSettings = FieldSettings(),
                 leg: Leg = LEG) -> None:  # fmt: skip
        if not trajectories:
            raise ValueError("energy field: no trajectories to fit on")
        self.settings, self.leg = settings, leg
        inputs, index = _samples(trajectories, settings)
        lo, hi = field_band(inputs[:, 2:], settings, leg)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError("energy field: a trajectory sample has no feasible hip angle; use feasible paths")
        f64 = torch.float64
        self.inputs = torch.tensor(inputs, dtype=f64)
        self.band = torch.tensor(lo, dtype=f64), torch.tensor(hi, dtype=f64)
        self.same_path = torch.tensor(index[1:] == index[:-1])  # sample pairs that are a step of one path
        self.path_of_step = torch.tensor(index[1:][index[1:] == index[:-1]])
        self.n_paths = len(trajectories)
        self.norm = tuple(torch.tensor(getattr(net, k), dtype=f64) for k in ("in_lo", "in_hi", "out_lo", "out_hi"))
        self.drive = tuple(torch.tensor(v, dtype=f64) for v in drive_constants(leg))
        stage = StagePower(leg=leg)
        self.power_table, self.v_span, self.dv = torch.tensor(stage.power, dtype=f64), stage.v_span, stage.dv

    def hip_angle(self, W1: torch.Tensor, b1: torch.Tensor, w2: torch.Tensor, b2: torch.Tensor) -> torch.Tensor:
        """The network's θ1 (its first output: w2 (h,), b2 scalar) at every sample, before the band clamp."""
        in_lo, in_hi, out_lo, out_hi = self.norm
        xn = 2.0 * (self.inputs - in_lo) / (in_hi - in_lo) - 1.0
        yn = torch.tanh(xn @ W1.T + b1) @ w2 + b2
        return out_lo[0] + 0.5 * (yn + 1.0) * (out_hi[0] - out_lo[0])

    def _power(self, v: torch.Tensor) -> torch.Tensor:
        # the StagePower table, linearly interpolated (speeds beyond its ±2 v_max span are held at the edge)
        x = ((v + self.v_span) / self.dv).clamp(0.0, len(self.power_table) - 1 - 1e-9)
        i = x.floor().long()
        return self.power_table[i] + (x - i) * (self.power_table[i + 1] - self.power_table[i])

    def __call__(self, theta1: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(energy per path (n_paths,) J, mean squared excursion of θ1 outside the band rad²)."""
        lo, hi = self.band
        outside = (torch.relu(lo - theta1) ** 2 + torch.relu(theta1 - hi) ** 2).mean()
        th1 = torch.minimum(torch.maximum(theta1, lo), hi)  # exact closure's clamp
        l1, l2, l3 = self.leg.geometry.links
        x, y = self.inputs[:, 2], self.inputs[:, 3]
        dx, dy = x - l1 * torch.cos(th1), y - l1 * torch.sin(th1)
        # inside the band the knee-ankle triangle exists; the clip only keeps acos finite at its edge
        th3 = torch.arccos(((dx * dx + dy * dy - l2 * l2 - l3 * l3) / (2.0 * l2 * l3)).clamp(-1.0 + 1e-9, 1.0 - 1e-9))
        th2 = torch.atan2(dy, dx) - th1 - torch.atan2(l3 * torch.sin(th3), l2 + l3 * torch.cos(th3))
        th2 = torch.atan2(torch.sin(th2), torch.cos(th2))  # wrapped as ik_hip does
        a, b, kappa, sigma = self.drive
        s = torch.sqrt(a * a + b * b - 2.0 * a * b * torch.cos(kappa + sigma * torch.stack([th1, th2, th3], 1)))
        v = torch.diff(s, dim=0)[self.same_path] / self.settings.sample_dt
        energy = self._power(v).sum(1) * self.settings.sample_dt
        per_path = torch.zeros(self.n_paths, dtype=energy.dtype).index_add(0, self.path_of_step, energy)
        return per_path, outside


def fit_field(net: Eiknn, trajectories: Sequence[FootTrajectory], settings: FieldSettings = FieldSettings(),
              leg: Leg = LEG, progress: Callable[[int, float], None] | None = None,
              ) -> tuple[Eiknn, FieldReport]:  # fmt: skip
    """Start from ``net`` and minimise exact closure's energy over ``trajectories`` (each path weighted by its
    energy at the start, so long paths do not drown short ones). Returns a network whose first output is the
    fitted θ1 field; its θ2, θ3 outputs are left as they were (use :func:`field_labels` and ``hil train``).
    Deterministic: full batch, no sampling."""
    started = time.perf_counter()
    torch.set_num_threads(1)
    objective = ExactClosureEnergy(trajectories, net, settings, leg)
    W1, b1 = (torch.tensor(getattr(net, k), dtype=torch.float64, requires_grad=True) for k in ("W1", "b1"))
    w2 = torch.tensor(net.W2[0], dtype=torch.float64, requires_grad=True)
    b2 = torch.tensor(net.b2[0], dtype=torch.float64, requires_grad=True)
    with torch.no_grad():
        start, _ = objective(objective.hip_angle(W1, b1, w2, b2))
    optimiser = torch.optim.Adam([W1, b1, w2, b2], lr=settings.learning_rate)
    history = []
    params = (W1, b1, w2, b2)

    def evaluate() -> tuple[torch.Tensor, torch.Tensor]:
        energy, outside = objective(objective.hip_angle(*params))
        return energy, (energy / start).mean() + settings.band_weight * outside

    # Adam's steps are not monotone: keep the best weights seen (the start included), so a fit never ends worse
    best_loss, best = float("inf"), tuple(p.detach().clone() for p in params)
    for it in range(settings.iterations + 1):
        optimiser.zero_grad()
        energy, loss = evaluate()
        if float(loss.detach()) < best_loss:
            best_loss, best = float(loss.detach()), tuple(p.detach().clone() for p in params)
        if it % 50 == 0 or it == settings.iterations:
            history.append((it, float(energy.sum().detach())))
            if progress is not None:
                progress(it, history[-1][1])
        if it == settings.iterations:
            break
        loss.backward()
        optimiser.step()
    W1, b1, w2, b2 = best
    with torch.no_grad():
        end, _ = objective(objective.hip_angle(W1, b1, w2, b2))
    W2, B2 = net.W2.copy(), net.b2.copy()
    W2[0], B2[0] = w2.detach().numpy(), float(b2.detach())
    report = FieldReport(float(start.sum()), float(end.sum()), settings.iterations, time.perf_counter() - started,
                         history)  # fmt: skip
    field = replace(net, W1=W1.detach().numpy().copy(), b1=b1.detach().numpy().copy(), W2=W2, b2=B2,
                    provenance={**net.provenance, "energy_field": {**settings.as_dict(), **asdict(report)}})
    return field, report


def field_labels(field: Eiknn, trajectories: Sequence[FootTrajectory], settings: FieldSettings = FieldSettings(),
                 leg: Leg = LEG) -> tuple[Array, Array, NDArray[np.intp], Array]:  # fmt: skip
    """Labels of the fitted field every ``label_dt``: (inputs (n, 4), θ (n, 3), path index (n,), t (n,)).

    θ1 is the field's hip angle (at the online period, clamped into the band), θ2 and θ3 come from IK case 1, so a
    network fitted to them is consistent in both modes. Each sample's X_{k−1} lies one of ``label_spacings`` back
    (cycling over the samples).
    """
    inputs, index = _samples(trajectories, replace(settings, sample_dt=settings.label_dt))
    lo, hi = field_band(inputs[:, 2:], settings, leg)
    theta1 = np.clip(field.predict(inputs)[:, 0], lo, hi)  # the field at the fitting's own input
    theta = ik_hip(inputs[:, 2:], theta1, leg=leg)
    times = np.concatenate([np.arange(0.0, foot.duration, settings.label_dt) for foot in trajectories])
    spacing = np.resize(np.asarray(settings.label_spacings), len(times))
    X_prev = np.concatenate([foot.position(np.maximum(times[index == i] - spacing[index == i], 0.0))
                             for i, foot in enumerate(trajectories)])  # fmt: skip
    ok = np.all(np.isfinite(theta), axis=1)
    return np.concatenate([X_prev, inputs[:, 2:]], axis=1)[ok], theta[ok], index[ok], times[ok]
