"""Fault injection for the simulated rig: what can go wrong, when, and how the firmware's outputs are bent by it.

A fault file (JSON or TOML) is a list of entries ``{at_s, until_s, kind, params}``; ``until_s`` may be omitted
(active until the end). JSON: a list, or ``{"faults": [...]}``. TOML: ``[[faults]]`` tables. Kinds and their
params (defaults in brackets):

- ``drop``: feedback frames lost on the bus, ``rate`` (probability per frame) [1.0]
- ``delay``: feedback frames arrive late, ``delay_s`` [0.002], ``jitter_s`` (uniform extra) [0.0]
- ``hold``: every ``every_s`` [1.5] (from ``at_s``) the frames of the last ``hold_s`` [0.04] are held and released
  together at the end (a USB-CAN adapter's latency timer, a loaded PC), while the plant moves on
- ``corrupt_checksum``: the CRC byte is wrong, ``rate`` [1.0]
- ``bit_flip``: one random bit of data bytes 1..7 flips after the CRC was computed, ``rate`` [1.0]
- ``stuck_sensor``: ``hdu`` (1..3), ``signal`` ("displacement", "p1", "p2") holds the value it had at ``at_s``
- ``sensor_spike``: ``hdu``, ``signal``, ``magnitude`` (m or Pa) added with probability ``rate`` [0.01]
- ``pressure_sensor_failure``: ``hdu``, ``chamber`` (1 or 2) reads 0 Pa and FaultSensor is raised
- ``bus_silence``: nothing is sent or received
- ``counter_restart``: a firmware reset at ``at_s`` (counters from 0, Booting for 0.5 s, valves to null)
- ``valve_saturation``: applied commands are clipped to ±``limit_V`` [5.0]

A bad file raises :class:`FaultFileError` naming the file, the entry and what to fix.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

SIGNALS = ("displacement", "p1", "p2")

# kind -> {param: default}; None marks a required parameter
KINDS: dict[str, dict[str, Any]] = {
    "drop": {"rate": 1.0},
    "delay": {"delay_s": 0.002, "jitter_s": 0.0},
    "hold": {"hold_s": 0.04, "every_s": 1.5},
    "corrupt_checksum": {"rate": 1.0},
    "bit_flip": {"rate": 1.0},
    "stuck_sensor": {"hdu": None, "signal": "displacement"},
    "sensor_spike": {"hdu": None, "signal": "displacement", "magnitude": None, "rate": 0.01},
    "pressure_sensor_failure": {"hdu": None, "chamber": 1},
    "bus_silence": {},
    "counter_restart": {},
    "valve_saturation": {"limit_V": 5.0},
}
INSTANT_KINDS = frozenset({"counter_restart"})


class FaultFileError(ValueError):
    """A fault file or entry that cannot be used; the message says which entry and what to change."""


@dataclass(frozen=True)
class Fault:
    kind: str
    at_s: float = 0.0
    until_s: float = math.inf
    params: Mapping[str, Any] = field(default_factory=dict)

    def active(self, t: float) -> bool:
        return self.at_s <= t < self.until_s

    def __getitem__(self, name: str) -> Any:
        return self.params[name]


def make_fault(entry: Mapping[str, Any], where: str = "fault") -> Fault:
    """Validate one entry (a mapping from a file or a test) into a Fault; raise FaultFileError naming ``where``."""
    if not isinstance(entry, Mapping):
        raise FaultFileError(f"{where}: expected a table/object with at_s, until_s, kind, params; got {entry!r}")
    unknown = set(entry) - {"at_s", "until_s", "kind", "params"}
    if unknown:
        raise FaultFileError(f"{where}: unknown key(s) {sorted(unknown)}; allowed: at_s, until_s, kind, params")
    kind = entry.get("kind")
    if kind not in KINDS:
        raise FaultFileError(f"{where}: unknown kind {kind!r}; choose one of {', '.join(KINDS)}")
    where = f"{where} (kind {kind!r})"
    at_s = _number(entry.get("at_s", 0.0), f"{where}: at_s")
    until_s = _number(entry.get("until_s", math.inf), f"{where}: until_s")
    if at_s < 0.0 or until_s <= at_s:
        raise FaultFileError(f"{where}: need 0 <= at_s < until_s, got at_s={at_s}, until_s={until_s}")
    given = entry.get("params", {})
    if not isinstance(given, Mapping):
        raise FaultFileError(f"{where}: params must be a table/object, got {given!r}")
    spec = KINDS[kind]
    extra = set(given) - set(spec)
    if extra:
        allowed = ", ".join(spec) or "none"
        raise FaultFileError(f"{where}: unknown parameter(s) {sorted(extra)}; allowed: {allowed}")
    params = {name: given.get(name, default) for name, default in spec.items()}
    missing = [name for name, value in params.items() if value is None]
    if missing:
        raise FaultFileError(f"{where}: missing required parameter(s) {missing}")
    _check_params(kind, params, where)
    return Fault(kind=kind, at_s=at_s, until_s=until_s, params=params)


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or math.isnan(value):
        raise FaultFileError(f"{where} must be a number, got {value!r}")
    return float(value)


def _check_params(kind: str, params: dict[str, Any], where: str) -> None:
    for name in ("rate",):
        if name in params:
            rate = _number(params[name], f"{where}: {name}")
            if not 0.0 <= rate <= 1.0:
                raise FaultFileError(f"{where}: rate is a probability in [0, 1], got {rate}")
            params[name] = rate
    for name in ("delay_s", "jitter_s", "magnitude", "limit_V"):
        if name in params:
            params[name] = _number(params[name], f"{where}: {name}")
            if name != "magnitude" and params[name] < 0.0:
                raise FaultFileError(f"{where}: {name} must be >= 0, got {params[name]}")
    if kind == "hold":
        hold, every = (_number(params[k], f"{where}: {k}") for k in ("hold_s", "every_s"))
        if not 0.0 < hold < every:
            raise FaultFileError(f"{where}: need 0 < hold_s < every_s, got hold_s={hold}, every_s={every}")
        params["hold_s"], params["every_s"] = hold, every
    if "hdu" in params and params["hdu"] not in (1, 2, 3):
        raise FaultFileError(f"{where}: hdu must be 1 (hip), 2 (knee) or 3 (ankle), got {params['hdu']!r}")
    if "signal" in params and params["signal"] not in SIGNALS:
        raise FaultFileError(f"{where}: signal must be one of {', '.join(SIGNALS)}, got {params['signal']!r}")
    if "chamber" in params and params["chamber"] not in (1, 2):
        raise FaultFileError(f"{where}: chamber must be 1 (cap) or 2 (rod), got {params['chamber']!r}")


def load_faults(path: Path | str) -> list[Fault]:
    """Read a JSON (``.json``) or TOML (any other suffix) fault file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise FaultFileError(f"fault file {path}: cannot read it ({exc.strerror})") from exc
    try:
        data: Any = json.loads(text) if path.suffix.lower() == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise FaultFileError(f"fault file {path}: not valid {path.suffix.lstrip('.') or 'TOML'}: {exc}") from exc
    return parse_faults(data, str(path))


