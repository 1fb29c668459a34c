"""Counting numba's compiles: a compile in a running loop is a stall of seconds, so each command that runs one
compiles or loads its kernels first (:mod:`hil.service.warmup` for the service, :mod:`firmware_sim.warmup` for the
rig) and then counts what still compiles. A floor below both: it knows numba and the cache, nothing of the service or
the rig.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from typing import Any

from numba.core import event

log = logging.getLogger("hil.warmup")  # the name the compile warnings have always carried


class CompileWatch(event.Listener):
    """Counts the kernels numba compiles while installed (cache loads are not compiles); ``warn``: log each one
    (a compile in the running loop is a defect; in the warm-up it is the point)."""

    def __init__(self, warn: bool = True) -> None:
        self._lock = threading.Lock()
        self.warn = warn
        self.compiled: list[str] = []

    def on_start(self, ev: event.Event) -> None:
        dispatcher = ev.data.get("dispatcher") if isinstance(ev.data, dict) else None
        name = getattr(getattr(dispatcher, "py_func", None), "__qualname__", repr(dispatcher))
        with self._lock:
            self.compiled.append(name)
        if self.warn:
            log.warning("compiling the numba kernel %s while running: the warm-up missed it (a stall of seconds)", name)

    def on_end(self, ev: event.Event) -> None:
        pass

    def __enter__(self) -> CompileWatch:
        event.register("numba:compile", self)
        return self

    def __exit__(self, *exc: object) -> None:
        event.unregister("numba:compile", self)


@dataclass(frozen=True)
class WarmUp:
    seconds: float
    compiled: tuple[str, ...]  # kernels compiled now (not found in the cache)
    cache: str

    def as_dict(self) -> dict[str, Any]:
        return {"seconds": self.seconds, "compiled": len(self.compiled), "cache": self.cache}
