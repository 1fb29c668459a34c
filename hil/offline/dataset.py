"""DP label dataset (docs/model.md §3.6): minimum-energy joint angles along many foot trajectories, as NN samples.

Every DP node k of every feasible trajectory emits one sample: in = (x_{k−1}, y_{k−1}, x_k, y_k) (at k = 0 the
foot is at rest, x_{−1} = x_0), out = θ*_k. Infeasible trajectories are skipped and counted with their reasons.

Files are ``.npz`` with plain arrays only (loadable with ``allow_pickle=False``) and the provenance as a JSON string
inside, written atomically (temporary file + rename) so a crash never leaves a half-written dataset.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
from collections import Counter
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

import hil
from hil.atomic_file import atomic_write
from hil.dp.lattice import LatticeResult, LatticeSettings, solve_nodes
from hil.leg.params import LEG, Leg

Array = NDArray[np.float64]

FORMAT = "eiknn-dp-labels/1"
NODE_STEP = 2.0 / 124  # s: the paper's N = 125 nodes over a 2 s line (16.1 ms, docs/model.md §3.2)
PROVENANCE_KEYS = ("format", "leg_digest", "code_version", "created", "dp_settings", "node_step", "seed",
                   "trajectories", "counts", "skipped")
ARRAYS = {"inputs": (4, np.float64), "targets": (3, np.float64), "trajectory": (None, np.int32),
          "node": (None, np.int32), "t": (None, np.float64)}


class DatasetError(ValueError):
    """A label file that cannot be used; the message says which file, what is wrong and what to do."""


@dataclass(frozen=True)
class LabelSet:
    """M samples: ``inputs`` (M, 4) m, ``targets`` (M, 3) rad (θ*); per sample its trajectory and node index and node
    time (s); ``provenance`` (JSON-able dict, keys :data:`PROVENANCE_KEYS`)."""

    inputs: Array
    targets: Array
    trajectory: NDArray[np.int32]
    node: NDArray[np.int32]
    t: Array
    provenance: dict[str, Any]

    def __len__(self) -> int:
        return len(self.inputs)


def node_samples(X: Array, theta: Array) -> tuple[Array, Array]:
    """(inputs (N, 4), outputs (N, 3)) of one trajectory's DP nodes; the node before node 0 is node 0 (at rest)."""
    previous = np.concatenate([X[:1], X[:-1]])
    return np.concatenate([previous, X], axis=1), np.asarray(theta, dtype=float).copy()


def node_count(duration: float, node_step: float | None, n_nodes: int) -> int:
    """Nodes for a trajectory: ``n_nodes`` when no step is given, else enough for a spacing ≤ ``node_step``."""
    if node_step is None:
        return n_nodes
    return max(3, math.ceil(duration / node_step - 1e-9) + 1)


def label_trajectory(trajectory: Any, settings: LatticeSettings, node_step: float | None = NODE_STEP,
                     leg: Leg = LEG, guide: Any = None) -> LatticeResult:
    """The DP on one trajectory, on nodes spaced ≤ ``node_step`` (or ``settings.n_nodes`` when it is None).

    ``guide`` (an EIKNN network) with ``settings.reference_weight`` > 0 gives guided labels: the DP minimises the
    energy plus a prior towards the hip angles the network's exact closure takes on this trajectory. The DP optimum
    depends on the whole path while the network sees two samples (docs/model.md §3.6); labels pulled towards a
    posture the network can follow, and the network retrained on them, converge to a policy it can represent.
    """
    nodes = trajectory.resample(node_count(trajectory.duration, node_step, settings.n_nodes))
    reference = None
    if guide is not None and settings.reference_weight > 0.0:
        from hil.eiknn import EiknnSolver

        period = float(nodes.t[1] - nodes.t[0])
        previous = np.concatenate([nodes.X[:1], nodes.X[:-1]])
        solution = EiknnSolver(guide, "exact", leg, period=period).solve(previous, nodes.X)
        reference = solution.theta[:, 0]
        if not np.all(np.isfinite(reference)):  # where the network has no feasible pose: no prior there
            reference = np.where(np.isfinite(reference), reference, np.nanmean(reference))
    return solve_nodes(nodes.t, nodes.X, settings, leg, hip_reference=reference)


