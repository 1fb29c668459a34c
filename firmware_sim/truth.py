"""Ground truth of a run: the true states and, per HDU, the energies the controller's accounting should reproduce.

Per HDU, accumulated by the trapezoidal rule over the recorder's samples (the rig samples every 1 ms or faster):
- model P (paper, docs/model.md §2.6) on the true piston velocity and the true LuGre friction force, split into
  valve / pipe / friction, via ``hil.energy.losses.model_p_power``;
- model S on the true velocity with the swing load F_L = G(θ)/J_s of the true pose, ``model_s_power``;
- the hydraulic energy drawn from the supply, ∫ p_s q_s dt from the true valve flows (the return's p_0 not credited:
  firmware_sim/plant.py says why): integrated exactly inside the plant's RK4 (state ``E_drawn``), not sampled.
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from firmware_sim.plant import PlantState
from hil.energy.losses import model_p_power, model_s_power
from hil.leg.dynamics import cylinder_load
from hil.leg.params import Leg

SERIES_PERIOD = 0.01  # s between rows of the recorded time series (the energies use every sample)


@dataclass
class TruthRecorder:
    """Feed it :class:`PlantState` samples in time order; read energies or write a JSON file.

    Samples are buffered and the loss models evaluated on ``BATCH`` of them at once (the energy functions are
    vectorised; one call per 1 ms sample would cost more than the plant itself). Thread-safe: in ``hil demo`` the
    rig's thread records while the service's thread reads the energies (without the lock a read could integrate a
    half-appended buffer: a crash, or samples counted twice).
    """

    BATCH = 200

    leg: Leg
    detached: bool = False
    E_P_valve: np.ndarray = field(default_factory=lambda: np.zeros(3))
    E_P_pipe: np.ndarray = field(default_factory=lambda: np.zeros(3))
    E_P_friction: np.ndarray = field(default_factory=lambda: np.zeros(3))
    E_S_sum: np.ndarray = field(default_factory=lambda: np.zeros(3))
    E_drawn: np.ndarray = field(default_factory=lambda: np.zeros(3))
    series: list[dict[str, Any]] = field(default_factory=list)
    t_end: float = 0.0
    _buffer: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)
    _next_row: float = 0.0
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)

    def record(self, state: PlantState, u_applied: np.ndarray) -> None:
        with self._lock:
            self._buffer.append((state.t, state.v, state.F_f, state.theta))
            self.t_end = state.t
            self.E_drawn = state.E_drawn.copy()
            if len(self._buffer) > self.BATCH:
                self._flush_locked()
        if state.t >= self._next_row - 1e-12:
            self._next_row = state.t + SERIES_PERIOD
            self.series.append(
                {
                    "t": round(state.t, 9),
                    "x": state.x.tolist(),
                    "v": state.v.tolist(),
                    "p1": state.p1.tolist(),
                    "p2": state.p2.tolist(),
                    "theta": state.theta.tolist(),
                    "u": np.asarray(u_applied, dtype=float).tolist(),
                }
            )

    def _flush(self) -> None:
        with self._lock:
            self._flush_locked()

    def _flush_locked(self) -> None:
        """Integrate the buffered samples (trapezoid); keep the last one as the start of the next batch."""
        if len(self._buffer) < 2:
            return
        t = np.array([b[0] for b in self._buffer])
        v = np.array([b[1] for b in self._buffer])
        F_f = np.array([b[2] for b in self._buffer])
        theta = np.array([b[3] for b in self._buffer])
        p = model_p_power(v, F_f, leg=self.leg)
        F_L = np.zeros_like(v) if self.detached else cylinder_load(theta, leg=self.leg)
        s = model_s_power(v, F_L, leg=self.leg)
        w = np.diff(t)[:, None] * 0.5
        for total, power in ((self.E_P_valve, p.valve), (self.E_P_pipe, p.pipe), (self.E_P_friction, p.friction)):
            total += np.sum(w * (power[1:] + power[:-1]), axis=0)
        self.E_S_sum += np.sum(w * (s[1:] + s[:-1]), axis=0)
        self._buffer = self._buffer[-1:]

    @property
    def E_S(self) -> np.ndarray:
        """Model S energy per HDU, J."""
        with self._lock:
            self._flush_locked()
            return self.E_S_sum.copy()

    @property
    def E_P(self) -> np.ndarray:
        """Model P energy per HDU, J."""
        with self._lock:
            self._flush_locked()
            return self.E_P_valve + self.E_P_pipe + self.E_P_friction

    def summary(self) -> dict[str, Any]:
        self._flush()
        return {
            "t_end": self.t_end,
            "leg_digest": self.leg.digest(),
            "E_P": self.E_P.tolist(),
            "E_P_valve": self.E_P_valve.tolist(),
            "E_P_pipe": self.E_P_pipe.tolist(),
            "E_P_friction": self.E_P_friction.tolist(),
            "E_S": self.E_S.tolist(),
            "E_drawn": self.E_drawn.tolist(),
            "units": {"E_*": "J", "t": "s", "x": "m", "v": "m/s", "p1": "Pa", "p2": "Pa", "theta": "rad", "u": "V"},
        }

    def write(self, path: Path | str, extra: dict[str, Any] | None = None) -> None:
        """JSON: the summary, ``extra`` (e.g. firmware counters) and the 100 Hz series."""
        doc = {**self.summary(), **(extra or {}), "series": self.series}
        Path(path).write_text(json.dumps(doc, indent=1))
