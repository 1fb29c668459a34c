"""The control interface on the simulated clock: `hil demo --wait-arm --lockstep`.

The rig and the controller advance together one period at a time (hil.service.closed_loop.run_lockstep), so the
rig can never starve the controller of feedback however loaded the machine is; the wall clock only paces the run
(a cycle never runs ahead of its deadline in real time; under load the simulated time falls behind, it does not
skip). Commands from `hil ctl` arrive in wall time and are applied at the next cycle boundary, as in the real-time
loop; the streamed targets' arrival and the stream's timeout are measured on the simulated clock.
"""

from __future__ import annotations

import time
from typing import Any

from hil.cycle.controller import Controller
from hil.service.control.server import ControlServer
from hil.service.telemetry import TelemetryPublisher


class PacedControl:
    """``on_cycle`` for run_lockstep: starts the interface on the telemetry's session, paces, applies commands."""

    def __init__(self, controller: Controller, telemetry: TelemetryPublisher) -> None:
        self.telemetry = telemetry
        self._now = 0.0
        self.server = ControlServer(controller, telemetry.settings.key_prefix, clock=lambda: self._now)
        self._wall0: float | None = None

    def __call__(self, k: int, t: float, out: Any, rig: Any) -> None:
        if self._wall0 is None:
            session = self.telemetry.session
            if session is not None:
                self.server.start(session)
            self._wall0 = time.monotonic() - t
        ahead = self._wall0 + t - time.monotonic()
        if ahead > 0:
            time.sleep(ahead)  # pacing to the wall clock, not a wait for an event
        self._now = t
        self.server.sent(t)  # the cycle just run took the targets of the last boundary (simulated clock)
        self.server.boundary(t)

    def stop(self) -> None:
        self.server.stop()