def _init_worker() -> None:
    import numba

    numba.set_num_threads(1)  # one process per core already; nested threads would only contend


def _label_job(job: tuple[Any, LatticeSettings, float | None, Leg, Any]) -> LatticeResult:
    return label_trajectory(*job)


def generate_labels(
    trajectories: Sequence[Any],
    settings: LatticeSettings | None = None,
    node_step: float | None = NODE_STEP,
    seed: int | None = None,
    workers: int | None = None,
    progress: Callable[[int], None] | None = None,
    leg: Leg = LEG,
    guide: Any = None,
) -> LabelSet:
    """Run the DP on every trajectory (in a process pool of ``workers``, default ``os.cpu_count()``) and collect
    the node samples. ``progress(1)`` is called after each trajectory. ``seed`` is recorded as provenance.
    ``guide``: an EIKNN network for guided labels (see :func:`label_trajectory`)."""
    settings = LatticeSettings() if settings is None else settings
    workers = (os.cpu_count() or 1) if workers is None else workers
    jobs = [(trajectory, settings, node_step, leg, guide) for trajectory in trajectories]
    results: list[LatticeResult] = []
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            results.append(_label_job(job))
            if progress is not None:
                progress(1)
    else:
        # spawn, not fork: forking a process whose numba OpenMP threads have run aborts the child
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=context, initializer=_init_worker) as pool:
            for result in pool.map(_label_job, jobs):
                results.append(result)
                if progress is not None:
                    progress(1)
    labels = assemble(trajectories, results, settings, node_step, seed, leg)
    if guide is not None:
        labels.provenance["guide"] = {"hidden": guide.hidden, "weight": settings.reference_weight,
                                      "training": guide.provenance.get("training", {})}
    return labels


def assemble(trajectories: Sequence[Any], results: Sequence[LatticeResult], settings: LatticeSettings,
             node_step: float | None, seed: int | None, leg: Leg = LEG) -> LabelSet:
    """Samples and provenance from DP results (pure)."""
    inputs, outputs, traj_index, node_index, times = [], [], [], [], []
    skipped: list[dict[str, str]] = []
    for i, (trajectory, result) in enumerate(zip(trajectories, results, strict=True)):
        if not result.feasible:
            skipped.append({"name": str(trajectory.name), "reason": result.reason})
            continue
        x_in, y_out = node_samples(result.X, result.theta)
        inputs.append(x_in)
        outputs.append(y_out)
        traj_index.append(np.full(len(x_in), i, dtype=np.int32))
        node_index.append(np.arange(len(x_in), dtype=np.int32))
        times.append(result.t)

    def stack(parts: list[np.ndarray], width: int | None, dtype: type) -> np.ndarray:
        if parts:
            return np.concatenate(parts).astype(dtype)
        return np.zeros((0,) if width is None else (0, width), dtype=dtype)

    labels_in = stack(inputs, 4, np.float64)
    reasons = Counter(entry["reason"].split(":")[1].split("(")[0].strip() for entry in skipped)
    provenance = label_provenance(settings.as_dict(), node_step, seed, trajectories, len(labels_in), skipped,
                                  dict(reasons), leg)  # fmt: skip
    return LabelSet(inputs=labels_in, targets=stack(outputs, 3, np.float64),
                    trajectory=stack(traj_index, None, np.int32), node=stack(node_index, None, np.int32),
                    t=stack(times, None, np.float64), provenance=provenance)


