"""EIKNN model files: a plain ``.npz`` of float64 arrays plus a JSON metadata blob, loaded without pickle.

Format 1, the paper's network: arrays ``W1 (h,4) b1 (h,) W2 (3,h) b2 (3,) in_lo in_hi (4,) out_lo out_hi (3,)`` and
``meta``, a uint8 array holding UTF-8 JSON: ``{"format": 1, "hidden": h, "params_digest", "limits", "provenance"}``.

Format 2, the policy network (hil.eiknn.policy): per MLP (``policy``, ``start``) arrays ``<mlp>_W1 <mlp>_b1 <mlp>_W2
<mlp>_b2 <mlp>_W3 <mlp>_b3 <mlp>_in_lo <mlp>_in_hi``; ``meta`` adds ``"kind": "policy"``, ``"inputs"`` and
``"start_inputs"`` (the feature names, in order), ``"preview_offsets_s"``, ``"hidden"`` {mlp: [h1, h2]} and
``"output_range"`` {mlp: [lo, hi]} (θ̇1 rad/s, θ1 rad).

``params_digest`` is the :meth:`~hil.leg.params.Leg.digest` of the leg the network was trained on (the nominal one,
or a leg file's: ``hil policy --leg``, ``hil train --leg``); every file written since the first records it, and
the loaded network carries it as ``trained_leg``. Loading for another leg is refused unless the caller accepts it
(``any_leg``: the service and ``hil evaluate``, which then warn).
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from hil.atomic_file import atomic_write
from hil.eiknn.network import N_IN, N_OUT, Eiknn
from hil.eiknn.policy import Mlp, PolicyNet, feature_names, start_feature_names
from hil.leg.params import LEG, Leg

FORMAT = 1
POLICY_FORMAT = 2
DEFAULT_MODEL = Path(__file__).resolve().parent.parent / "models" / "eiknn_default.npz"
PAPER_MODEL = DEFAULT_MODEL.parent / "eiknn_paper.npz"  # the paper's 4-input network (format 1)
# The model the service drives the leg with when its configuration names none: the policy network. (It was kept off
# the service twice, for reasons that did not hold: the start-up and load checks solved the path without the preview
# the cycle gives it (0.109 m/s and 45 m/s² on the shipped random path; with the preview, 0.080 m/s and 0.50 m/s²);
# and real-time demo faults that the paper's network showed too on a machine slowed 3x. Measured in lockstep, the
# policy costs the cycle 5 µs more than the paper's network at 200 Hz, within the noise of a 2.5 ms cycle:
# hil/bench/stages.py, docs/offline.md.)
SERVICE_MODEL = DEFAULT_MODEL
MAX_OFFSETS = 16
MAX_PREVIEW_S = 10.0
_SHAPES = {"W1": ("h", N_IN), "b1": ("h",), "W2": (N_OUT, "h"), "b2": (N_OUT,), "in_lo": (N_IN,), "in_hi": (N_IN,),
           "out_lo": (N_OUT,), "out_hi": (N_OUT,)}  # fmt: skip
MAX_HIDDEN = 256


class ModelFileError(ValueError):
    """A model file that cannot be used; the message names the file and the problem."""


def _limits(leg: Leg) -> dict[str, Any]:
    return {"theta_min": list(leg.limits.theta_min), "theta_max": list(leg.limits.theta_max),
            "s_min": leg.limits.s_min, "s_max": leg.limits.s_max}


def save_model(path: str | os.PathLike[str], net: Eiknn | PolicyNet, leg: Leg = LEG) -> Path:
    """Write atomically (temp file, fsync, rename), so a crash never leaves half a model behind."""
    path = Path(path)
    if isinstance(net, PolicyNet):
        return _save_policy(path, net, leg)
    meta = {
        "format": FORMAT,
        "hidden": net.hidden,
        "params_digest": leg.digest(),
        "limits": _limits(leg),
        "provenance": net.provenance,
    }  # fmt: skip
    arrays = {name: np.asarray(getattr(net, name), dtype=np.float64) for name in _SHAPES}
    arrays["meta"] = np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path) as fh:
        np.savez(fh, **arrays)
    return path


def load_model(path: str | os.PathLike[str] | None = None, leg: Leg = LEG, any_leg: bool = False) -> Eiknn | PolicyNet:
    """Load and validate a model file (default: the shipped model). Raises :class:`ModelFileError`, also when the
    network was trained on another leg than ``leg``, unless ``any_leg`` (then compare its ``trained_leg``)."""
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
    if "meta" not in arrays:
        raise ModelFileError(f"{where}: missing arrays meta")
    meta = _metadata(arrays.pop("meta"), where)
    trained = meta.get("params_digest")
    trained = trained if isinstance(trained, str) else None
    if not any_leg and trained != leg.digest():
        raise ModelFileError(
            f"{where}: trained for leg parameters {trained}, but this leg is {leg.digest()}; "
            "retrain with `hil dp` and `hil train` (or `hil policy`) for these parameters (--leg FILE)"
        )
    if meta["format"] == POLICY_FORMAT:
        return _load_policy(arrays, meta, where, trained)
    missing = sorted(set(_SHAPES) - set(arrays))
    if missing:
        raise ModelFileError(f"{where}: missing arrays {', '.join(missing)}")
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
    return Eiknn(**{name: arrays[name] for name in _SHAPES}, provenance=dict(meta.get("provenance", {})),
                 trained_leg=trained)


def load_paper_model(path: str | os.PathLike[str] | None = None, leg: Leg = LEG, any_leg: bool = False) -> Eiknn:
    """The paper's 4-input network (default: the shipped paper-faithful model)."""
    net = load_model(PAPER_MODEL if path is None else path, leg, any_leg)
    if not isinstance(net, Eiknn):
        raise ModelFileError(f"model file {path}: a policy network, not the paper's 4-input network")
    return net


