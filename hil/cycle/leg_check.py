"""Which leg the service believes, and whether its model was trained on that leg.

The configured leg (``[model] leg``, nominal without one) is what the whole service computes with; the model file
records the digest of the leg it was trained on (:mod:`hil.eiknn.modelfile`). A network trained on another leg still
runs (exact closure and every limit use the configured leg), but its choice of posture is optimal for a leg that is
not there: the service logs a warning at start and ``hil ctl status`` shows it (``leg`` in the status reply).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.leg.params import LEG


@dataclass(frozen=True)
class LegCheck:
    digest: str  # Leg.digest() of the configured leg
    file: Path | None  # its leg file; None: the nominal leg
    model_digest: str | None  # the leg digest the model file records; None: none recorded, or no model (DP planner)

    @property
    def mismatch(self) -> bool:
        return self.model_digest is not None and self.model_digest != self.digest

    def warning(self, model: str) -> str | None:
        """The line to log when the model was trained on another leg (None when it was not)."""
        if not self.mismatch:
            return None
        leg = f"the leg file {self.file}" if self.file is not None else (
            "the nominal leg" if self.digest == LEG.digest() else "a leg of its own")
        return (f"model {model} was trained on leg {self.model_digest}, but the service runs {leg} ({self.digest}): "
                f"its postures are chosen for another leg; retrain it with `hil policy --leg` for this one")

    def as_status(self) -> dict[str, Any]:
        return {"digest": self.digest, "file": None if self.file is None else str(self.file),
                "model_digest": self.model_digest, "mismatch": self.mismatch}
