"""EIKNN model files: a plain ``.npz`` of float64 arrays plus a JSON metadata blob, loaded without pickle.

Layout (format 1): arrays ``W1 (h,4) b1 (h,) W2 (3,h) b2 (3,) in_lo in_hi (4,) out_lo out_hi (3,)`` and ``meta``, a
uint8 array holding UTF-8 JSON: ``{"format": 1, "hidden": h, "params_digest", "limits", "provenance"}``.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from hil.atomic_file import atomic_write
from hil.eiknn.network import N_IN, N_OUT, Eiknn
from hil.leg.params import LEG, Leg

FORMAT = 1
DEFAULT_MODEL = Path(__file__).resolve().parent.parent / "models" / "eiknn_default.npz"
_SHAPES = {"W1": ("h", N_IN), "b1": ("h",), "W2": (N_OUT, "h"), "b2": (N_OUT,), "in_lo": (N_IN,), "in_hi": (N_IN,),
           "out_lo": (N_OUT,), "out_hi": (N_OUT,)}  # fmt: skip
MAX_HIDDEN = 256


class ModelFileError(ValueError):
    """A model file that cannot be used; the message names the file and the problem."""


def save_model(path: str | os.PathLike[str], net: Eiknn, leg: Leg = LEG) -> Path:
    """Write atomically (temp file, fsync, rename), so a crash never leaves half a model behind."""
    path = Path(path)
    meta = {
        "format": FORMAT,
        "hidden": net.hidden,
        "params_digest": leg.digest(),
        "limits": {"theta_min": list(leg.limits.theta_min), "theta_max": list(leg.limits.theta_max),
                   "s_min": leg.limits.s_min, "s_max": leg.limits.s_max},
        "provenance": net.provenance,
    }  # fmt: skip
    arrays = {name: np.asarray(getattr(net, name), dtype=np.float64) for name in _SHAPES}
    arrays["meta"] = np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path) as fh:
        np.savez(fh, **arrays)
    return path


def load_model(path: str | os.PathLike[str] | None = None, leg: Leg = LEG) -> Eiknn:
    """Load and validate a model file (default: the shipped model). Raises :class:`ModelFileError`."""
    path = Path(DEFAULT_MODEL if path is None else path)
    where = f"model file {path}"
    if not path.is_file():
        raise ModelFileError(f"{where}: not found; train one with `hil train` or omit --model for the shipped model")
    if not zipfile.is_zipfile(path):
        raise ModelFileError(f"{where}: not an .npz archive (pickles and other formats are refused for safety)")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except (ValueError, OSError, zipfile.BadZipFile, KeyError) as exc:
        raise ModelFileError(f"{where}: unreadable ({exc}); pickled objects are refused") from None
    missing = sorted(set(_SHAPES) - set(arrays)) + ([] if "meta" in arrays else ["meta"])
    if missing:
        raise ModelFileError(f"{where}: missing arrays {', '.join(missing)}")
    meta = _metadata(arrays.pop("meta"), where)
    hidden = arrays["W1"].shape[0] if arrays["W1"].ndim == 2 else -1
    if not 1 <= hidden <= MAX_HIDDEN or meta.get("hidden") != hidden:
        raise ModelFileError(f"{where}: hidden size {hidden} does not match metadata {meta.get('hidden')!r}")
    for name, spec in _SHAPES.items():
        want = tuple(hidden if d == "h" else d for d in spec)
        arr = arrays[name]
        if arr.shape != want or arr.dtype != np.float64:
            raise ModelFileError(f"{where}: array {name} has shape {arr.shape} {arr.dtype}, expected {want} float64")
        if not np.all(np.isfinite(arr)):
            raise ModelFileError(f"{where}: array {name} contains NaN or infinity")
    if np.any(arrays["in_hi"] <= arrays["in_lo"]) or np.any(arrays["out_hi"] <= arrays["out_lo"]):
        raise ModelFileError(f"{where}: normalisation ranges are empty (hi <= lo)")
    if meta.get("params_digest") != leg.digest():
        raise ModelFileError(
            f"{where}: trained for leg parameters {meta.get('params_digest')}, but this leg is {leg.digest()}; "
            "retrain with `hil dp` and `hil train` for these parameters"
        )
    return Eiknn(**{name: arrays[name] for name in _SHAPES}, provenance=dict(meta.get("provenance", {})))


def _metadata(raw: np.ndarray, where: str) -> dict[str, Any]:
    if raw.dtype != np.uint8 or raw.ndim != 1:
        raise ModelFileError(f"{where}: metadata is not a UTF-8 JSON byte array")
    try:
        meta = json.loads(raw.tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelFileError(f"{where}: metadata is not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ModelFileError(f"{where}: unsupported format {meta.get('format') if isinstance(meta, dict) else meta!r}, "
                             f"expected {FORMAT}")  # fmt: skip
    return meta
