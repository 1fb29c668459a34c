"""The service's I/O shell: the CAN bus, the clock, the MCAP log, Zenoh telemetry, signals and systemd.

It owns everything the pure :class:`~hil.cycle.controller.Controller` does not: it paces cycles by absolute
deadlines (an overrun is counted and the schedule skips ahead instead of bursting) or, with ``control.trigger =
"feedback"``, starts each cycle when the rig's displacement frame arrives (the deadline grid locked onto the frames,
the deadline's half period after it as the timeout), drains received frames without blocking, sends what the
cycle produced, and hands the cycle's records to the logger and the publisher, which never
block it. Whatever ends the run (duration, SIGTERM/SIGINT, an exception), the last frame on the bus is a null
valve command, the MCAP file is finished and the Zenoh session closed.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from hil.codec import CODEC, EncodedFrame, HduDisplacement
from hil.cycle.controller import Controller, CycleOutput
from hil.cycle.lifecycle import FaultReason, State
from hil.service.control.server import ControlServer
from hil.service.mcap_log import McapLogger
from hil.service.pacing import bare_loop, next_slot
from hil.service.path_publisher import PathPublisher
from hil.service.rate_check import BARE_S, RateCheck
from hil.service.realtime import RealtimeClaim, claim, release
from hil.service.telemetry import TelemetryPublisher

log = logging.getLogger("hil.service")

REARM_PATIENCE = 5.0  # s after the interface is back in which the service keeps asking to leave the outage's fault


@dataclass
class TimingStats:
    """Per-cycle timing, kept as arrays for percentiles at the end of a run."""

    periods_us: list[float] = field(default_factory=list)
    jitter_us: list[float] = field(default_factory=list)
    compute_us: list[float] = field(default_factory=list)
    latency_us: list[float] = field(default_factory=list)  # newest feedback frame in → command out
    stages_us: dict[str, list[float]] = field(default_factory=dict)
    overruns: int = 0
    cycles: int = 0
    triggered: int = 0  # cycles started by a displacement frame's arrival (control.trigger = "feedback")

    def add_stages(self, stages: dict[str, float]) -> None:
        for k, v in stages.items():
            self.stages_us.setdefault(k, []).append(v)

    def summary(self) -> dict[str, Any]:
        def pct(values: list[float]) -> dict[str, float]:
            if not values:
                return {"p50": float("nan"), "p99": float("nan"), "max": float("nan")}
            a = np.asarray(values)
            return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}

        return {"cycles": self.cycles, "overruns": self.overruns, "triggered": self.triggered,
                "period_us": pct(self.periods_us),
                "jitter_us": pct(self.jitter_us), "compute_us": pct(self.compute_us),
                "latency_us": pct(self.latency_us),
                "stages_us": {k: pct(v) for k, v in self.stages_us.items()}}  # fmt: skip


class Notifier:
    """systemd's sd_notify (READY, WATCHDOG, STOPPING, STATUS); silent when not run by systemd."""

    def __init__(self) -> None:
        self._sock = None
        self.watchdog_s = None
        if os.environ.get("NOTIFY_SOCKET"):
            import sdnotify

            self._sock = sdnotify.SystemdNotifier()
            usec = os.environ.get("WATCHDOG_USEC")
            self.watchdog_s = int(usec) / 2e6 if usec and usec.isdigit() else None  # ping at half the timeout
        self._last_ping = 0.0

    def notify(self, message: str) -> None:
        if self._sock is not None:
            self._sock.notify(message)

    def watchdog(self, now: float) -> None:
        """Called from the cycle itself, so a stuck cycle stops the pings and systemd restarts the service."""
        if self.watchdog_s is not None and now - self._last_ping >= self.watchdog_s:
            self._last_ping = now
            self.notify("WATCHDOG=1")


