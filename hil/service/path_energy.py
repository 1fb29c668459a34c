"""The saving, live: the model-P energy that each IK method spends on the foot path the service runs.

When the trajectory is loaded its whole path is known, so exact-closure EIKNN, the geometric constraint, DLS and the
lattice DP are run on it once by ``hil evaluate``'s own functions (:func:`run_method` and :func:`score` of
:mod:`hil.offline.evaluate`, on the same 1 ms grid). That takes seconds (DLS integrates in Python, the DP is a few
hundred nodes), so :class:`PathEnergyJob` runs it in a child process started at load: neither the cycle's thread
nor the interpreter lock is held by it. The cycle only looks up each method's cumulative energy at its sample
index, from the cycle the result arrives on; a lockstep run waits for it before its first cycle (deterministic).

The path is the one the cycle indexes (:class:`TrajectorySource`): a looped cyclic trajectory wraps around, a
looped open one runs forward then back (one pass = there and back), an unlooped one holds its end. Passes after the
first repeat the first one's figures (each method is scored on one pass from its own start pose).
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.cycle.trajectory_source import TrajectorySource
from hil.eiknn import Eiknn
from hil.leg.params import LEG, Leg
from hil.offline.evaluate import RATE_DT, EvaluateSettings, run_method, score
from hil.trajectory.foot import FootTrajectory

Array = NDArray[np.float64]

# the methods compared on the service's path: the key in /energy and `hil demo --json` is the evaluate method name;
# with control.planner = "dp" the planner's own ("dp_planner") joins them
PATH_METHODS: tuple[str, ...] = ("eiknn_exact", "geometric", "dls", "dp")
PLANNER_METHOD = "dp_planner"
_LABELS = {"eiknn_exact": "EIKNN", "dp_planner": "DP planner", "geometric": "geometric", "dls": "DLS", "dp": "DP"}


def service_path(trajectory: FootTrajectory, loop: bool, dt: float = RATE_DT) -> FootTrajectory:
    """One pass of the path the cycle follows, on a ``dt`` grid: the trajectory itself, or there and back."""
    if not loop or trajectory.cyclic:
        return trajectory.resample_dt(dt)
    D = trajectory.duration
    n = max(2, round(2 * D / dt))
    t = np.linspace(0.0, 2 * D, n + 1)
    back = t > D
    tau = np.where(back, 2 * D - t, t)
    sign = np.where(back, -1.0, 1.0)[:, None]
    return FootTrajectory(name=f"{trajectory.name} (there and back)", source=trajectory.source, t=t,
                          X=trajectory.position(tau), X_dot=sign * trajectory.velocity(tau),
                          X_ddot=trajectory.acceleration(tau), cyclic=True)  # fmt: skip


@dataclass(frozen=True, eq=False)
class PathEnergy:
    """Cumulative model-P energy per method at every control sample of one pass (None: the method leaves the limits
    somewhere on the pass, so it is no reference)."""

    cumulative: dict[str, Array | None]  # J at samples 0..n_pass (n_pass + 1 values)
    n_pass: int  # control samples per pass
    looped: bool  # False: the path holds its end after the pass
    period: float  # s between samples (the control period)
    reasons: dict[str, str]  # why a method has no figure
    seconds: float  # wall time of the computation at load

    def __post_init__(self) -> None:
        object.__setattr__(self, "_lists", None)

    def prepare(self) -> PathEnergy:
        """Turn the arrays into lists of floats once, off the cycle (the job's reader thread does it): a lookup is
        then a few list indexings (about 3 µs for four methods against 6-13 µs on numpy arrays), and the table still
        crosses from the child as compact arrays."""
        if self._lists is None:  # type: ignore[has-type]
            lists = {m: None if c is None else c.tolist() for m, c in self.cumulative.items()}
            object.__setattr__(self, "_lists", lists)
        return self

    def at(self, k: int) -> dict[str, float | None]:
        """Energy (J) each method spends from the start of the motion to control sample k."""
        passes, r = divmod(max(k, 0), self.n_pass) if self.looped else (0, min(max(k, 0), self.n_pass))
        lists: dict[str, list[float] | None] = self.prepare()._lists  # type: ignore[attr-defined]
        return {m: None if c is None else passes * c[-1] + c[r] for m, c in lists.items()}


def sample_times(source: TrajectorySource) -> Array:
    """Time along :func:`service_path` of each control sample of one pass, and of the pass's end (n_pass + 1)."""
    T, D = source.period, source.trajectory.duration
    n_pass = len(source.samples) if source.loop else len(source.samples) - 1
    k = np.arange(n_pass + 1)
    if source.loop and not source.trajectory.cyclic:
        # forward: sample k is t = kT; back: sample k repeats forward sample 2(n−1) − k, mirrored about t = D
        n_fwd = len(source.samples) // 2
        return np.where(k <= n_fwd, k * T, 2 * D - (2 * n_fwd - k) * T)
    t = k * T
    if source.loop:
        t[-1] = D  # the wrap-around: the pass ends where the cyclic trajectory does
    return np.minimum(t, D)


_SETTINGS = EvaluateSettings(methods=PATH_METHODS)


def path_energy(source: TrajectorySource, net: Eiknn, settings: EvaluateSettings = _SETTINGS,
                leg: Leg = LEG) -> PathEnergy:  # fmt: skip
    """Run and score ``settings.methods`` on the service's path (see the module docstring)."""
    started = time.perf_counter()
    path = service_path(source.trajectory, source.loop)
    t_k = sample_times(source)
    cumulative: dict[str, Array | None] = {}
    reasons: dict[str, str] = {}
    for method in settings.methods:
        # exact closure from the start the cycle takes on this path (chosen at load, or the start network's), with
        # the trim it takes (or none)
        start = "network" if source.start_theta1 is None else source.start_theta1
        trim = "none" if source.accel_trim is None else source.accel_trim
        theta, reason, extra = run_method(method, path, net, settings, leg, start=start, trim=trim)
        run = score(method, path, theta, reason, extra, leg)
        if run.cumulative_energy_P is None or not run.score.within_limits:
            cumulative[method] = None
            reasons[method] = run.score.reason or "outside the limits"
        else:
            cumulative[method] = np.interp(t_k, path.t, run.cumulative_energy_P)
    return PathEnergy(cumulative, len(t_k) - 1, source.loop, source.period, reasons,
                      time.perf_counter() - started)


def _work(send: Connection, source: TrajectorySource, net: Eiknn, methods: tuple[str, ...], leg: Leg) -> None:
    os.nice(10)  # below the service: on a busy machine the cycle gets the cores first
    try:
        send.send(("ok", path_energy(source, net, EvaluateSettings(methods=methods), leg)))
    except Exception as exc:  # any failure goes to the parent, which carries on without the comparison
        send.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        send.close()


class PathEnergyJob:
    """:func:`path_energy` in a child process (spawned: no threads of the parent are copied), its result taken in by
    a reader thread that waits on the pipe with the interpreter lock released. :meth:`get` is an attribute read (the
    cycle calls it); :meth:`wait` blocks. A failure is kept in ``error`` (the service runs on without the
    comparison)."""

    def __init__(self, source: TrajectorySource, net: Eiknn, methods: tuple[str, ...] = PATH_METHODS,
                 leg: Leg = LEG) -> None:  # fmt: skip
        context = multiprocessing.get_context("spawn")
        self._recv, send = context.Pipe(duplex=False)
        self._process = context.Process(target=_work, args=(send, source, net, methods, leg),
                                        name="hil-path-energy", daemon=True)  # fmt: skip
        self.result: PathEnergy | None = None
        self.error: str | None = None
        self._done = threading.Event()
        self._process.start()
        send.close()
        self._reader = threading.Thread(target=self._read, name="hil-path-energy-reader", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        try:
            kind, value = self._recv.recv()
        except (EOFError, OSError):
            kind, value = "error", "the path-energy process ended without a result"
        finally:
            self._recv.close()
        if kind == "ok":
            self.result = value.prepare()
        else:
            self.error = value
        self._done.set()
        self._process.join(5.0)

    def get(self) -> PathEnergy | None:
        """The result if it has arrived, else None (never blocks)."""
        return self.result

    def wait(self, timeout: float | None = None) -> PathEnergy | None:
        self._done.wait(timeout)
        return self.result

    def close(self) -> None:
        """Stop the child if it still runs (a service stopped before the comparison was done)."""
        if self._process.is_alive():
            self._process.terminate()
        self._process.join(5.0)
        self._reader.join(5.0)


def energy_line(path_J: dict[str, Any], ours: str = "eiknn_exact") -> str:
    """``EIKNN 7.9 J; geometric 10.0 J (-21 %), ...``: what the service's method (``ours``) spends on the path, and
    how much less (−) or more than each other method there."""
    mine = path_J.get(ours)
    head = f"{_LABELS[ours]} " + ("outside the limits" if mine is None else f"{mine:.2f} J")
    parts = []
    for method, label in _LABELS.items():
        if method == ours or method not in path_J:
            continue
        value = path_J[method]
        if value is None:
            parts.append(f"{label} outside the limits")
        elif mine is None or value == 0.0:
            parts.append(f"{label} {value:.2f} J")
        else:
            parts.append(f"{label} {value:.2f} J ({100.0 * (mine - value) / value:+.0f} %)")
    return head + ("; " + ", ".join(parts) if parts else "")