def parse_faults(data: Any, source: str = "faults") -> list[Fault]:
    """A list of entries, or a mapping with a ``faults`` list, into Faults."""
    if isinstance(data, Mapping):
        if set(data) != {"faults"}:
            raise FaultFileError(f"{source}: expected a top-level 'faults' list, got keys {sorted(data)}")
        data = data["faults"]
    if not isinstance(data, Sequence) or isinstance(data, str):
        raise FaultFileError(f"{source}: expected a list of fault entries")
    return [make_fault(entry, f"{source}: entry {index + 1}") for index, entry in enumerate(data)]


class FaultSchedule:
    """The faults of one run, asked by time. Instant kinds fire once, when the clock first passes at_s."""

    def __init__(self, faults: Sequence[Fault] = ()) -> None:
        self.faults = list(faults)
        self._fired: set[int] = set()

    def active(self, t: float, kind: str) -> list[Fault]:
        return [f for f in self.faults if f.kind == kind and f.kind not in INSTANT_KINDS and f.active(t)]

    def any_active(self, t: float, kind: str) -> bool:
        return bool(self.active(t, kind))

    def fire(self, t: float, kind: str) -> list[Fault]:
        """Instant faults of ``kind`` whose at_s has been reached and that have not fired yet."""
        due = []
        for index, f in enumerate(self.faults):
            if f.kind == kind and index not in self._fired and f.at_s <= t:
                self._fired.add(index)
                due.append(f)
        return due