def label_provenance(settings: dict[str, Any], node_step: float | None, seed: int | None,
                     trajectories: Sequence[Any], samples: int, skipped: list[dict[str, str]] | None = None,
                     skip_reasons: dict[str, int] | None = None, leg: Leg = LEG) -> dict[str, Any]:
    """The provenance every label file carries (:data:`PROVENANCE_KEYS`); ``settings`` says how the labels
    were made (the DP settings, or those of the energy field)."""
    skipped = skipped or []
    return {
        "format": FORMAT,
        "leg_digest": leg.digest(),
        "code_version": hil.__version__,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "dp_settings": settings,
        "node_step": node_step,
        "seed": seed,
        "trajectories": [str(trajectory.name) for trajectory in trajectories],
        "counts": {"trajectories": len(trajectories), "feasible": len(trajectories) - len(skipped),
                   "skipped": len(skipped), "samples": samples, "skip_reasons": skip_reasons or {}},
        "skipped": skipped,
    }  # fmt: skip


def save_dataset(path: str | os.PathLike[str], labels: LabelSet) -> Path:
    """Write ``labels`` to ``path`` (.npz) atomically; returns the final path."""
    path = Path(path)
    if path.suffix != ".npz":
        raise DatasetError(f"{path}: label files end in .npz; choose a name like labels.npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path) as f:
        np.savez_compressed(f, inputs=labels.inputs, targets=labels.targets, trajectory=labels.trajectory,
                            node=labels.node, t=labels.t, provenance=np.array(json.dumps(labels.provenance)))
    return path


def load_dataset(path: str | os.PathLike[str], leg: Leg | None = LEG) -> LabelSet:
    """Read and validate a label file. With ``leg`` given, its parameter digest must match the file's.

    Raises :class:`DatasetError` saying what is wrong; no pickle is ever loaded.
    """
    path = Path(path)

    def fail(problem: str) -> DatasetError:
        return DatasetError(f"label file {path}: {problem}")

    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except FileNotFoundError:
        raise fail("does not exist; generate it with `hil dp --out FILE.npz`") from None
    except ValueError as exc:
        raise fail(f"holds objects that need pickle or is not an .npz archive ({exc}); regenerate it") from None
    except (OSError, EOFError) as exc:  # zip errors are OSError subclasses or BadZipFile
        raise fail(f"cannot be read as .npz ({exc}); regenerate it with `hil dp`") from None
    except Exception as exc:  # zipfile.BadZipFile and friends
        raise fail(f"is not a valid .npz archive ({exc}); regenerate it with `hil dp`") from None
    missing = [name for name in (*ARRAYS, "provenance") if name not in arrays]
    if missing:
        raise fail(f"lacks the arrays {missing}; it was not written by `hil dp`")
    rows = len(arrays["inputs"])
    for name, (width, dtype) in ARRAYS.items():
        value = arrays[name]
        shape = (rows,) if width is None else (rows, width)
        if value.shape != shape:
            raise fail(f"array {name!r} has shape {value.shape}, expected {shape}")
        if value.dtype != dtype:
            raise fail(f"array {name!r} has dtype {value.dtype}, expected {np.dtype(dtype)}")
        if value.dtype.kind == "f" and not np.all(np.isfinite(value)):
            raise fail(f"array {name!r} has {int((~np.isfinite(value)).sum())} non-finite values")
    try:
        provenance = json.loads(str(arrays["provenance"]))
    except json.JSONDecodeError as exc:
        raise fail(f"provenance is not valid JSON ({exc})") from None
    if not isinstance(provenance, dict):
        raise fail("provenance is not a JSON object")
    absent = [key for key in PROVENANCE_KEYS if key not in provenance]
    if absent:
        raise fail(f"provenance lacks {absent}")
    if provenance["format"] != FORMAT:
        raise fail(f"format {provenance['format']!r} is not {FORMAT!r}; regenerate it with this version's `hil dp`")
    if leg is not None and provenance["leg_digest"] != leg.digest():
        raise fail(f"was made for leg parameters {provenance['leg_digest']}, but the current ones are {leg.digest()}; "
                   "regenerate the labels with `hil dp`")
    return LabelSet(inputs=arrays["inputs"], targets=arrays["targets"], trajectory=arrays["trajectory"],
                    node=arrays["node"], t=arrays["t"], provenance=provenance)
