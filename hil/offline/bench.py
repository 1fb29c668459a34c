"""Offline benchmark figures: ``python -m hil.offline.bench`` prints them.

- DP time per 2 s trajectory at N_θ = 1024 (``hil.dp.bench``);
- label generation and training time of the shipped model (recorded when it was made; see hil/models/README.md);
- single-sample inference latency: ``EiknnSolver.step`` in both modes (compiled), torch eager under
  ``torch.inference_mode()`` with one thread, and plain numpy, all on the shipped weights.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from hil.eiknn import Eiknn, EiknnSolver, PolicyNet, load_model, load_paper_model
from hil.eiknn.policy import path_preview
from hil.offline.evaluate_cli import DEFAULT_HELDOUT_SEED
from hil.trajectory.random_paths import random_set
from hil.trajectory.table8 import table8_line

# recorded on the 2-core build machine when the shipped model was made (hil/models/README.md)
# (paths 12.4 s + guided paths 13.9 s + lines 14.2 s: the three `hil dp` runs of the recipe)
LABEL_GENERATION = {"trajectories": 214, "samples": 38358, "seconds": 40.5, "workers": 2}
TEST_INPUT = (0.0, -0.6, 0.0005, -0.6002)  # (x_{k−1}, y_{k−1}, x_k, y_k), m: a point on S1T1


def _latency(call: Callable[[], Any], n: int = 20000) -> dict[str, float]:
    for _ in range(200):
        call()
    samples = np.empty(n)
    clock = time.perf_counter_ns
    for i in range(n):
        started = clock()
        call()
        samples[i] = clock() - started
    return {"median_us": float(np.median(samples) / 1e3), "p99_us": float(np.percentile(samples, 99) / 1e3)}


def _torch_eager(net: Eiknn) -> Callable[[], Any]:
    import torch

    torch.set_num_threads(1)
    model = torch.nn.Sequential(torch.nn.Linear(4, net.hidden), torch.nn.Tanh(), torch.nn.Linear(net.hidden, 3))
    with torch.no_grad():
        model[0].weight.copy_(torch.from_numpy(net.W1))
        model[0].bias.copy_(torch.from_numpy(net.b1))
        model[2].weight.copy_(torch.from_numpy(net.W2))
        model[2].bias.copy_(torch.from_numpy(net.b2))
    model = model.double().eval()
    lo, span = torch.from_numpy(net.in_lo), torch.from_numpy(net.in_hi - net.in_lo)
    out_lo, out_span = torch.from_numpy(net.out_lo), torch.from_numpy(net.out_hi - net.out_lo)
    x = torch.tensor(TEST_INPUT, dtype=torch.float64)

    def call() -> Any:
        with torch.inference_mode():
            y = model(2.0 * (x - lo) / span - 1.0)
            return out_lo + 0.5 * (y + 1.0) * out_span

    return call


def _along(net: PolicyNet, foot: Any) -> dict[str, float]:
    """Every step along a path at 1 kHz with its preview, as the cycle takes them (clamped and unclamped as they
    come): per-step median and p99, and the share of steps that clamp."""
    t = np.arange(0.0, foot.duration, 1e-3)
    X = np.asarray(foot.position(t), dtype=float)
    ahead = path_preview(foot, t, net.offsets)
    solver = EiknnSolver(net, "exact", period=1e-3)
    for _ in range(2):  # the second pass is timed (the first loads every branch's code)
        solver.reset()
        samples = np.empty(len(t) - 1)
        clamped = 0
        clock = time.perf_counter_ns
        for n in range(1, len(t)):
            started = clock()
            _, _, c = solver.step(X[n - 1, 0], X[n - 1, 1], X[n, 0], X[n, 1], ahead[n])
            samples[n - 1] = clock() - started
            clamped += c
    return {"median_us": float(np.median(samples) / 1e3), "p99_us": float(np.percentile(samples, 99) / 1e3),
            "clamped_pct": 100.0 * clamped / len(samples)}


def measure(dp: bool = True) -> dict[str, Any]:
    net = load_paper_model()  # the step/torch/numpy figures are the paper's network's (as before)
    training = net.provenance.get("training", {})
    out: dict[str, Any] = {
        "label_generation": LABEL_GENERATION,
        "training_s": training.get("report", {}).get("seconds"),
        "training_epochs": training.get("report", {}).get("epochs"),
        "hidden": net.hidden,
    }
    if dp:
        from hil.dp.bench import measure as dp_measure

        figures = dp_measure(sizes=(1024,), repeats=2)
        out["dp_2s_n_theta_1024_s"] = figures["n_theta_1024_s"]
        out["dp_2s_n_theta_1024_cpu_s"] = figures["n_theta_1024_cpu_s"]
    x = np.array(TEST_INPUT)
    for mode in ("network", "exact"):
        solver = EiknnSolver(net, mode=mode)  # type: ignore[arg-type]
        out[f"step_{mode}"] = _latency(lambda s=solver: s.step(*TEST_INPUT))
    policy = load_model()
    if isinstance(policy, PolicyNet):  # the shipped default: with its preview, and in posture-only form
        X = np.array(TEST_INPUT[2:])
        preview = X + np.outer(policy.offsets, [0.05, -0.02])
        solver = EiknnSolver(policy, "exact", period=1e-3)
        solver.step(*TEST_INPUT, preview)  # a previous pose: the timed steps are the policy's, not the start's
        # TEST_INPUT puts the policy's hip angle just outside the band: a step that clamps (the bisection)
        out["policy_step_exact_clamping"] = _latency(lambda s=solver: s.step(*TEST_INPUT, preview))
        out["policy_step_exact_no_preview"] = _latency(lambda s=solver: s.step(*TEST_INPUT))
        # the demo's line and `hil evaluate`'s first held-out path
        for foot in (table8_line("S1T1"), random_set(DEFAULT_HELDOUT_SEED, 1, heldout=True)[0]):
            out[f"policy_step_exact_along_{foot.name}"] = _along(policy, foot)
    out["torch_eager"] = _latency(_torch_eager(net))
    out["numpy_predict"] = _latency(lambda: net.predict(x))
    return out


def main() -> None:
    for key, value in measure().items():
        if isinstance(value, dict):
            value = ", ".join(f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}" for k, v in value.items())
        elif isinstance(value, float):
            value = f"{value:.3f}"
        print(f"{key:28s} {value}")


if __name__ == "__main__":
    main()
