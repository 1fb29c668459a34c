"""Ground truth of a run: the true states and, per HDU, the energies the controller's accounting should reproduce.

Per HDU, accumulated by the trapezoidal rule over the recorder's samples (the rig samples every 1 ms or faster):
- model P (paper, MODEL.md §2.6) on the true piston velocity and the true LuGre friction force, split into
  valve / pipe / friction, via ``hil.energy.losses.model_p_power``;
- model S on the true velocity with the swing load F_L = G(θ)/J_s of the true pose, ``model_s_power``;
- the hydraulic energy actually drawn, ∫ (p_s q_s − p_0 q_t) dt from the true valve flows: integrated exactly
  inside the plant's RK4 (state ``E_drawn``), not sampled.
"""

from __future__ import annotations

import json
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
    """Feed it :class:`PlantState` samples in time order; read energies or write a JSON file."""

    leg: Leg
    detached: bool = False
    E_P_valve: np.ndarray = field(default_factory=lambda: np.zeros(3))
    E_P_pipe: np.ndarray = field(default_factory=lambda: np.zeros(3))
    E_P_friction: np.ndarray = field(default_factory=lambda: np.zeros(3))
    E_S: np.ndarray = field(default_factory=lambda: np.zeros(3))
    E_drawn: np.ndarray = field(default_factory=lambda: np.zeros(3))
    series: list[dict[str, Any]] = field(default_factory=list)
    _last: tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
    _next_row: float = 0.0

    def record(self, state: PlantState, u_applied: np.ndarray) -> None:
        p = model_p_power(state.v, state.F_f, leg=self.leg)
        F_L = np.zeros(3) if self.detached else cylinder_load(state.theta, leg=self.leg)
        s = model_s_power(state.v, F_L, leg=self.leg)
        now = (state.t, np.asarray(p.valve), np.asarray(p.pipe), np.asarray(p.friction), np.asarray(s))
        if self._last is not None:
            dt = state.t - self._last[0]
            self.E_P_valve += 0.5 * dt * (self._last[1] + now[1])
            self.E_P_pipe += 0.5 * dt * (self._last[2] + now[2])
            self.E_P_friction += 0.5 * dt * (self._last[3] + now[3])
            self.E_S += 0.5 * dt * (self._last[4] + now[4])
        self._last = now
        self.E_drawn = state.E_drawn.copy()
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

    @property
    def E_P(self) -> np.ndarray:
        """Model P energy per HDU, J."""
        return self.E_P_valve + self.E_P_pipe + self.E_P_friction

    def summary(self) -> dict[str, Any]:
        return {
            "t_end": self._last[0] if self._last else 0.0,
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