_MLPS = ("policy", "start")
_LAYERS = ("W1", "b1", "W2", "b2", "W3", "b3")


def _save_policy(path: Path, net: PolicyNet, leg: Leg) -> Path:
    arrays: dict[str, np.ndarray] = {}
    for name in _MLPS:
        mlp: Mlp = getattr(net, name)
        if len(mlp.weights) != 3:
            raise ValueError(f"policy model: the {name} network must have two hidden layers")
        for i, (W, b) in enumerate(zip(mlp.weights, mlp.biases, strict=True)):
            arrays[f"{name}_W{i + 1}"], arrays[f"{name}_b{i + 1}"] = np.asarray(W, float), np.asarray(b, float)
        arrays[f"{name}_in_lo"], arrays[f"{name}_in_hi"] = np.asarray(mlp.in_lo, float), np.asarray(mlp.in_hi, float)
    meta = {"format": POLICY_FORMAT, "kind": "policy", "params_digest": leg.digest(), "limits": _limits(leg),
            "inputs": feature_names(net.offsets, net.band), "start_inputs": start_feature_names(net.offsets),
            "band_inputs": net.band,
            "preview_offsets_s": list(net.offsets),
            "hidden": {name: getattr(net, name).hidden for name in _MLPS},
            "output_range": {name: [getattr(net, name).out_lo, getattr(net, name).out_hi] for name in _MLPS},
            "provenance": net.provenance}  # fmt: skip
    arrays["meta"] = np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path) as fh:
        np.savez(fh, **arrays)
    return path


