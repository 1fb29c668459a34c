"""The CAN interface going down and coming back, through the real-time shell (Service) with the simulated rig.

python-can's virtual bus cannot be taken down, so the service's bus is wrapped: while "down" it fails like
SocketCAN on a downed vcan0 (send raises ENETDOWN, receive raises once and then returns nothing). The VM rig
scenario (ops/rig-scenario) does the same with `ip link set vcan0 down` on a real SocketCAN interface.
"""

from __future__ import annotations

import errno
import threading
import uuid
from dataclasses import replace

import can

from firmware_sim.firmware import FirmwareConfig, Rig
from firmware_sim.main import run as run_rig
from hil.cycle.controller import CycleOutput
from hil.leg.drive import joint_angle
from hil.leg.params import LEG
from hil.service.closed_loop import HOME_DISPLACEMENT, build_controller
from hil.service.config import Config
from hil.service.runner import Service


class DownableBus(can.BusABC):
    """A real virtual bus that can be made to fail like a downed SocketCAN interface."""

    def __init__(self, inner: can.BusABC) -> None:
        self.inner, self.down, self._raised = inner, False, False
        self.channel_info = "downable virtual"
        super().__init__(channel="downable")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.down:
            raise can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN)
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.down:
            if not self._raised:
                self._raised = True
                raise can.CanOperationError("Error receiving: Network is down", errno.ENETDOWN)
            return None, False
        self._raised = False
        return self.inner.recv(timeout), False

    def shutdown(self) -> None:
        self.inner.shutdown()
        super().shutdown()


def test_link_down_is_a_safe_state_and_link_up_returns_to_inactive() -> None:
    base = Config()
    config = replace(base, control=replace(base.control, rate_hz=100.0),
                     estimator=replace(base.estimator, max_age_s=0.05))  # fmt: skip
    channel = f"outage-{uuid.uuid4().hex[:8]}"
    bus = DownableBus(can.Bus(interface="virtual", channel=channel))
    rig_bus = can.Bus(interface="virtual", channel=channel)
    rig = Rig(joint_angle(HOME_DISPLACEMENT + LEG.limits.L0), FirmwareConfig(command_timeout=0.1))
    stop_rig = threading.Event()
    rig_thread = threading.Thread(target=run_rig, args=(rig, rig_bus, None, stop_rig), daemon=True)
    service = Service(build_controller(config), bus)
    seen: list[tuple[str, str | None, bool]] = []
    down_at: list[int] = []

    def on_cycle(out: CycleOutput) -> None:
        health = out.records["/health"]
        seen.append((health["state"], health["fault"], bus.down))
        if not down_at and health["state"] == "inactive" and len(seen) > 20:
            bus.down = True  # ip link set vcan0 down
            down_at.append(len(seen))
        elif down_at and bus.down and len(seen) >= down_at[0] + 50:
            bus.down = False  # ... and up again, half a second later
        elif down_at and not bus.down and health["state"] == "inactive" and any(s == "fault" for s, _, _ in seen):
            service.request_stop("test done")

    rig_thread.start()
    try:
        service.run(duration=30.0, on_cycle=on_cycle)
    finally:
        stop_rig.set()
        rig_thread.join(5.0)
        bus.shutdown()
        rig_bus.shutdown()
    assert down_at, "never reached inactive with feedback"
    during = [(s, f) for s, f, down in seen[down_at[0]:] if down]
    assert ("fault", "can_error") in during[:3]  # the safe state within a couple of cycles
    after = seen[down_at[0] + 50:]
    assert after[-1][0] == "inactive", after[-5:]  # back to inactive by itself once the link is up
    assert all(s != "active" for s, _, _ in seen)  # never moves without an explicit arm
