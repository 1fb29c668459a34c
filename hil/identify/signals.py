"""What identification reads from the service's MCAP logs: per control cycle the measured HDU displacements and
chamber pressures (``/state``: s_meas, p1, p2) and the valve commands sent (``/command``: u, enabled).

Each file is read on its own (finished or crashed: every complete chunk, as ``hil report`` reads it), its two
channels joined by cycle number. A command sent at cycle k is what the valves hold until cycle k + 1 (the rig
applies a command when it arrives, and the next replaces it), so an *interval* k → k + 1 is usable when both cycles
are logged, consecutive and commanding. Intervals never span two files: several logs may be separate runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.cli import UsageError
from hil.service.log_records import load

Array = NDArray[np.float64]

MIN_INTERVALS = 500
"""Commanding intervals a log must hold at least (5 s at 100 Hz): below that no parameter is determined."""


class IdentifyInputError(UsageError):
    """A log that identification cannot use: one line that says what to log instead."""


@dataclass(frozen=True, eq=False)
class Signals:
    """Samples of all logs, stacked: times ``t`` (n,) s (each file's own clock), displacements ``x``, pressures
    ``p1``, ``p2`` (n, 3) m and Pa, commands ``u`` (n, 3) V held from t_k to t_{k+1}; ``step`` (n,) bool marks the
    samples k whose interval k → k + 1 is usable (same file, next cycle, both commanding, finite values)."""

    t: Array
    x: Array
    p1: Array
    p2: Array
    u: Array
    step: NDArray[np.bool_]
    sources: tuple[str, ...]

    @property
    def intervals(self) -> int:
        return int(np.count_nonzero(self.step))

    @property
    def seconds(self) -> float:
        """Commanded time covered by the usable intervals."""
        dt = np.diff(self.t)
        return float(np.sum(dt[self.step[:-1]]))


def _field(records: list[dict[str, Any]], name: str) -> Array:
    """A per-HDU field of every record as (n, 3) floats; a missing field or a None (the JSON form of NaN) is NaN."""
    out = np.full((len(records), 3), np.nan)
    for i, r in enumerate(records):
        value = r.get(name)
        if isinstance(value, list) and len(value) == 3:
            out[i] = [np.nan if v is None else float(v) for v in value]
    return out


def _one_file(path: Path) -> dict[str, Any]:
    log = load([path])  # refuses a missing file or one that is not MCAP, with one line
    state, command = log.get("/state", []), log.get("/command", [])
    if not state or not command:
        missing = " and ".join(ch for ch, r in (("/state", state), ("/command", command)) if not r)
        raise IdentifyInputError(f"{path}: no {missing} records; identification needs a service log (hil run or "
                                 "hil demo) with the sensors and the valve commands")
    by_cycle = {r["cycle"]: r for _, r in command if isinstance(r.get("cycle"), int)}
    rows = [(r, by_cycle[r["cycle"]]) for _, r in state if isinstance(r.get("cycle"), int) and r["cycle"] in by_cycle]
    rows.sort(key=lambda pair: pair[0]["cycle"])
    st = [s for s, _ in rows]
    cm = [c for _, c in rows]
    p1, p2 = _field(st, "p1"), _field(st, "p2")
    if not (np.isfinite(p1).any() and np.isfinite(p2).any()):
        raise IdentifyInputError(f"{path}: no chamber pressures in /state (p1, p2); identification needs them: log "
                                 "with the rig's pressure frames (a failed pressure sensor logs none)")
    cycle = np.array([s["cycle"] for s in st], dtype=np.int64)
    enabled = np.array([bool(c.get("enabled")) for c in cm])
    return {"t": np.array([float(s.get("t", np.nan)) for s in st]), "x": _field(st, "s_meas"), "p1": p1, "p2": p2,
            "u": _field(cm, "u"), "cycle": cycle, "enabled": enabled}  # fmt: skip


def read_signals(paths: list[Path]) -> Signals:
    """The stacked samples of ``paths`` (raises IdentifyInputError / UsageError with one line)."""
    parts = [_one_file(Path(p)) for p in paths]
    step = []
    for part in parts:
        ok = part["enabled"] & np.all(np.isfinite(part["x"]) & np.isfinite(part["p1"]) & np.isfinite(part["p2"])
                                      & np.isfinite(part["u"]), axis=1)  # fmt: skip
        s = np.zeros(len(ok), dtype=bool)
        s[:-1] = ok[:-1] & ok[1:] & (np.diff(part["cycle"]) == 1) & (np.diff(part["t"]) > 0)
        step.append(s)
    signals = Signals(
        t=np.concatenate([p["t"] for p in parts]),
        x=np.concatenate([p["x"] for p in parts]),
        p1=np.concatenate([p["p1"] for p in parts]),
        p2=np.concatenate([p["p2"] for p in parts]),
        u=np.concatenate([p["u"] for p in parts]),
        step=np.concatenate(step),
        sources=tuple(str(p) for p in paths),
    )
    if signals.intervals < MIN_INTERVALS:
        names = ", ".join(map(str, paths))
        raise IdentifyInputError(f"{names}: too short to identify anything ({signals.intervals} commanded control "
                                 f"intervals, {signals.seconds:.1f} s; at least {MIN_INTERVALS} needed); log a "
                                 "longer run of the excite path (hil ctl load --kind excite)")
    return signals