def _load_policy(arrays: dict[str, np.ndarray], meta: dict[str, Any], where: str, trained: str | None) -> PolicyNet:
    offsets = meta.get("preview_offsets_s")
    if (not isinstance(offsets, list) or len(offsets) > MAX_OFFSETS
            or not all(isinstance(o, int | float) and 0.0 < o <= MAX_PREVIEW_S for o in offsets)
            or sorted(offsets) != offsets):  # fmt: skip
        raise ModelFileError(f"{where}: preview_offsets_s must be up to {MAX_OFFSETS} increasing offsets in "
                             f"(0, {MAX_PREVIEW_S:g}] s, got {offsets!r}")  # fmt: skip
    offsets_t = tuple(float(o) for o in offsets)
    band = meta.get("band_inputs", False)  # absent in the files written before the band inputs
    if not isinstance(band, bool):
        raise ModelFileError(f"{where}: band_inputs must be true or false, got {band!r}")
    expected = {"policy": feature_names(offsets_t, band), "start": start_feature_names(offsets_t)}
    if meta.get("inputs") != expected["policy"] or meta.get("start_inputs") != expected["start"]:
        raise ModelFileError(f"{where}: its inputs {meta.get('inputs')!r} are not this version's policy inputs "
                             f"{expected['policy']!r}; retrain it with `hil policy`")  # fmt: skip
    missing = [f"{m}_{k}" for m in _MLPS for k in (*_LAYERS, "in_lo", "in_hi") if f"{m}_{k}" not in arrays]
    if missing:
        raise ModelFileError(f"{where}: missing arrays {', '.join(missing)}")
    hidden, ranges = meta.get("hidden"), meta.get("output_range")
    mlps = {}
    for name in _MLPS:
        h = hidden.get(name) if isinstance(hidden, dict) else None
        out = ranges.get(name) if isinstance(ranges, dict) else None
        if (not isinstance(h, list) or len(h) != 2 or not all(isinstance(v, int) and 1 <= v <= MAX_HIDDEN for v in h)
                or not isinstance(out, list) or len(out) != 2
                or not all(isinstance(v, int | float) and math.isfinite(v) for v in out) or not out[1] > out[0]):
            raise ModelFileError(f"{where}: metadata of the {name} network (hidden {h!r}, output range {out!r}) is "
                                 "not two hidden sizes and an increasing finite range")  # fmt: skip
        n_in = len(expected[name])
        sizes = [n_in, *h, 1]
        shapes = {}
        for i in range(3):
            shapes[f"W{i + 1}"], shapes[f"b{i + 1}"] = (sizes[i + 1], sizes[i]), (sizes[i + 1],)
        shapes["in_lo"] = shapes["in_hi"] = (n_in,)
        for key, want in shapes.items():
            arr = arrays[f"{name}_{key}"]
            if arr.shape != want or arr.dtype != np.float64:
                raise ModelFileError(f"{where}: array {name}_{key} has shape {arr.shape} {arr.dtype}, expected "
                                     f"{want} float64 (the inputs {len(expected[name])} features)")  # fmt: skip
            if not np.all(np.isfinite(arr)):
                raise ModelFileError(f"{where}: array {name}_{key} contains NaN or infinity")
        if np.any(arrays[f"{name}_in_hi"] <= arrays[f"{name}_in_lo"]):
            raise ModelFileError(f"{where}: normalisation ranges of the {name} network are empty (hi <= lo)")
        mlps[name] = Mlp(weights=tuple(arrays[f"{name}_W{i}"] for i in (1, 2, 3)),
                         biases=tuple(arrays[f"{name}_b{i}"] for i in (1, 2, 3)), in_lo=arrays[f"{name}_in_lo"],
                         in_hi=arrays[f"{name}_in_hi"], out_lo=float(out[0]), out_hi=float(out[1]))  # fmt: skip
    return PolicyNet(policy=mlps["policy"], start=mlps["start"], offsets=offsets_t, band=band,
                     provenance=dict(meta.get("provenance", {})), trained_leg=trained)


def _metadata(raw: np.ndarray, where: str) -> dict[str, Any]:
    if raw.dtype != np.uint8 or raw.ndim != 1:
        raise ModelFileError(f"{where}: metadata is not a UTF-8 JSON byte array")
    try:
        meta = json.loads(raw.tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelFileError(f"{where}: metadata is not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") not in (FORMAT, POLICY_FORMAT):
        raise ModelFileError(f"{where}: unsupported format {meta.get('format') if isinstance(meta, dict) else meta!r}, "
                             f"expected {FORMAT} or {POLICY_FORMAT}")  # fmt: skip
    return meta
