"""The rig on a bus in simulated time: the caller's clock advances it one period at a time (deterministic tests).

Per period, a closed-loop test does ``rig.advance(t_k)`` (commands received so far are applied from the rig's
current time, the plant is integrated to t_k, the feedback sampled at t_k goes out), then runs its controller on
the feedback and sends its command, which the next ``advance`` picks up. On the python-can ``virtual`` bus a sent
frame is in the other bus's queue when ``send`` returns, so nothing depends on wall time.
"""

from __future__ import annotations

import can

from firmware_sim.firmware import Rig


class LockstepRig:
    """A :class:`Rig` wired to a python-can bus, stepped by a shared simulated clock."""

    def __init__(self, rig: Rig, bus: can.BusABC) -> None:
        self.rig = rig
        self.bus = bus

    def poll(self) -> int:
        """Handle every frame waiting on the bus, at the rig's current time; returns how many."""
        n = 0
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            self.rig.handle_frame(msg)
            n += 1
        return n

    def advance(self, t: float) -> list[can.Message]:
        """Poll, integrate to t, send the frames due at t (returned too, for inspection)."""
        self.poll()
        self.rig.step_until(t)
        frames = self.rig.frames_due(t)
        for msg in frames:
            self.bus.send(msg)
        return frames