class Service:
    """Runs a :class:`Controller` on a bus, in real time."""

    def __init__(self, controller: Controller, bus: can.BusABC, logger: McapLogger | None = None,
                 telemetry: TelemetryPublisher | None = None, notifier: Notifier | None = None,
                 rate_check: RateCheck | None = None) -> None:  # fmt: skip
        self.controller, self.bus = controller, bus
        self.logger, self.telemetry = logger, telemetry
        self.notifier = notifier or Notifier()
        self.timing = TimingStats()
        self.period = controller.period
        self._stop = threading.Event()
        self.stop_reason = "finished"
        self.sent_frames = 0
        self.received_frames = 0
        self.bus_errors = 0
        self._can_down_since: float | None = None
        self._fault_since: float | None = None  # monotonic s when the current fault began
        self._rearm_until: float | None = None  # after an outage: keep requesting re-arm until then
        self._wall_offset = time.time() - time.monotonic()  # CAN timestamps are wall clock; cycles are monotonic
        self.final_state: State | None = None
        self.on_feedback = controller.config.control.trigger == "feedback"
        self._feedback_id = CODEC.layout(HduDisplacement).frame_id
        self._pending: list[can.Message] = []  # received while waiting for the feedback frame; the cycle drains it
        # commands over Zenoh (hil ctl) on the telemetry's session, applied between cycles
        on = telemetry is not None and telemetry.settings.enabled and telemetry.settings.control
        self.control = ControlServer(controller, telemetry.settings.key_prefix) if on else None  # type: ignore
        self.paths = PathPublisher.beside(logger, telemetry)  # /path when it changes, off the cycle
        self.realtime: RealtimeClaim | None = None  # what the cycle thread got from the OS (None before run)
        # hil run's start-up measurement of this machine's cycle (hil.service.rate_check); None: not measured
        self.rate_check = rate_check
        if self.control is not None:
            self.control.core.rate_check = rate_check

    def request_stop(self, reason: str = "stop requested") -> None:
        self.stop_reason = reason
        self._stop.set()

    @contextmanager
    def signals(self) -> Iterator[None]:
        """SIGTERM and SIGINT end the run cleanly (main thread only)."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return

        def handler(signum: int, _frame: object) -> None:
            self.request_stop(f"signal {signal.Signals(signum).name}")

        old = {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGINT)}
        try:
            yield
        finally:
            for s, h in old.items():
                signal.signal(s, h)

    # ---- I/O per cycle ---------------------------------------------------------------------------------------
    def _drain(self) -> tuple[list[tuple[int, bytes, float]], float | None]:
        frames: list[tuple[int, bytes, float]] = []
        newest = None

        def take(msg: can.Message) -> None:
            nonlocal newest
            if msg.is_error_frame:
                self.bus_errors += 1
                return
            t = msg.timestamp - self._wall_offset
            frames.append((msg.arbitration_id, bytes(msg.data), t))
            newest = t if newest is None or t > newest else newest

        pending, self._pending = self._pending, []
        for msg in pending:
            take(msg)
        try:
            while (msg := self.bus.recv(timeout=0.0)) is not None:
                take(msg)
        except (can.CanError, OSError) as exc:
            self._bus_failed(f"receive failed: {exc}")
        self.received_frames += len(frames)
        return frames, newest

    def _send(self, frames: list[EncodedFrame]) -> bool:
        try:
            for f in frames:
                self.bus.send(can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=False),
                              timeout=self.period)  # fmt: skip
                self.sent_frames += 1
        except (can.CanError, OSError) as exc:
            self._bus_failed(f"send failed: {exc}")
            return False
        return True

    def _bus_failed(self, detail: str) -> None:
        self.bus_errors += 1
        if self._can_down_since is None:
            self._can_down_since = time.monotonic()
            log.error("CAN %s: %s; valves held at null until the interface is back", self.bus.channel_info, detail)
        self.controller.set_can_status(False, detail)

    def _bus_ok(self) -> None:
        if self._can_down_since is not None:
            down_since = self._can_down_since
            log.warning("CAN %s: interface back after %.2f s; returning to inactive (arm again to move)",
                        self.bus.channel_info, time.monotonic() - down_since)  # fmt: skip
            self._can_down_since = None
            self.controller.set_can_status(True)
            # The outage is the cause when the fault is the CAN error, or came with it: a link going down shows first
            # as missing or repeated feedback in the cycle before the socket reports the error.
            lc = self.controller.lifecycle
            if lc.fault is FaultReason.CAN_ERROR or (
                self._fault_since is not None and self._fault_since >= down_since - 3 * self.period
            ):
                self._rearm_until = time.monotonic() + REARM_PATIENCE

    def _track_fault(self, state: State) -> None:
        """Remember when the current fault began; keep asking to re-arm after an outage until it is granted
        (the lifecycle refuses while fresh feedback is still missing)."""
        now = time.monotonic()
        if state is not State.FAULT:
            self._fault_since, self._rearm_until = None, None
            return
        if self._fault_since is None:
            self._fault_since = now
        if self._rearm_until is not None:
            if now <= self._rearm_until:
                self.controller.rearm()
            else:
                log.error("CAN %s: still in fault %s %.0f s after the interface came back; re-arm by hand",
                          self.bus.channel_info, self.controller.lifecycle.fault, REARM_PATIENCE)  # fmt: skip
                self._rearm_until = None

    def _publish(self, out: CycleOutput, now: float) -> None:
        t_ns = int((now + self._wall_offset) * 1e9)
        if self.logger is not None:
            for channel, record in out.records.items():
                self.logger.submit(channel, t_ns, record)
            for event in out.events:
                self.logger.submit("/events", t_ns, event)
        if self.telemetry is not None:
            for channel, record in out.records.items():
                self.telemetry.submit(channel, record)
            for event in out.events:
                self.telemetry.submit("/events", event)
        if out.path is not None:
            self.paths.changed(out.path, t_ns)
        for event in out.events:
            (log.error if event["kind"] == "fault" else log.info)("%s", event["text"])

    # ---- the loop --------------------------------------------------------------------------------------------
    def run(self, duration: float | None = None, on_cycle: Callable[[CycleOutput], None] | None = None) -> State:
        """Cycle until ``duration`` elapsed or a stop is requested; always ends with a null command on the bus."""
        if self.logger is not None:
            self.logger.start()
        if self.telemetry is not None:
            self.telemetry.start()
            if self.control is not None and self.telemetry.session is not None:
                self.control.start(self.telemetry.session)
        self.paths.start(self.telemetry.session if self.telemetry is not None else None)
        # after the logger and publisher threads started: they must not inherit the cycle's CPU and priority
        self.realtime = claim(self.controller.config.control.realtime)
        for refusal in self.realtime.refused:
            log.warning("real-time scheduling: %s; the loop runs without it", refusal)
        if self.rate_check is not None:
            self._start_rate_check(self.rate_check)
        t0 = time.monotonic()
        k = 0
        prev_start = None
        try:
            while not self._stop.is_set():
                deadline = t0 + k * self.period
                triggered = locked = False
                if self.on_feedback:
                    # a rig sending faster than the cycle (several frames a period) is waited for from the deadline
                    # on, on the fixed grid; one sending at the cycle's rate is caught half a period early or late
                    # and the grid locks onto its frames (this cycle's deadline becomes its frame's arrival)
                    locked = self._sender_period() >= 0.75 * self.period
                    triggered = self._await_feedback(deadline, early=locked)
                if triggered:
                    now = time.monotonic()
                    if locked:
                        t0 += now - deadline
                        deadline = now
                else:
                    now = time.monotonic()
                    if deadline > now:
                        time.sleep(deadline - now)
                        now = time.monotonic()
                if duration is not None and now - t0 >= duration:
                    break
                out, compute = self._cycle(now, deadline)
                timing = self.timing
                timing.cycles += 1
                timing.triggered += triggered
                timing.jitter_us.append((now - deadline) * 1e6)
                if prev_start is not None:
                    timing.periods_us.append((now - prev_start) * 1e6)
                prev_start = now
                timing.compute_us.append(compute * 1e6)
                if on_cycle is not None:
                    on_cycle(out)
                if k == 0:
                    # READY once the first cycle has run: systemd arms the watchdog at READY, so no start-up
                    # work may fall after it (a first cycle in the VM guest once took over 2 s, before the
                    # kernels were warmed up ahead of the loop: hil.service.warmup)
                    self.notifier.notify("READY=1")
                self.notifier.watchdog(now)
                # overran the next deadline: counted, and the schedule skips ahead instead of bursting to catch up
                k, missed = next_slot(time.monotonic(), t0, k + 1, self.period)
                timing.overruns += missed
                if self.rate_check is not None and self.rate_check.measuring:
                    self._check_rate(self.rate_check, time.monotonic() - t0)
        finally:
            release()
            self._shutdown()
        return self.final_state or self.controller.lifecycle.state

    def _start_rate_check(self, check: RateCheck) -> None:
        """The bare deadline grid on the cycle's thread, as claimed, before the first cycle; an arm asked for at
        start-up goes ahead now only when a rate that does not hold may arm anyway."""
        check.bare = bare_loop(self.controller.config.control.rate_hz, BARE_S, stop=self._stop.is_set)
        if check.arm_requested and check.allow_overrun:
            self.controller.arm()

    def _check_rate(self, check: RateCheck, elapsed_s: float) -> None:
        """After the first second of cycles (inactive: valves at null): the verdict, said once, and the arm asked
        for at start-up if it holds."""
        timing = self.timing
        if not check.done(elapsed_s, timing.cycles):
            return
        verdict = check.finish(timing.compute_us, timing.overruns)
        (log.info if verdict.holds else log.warning if verdict.allow_overrun else log.error)("%s", verdict.line())
        if check.arm_requested and verdict.holds and not verdict.allow_overrun:
            self.controller.arm()

    def _sender_period(self) -> float:
        """The rig's displacement frame period as the filter has learnt it (s). Until it has settled, 0: the
        sender counts as faster than the cycle, so the grid stays fixed: a first interval stretched by a pause
        must not lock the grid onto the frames of a faster rig, which runs the cycle faster than configured."""
        jitter = self.controller.estimator.jitter
        settled = jitter.period is not None and jitter.intervals * jitter.alpha >= 1.0
        return jitter.period if settled and jitter.period is not None else 0.0

    def _await_feedback(self, deadline: float, early: bool = True) -> bool:
        """Wait for a displacement frame from half a period before ``deadline`` (``early``; else from the deadline)
        to half a period after it; True when one came (the cycle starts now), False at the timeout (a cycle without
        fresh feedback: predict only)."""
        half = 0.5 * self.period
        opens = deadline - half if early else deadline
        now = time.monotonic()
        if opens > now:
            time.sleep(opens - now)
        closes = deadline + half
        try:
            while (remaining := closes - time.monotonic()) > 0 and not self._stop.is_set():
                msg = self.bus.recv(timeout=remaining)
                if msg is None:
                    break
                self._pending.append(msg)
                if msg.arbitration_id == self._feedback_id and not msg.is_error_frame:
                    return True
        except (can.CanError, OSError) as exc:
            self._bus_failed(f"receive failed: {exc}")
        return False

    def _output_status(self) -> None:
        """Tell the controller how the logger and the publisher fare (its /health says so)."""
        log_stats = self.logger.stats() if self.logger is not None else None
        tel_stats = self.telemetry.stats() if self.telemetry is not None else None
        self.controller.set_output_status(log_stats is None or not log_stats.degraded,
                                          log_stats.dropped if log_stats is not None else 0,
                                          tel_stats.dropped if tel_stats is not None else 0)  # fmt: skip

    def _cycle(self, now: float, deadline: float) -> tuple[CycleOutput, float]:
        c0 = time.perf_counter()
        self._output_status()
        frames, newest = self._drain()
        if self.control is not None:
            self.control.boundary(now)
        out = self.controller.step(now, frames, deadline)
        if self._send(out.frames):
            self._bus_ok()
        if self.control is not None:
            self.control.sent(time.monotonic())  # streamed target in → command out
        self._track_fault(out.state)
        if newest is not None:
            self.timing.latency_us.append((time.monotonic() - newest) * 1e6)
        c1 = time.perf_counter()
        self._publish(out, now)
        c2 = time.perf_counter()
        stages = dict(out.stages_us)
        stages["publish"] = (c2 - c1) * 1e6
        self.timing.add_stages(stages)
        timing_record = {"cycle": out.records["/health"]["cycle"], "t": out.records["/health"]["t"],
                         "period_us": self.timing.periods_us[-1] if self.timing.periods_us else 0.0,
                         "jitter_us": self.timing.jitter_us[-1] if self.timing.jitter_us else 0.0,
                         "compute_us": (c2 - c0) * 1e6, "stages_us": stages, "overruns": self.timing.overruns}
        if self.logger is not None:
            self.logger.submit("/timing", int((now + self._wall_offset) * 1e9), timing_record)
        if self.telemetry is not None:
            self.telemetry.submit("/timing", timing_record)
        return out, c2 - c0

    def _shutdown(self) -> None:
        self.notifier.notify("STOPPING=1")
        out = self.controller.stop(self.stop_reason)
        self.final_state = State.STOPPING
        self._send(out.frames)  # the null command is the last thing on the bus
        self._publish(out, time.monotonic())
        if self.control is not None:
            self.control.stop()
        self.paths.stop()
        if self.telemetry is not None:
            self.telemetry.stop()
        if self.logger is not None:
            self.logger.stop()

