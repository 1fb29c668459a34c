"""The rules of the control interface, applied to the controller at a cycle boundary.

No Zenoh, no threads, no clock: the shell (:mod:`hil.service.control.server`) hands over commands as values (a load
arrives with its path already built and validated) and calls :meth:`ControlCore.boundary` between two cycles; what
comes back are the outcomes to reply with. Every command and its outcome is an ``/events`` record (kind
``command``), with the client's identity.

The rules a lab engineer expects:

- ``arm`` only from inactive with fresh feedback (a displacement frame within the filter's stale age); while
  holding at the end of a non-looping path (or a silent stream) it starts the loaded path. Refused from fault
  (``rearm`` first), while starting, while moving.
- ``load`` is accepted while inactive (or starting, or in fault: nothing moves), or while holding at the end of a
  non-looping path, where the path is staged until ``arm`` starts it; refused while the leg moves.
- ``disarm`` is always accepted; the next cycle sends the null command (within 2 periods).
- ``rearm`` clears a latched fault once its cause is gone (to inactive; ``arm`` again to move).
- ``stream`` switches to streamed foot targets under the same rule as ``load`` (from holding it starts at once).

arm, disarm and rearm are answered one cycle later, with the state that cycle reached (``active`` for an arm the
lifecycle granted, ``fault`` with its reason when it did not).
"""

from __future__ import annotations

import collections
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hil.cycle.controller import Controller
from hil.cycle.lifecycle import State
from hil.cycle.trajectory_source import TrajectorySource
from hil.eiknn import EiknnSolver
from hil.leg.drive import joint_angle
from hil.leg.kinematics import foot_position
from hil.service.control.stream import StreamCounters, StreamSource
from hil.service.rate_check import RateCheck


@dataclass(frozen=True)
class Command:
    """A request as the cycle receives it."""

    name: str  # one of schemas.COMMANDS
    client: str = "unknown"
    source: Any = None  # load: the validated TrajectorySource; stream: None (the core makes the stream source)
    invalid: str = ""  # the request failed validation in the shell: refused with this reason, nothing changes


@dataclass(frozen=True)
class Outcome:
    command: str
    ok: bool
    reason: str | None
    status: dict[str, Any]
    invalid: bool = False

    def reply(self) -> dict[str, Any]:
        return {"ok": self.ok, "command": self.command, "state": self.status["state"], "reason": self.reason,
                "invalid": self.invalid, "status": self.status}  # fmt: skip


SETTLES_NEXT_CYCLE = frozenset({"arm", "disarm", "rearm"})  # answered with the state the next cycle reached


@dataclass
class _Pending:
    command: Command
    token: Any
    was: State
    note: str = ""


@dataclass(frozen=True)
class Target:
    """A streamed foot target as the cycle receives it (decoded and checked by the shell, or why not)."""

    arrival: float  # s, monotonic, when Zenoh handed it over
    x: float = float("nan")
    y: float = float("nan")
    t: float | None = None
    invalid: str = ""


REJECTION_NOTE_EVERY = 1.0  # s: a stream of bad targets is one /events record per second, not one per target


def path_plan(source: TrajectorySource | StreamSource) -> dict[str, Any]:
    """What was chosen for the policy network on ``source`` at load (hil.service.path_start): its start hip angle
    (null: the start network's guess) and its acceleration trim (null: none; a stream has neither)."""
    choice, trim = getattr(source, "start_choice", None), source.accel_trim
    return {"start_deg": None if choice is None else round(math.degrees(choice.theta1), 2),
            "trim": None if trim is None else {k: trim.as_dict()[k] for k in
                                               ("trim_segments", "trim_nonzero", "trim_saving", "trim_complete")}}


@dataclass
class ControlCore:
    """The interface's state beside the controller: who armed it, a staged path, the streamed-target counters."""

    controller: Controller
    armed_by: str | None = None
    staged: TrajectorySource | None = None
    pending: list[_Pending] = field(default_factory=list)
    counters: StreamCounters = field(default_factory=StreamCounters)
    latencies_us: collections.deque[float] = field(default_factory=lambda: collections.deque(maxlen=100_000))
    _taken: list[float] = field(default_factory=list)  # arrivals of the targets taken at this boundary
    _rejection_noted: float = -float("inf")
    _rejected_since_note: int = 0
    _stream_solver: EiknnSolver | None = None
    # hil run's start-up measurement of its own cycle (hil.service.rate_check): arms wait for it, and it refuses
    # them on a machine that cannot hold the rate; None where the shell does not measure (tools, tests)
    rate_check: RateCheck | None = None

    @property
    def stream(self) -> StreamSource | None:
        source = self.staged or self.controller.trajectory
        return source if isinstance(source, StreamSource) else None

    # ---- the cycle boundary ---------------------------------------------------------------------------------
    def boundary(self, now: float, commands: Sequence[tuple[Command, Any]],
                 targets: Sequence[Target] = ()) -> list[tuple[Any, Outcome]]:  # fmt: skip
        """Settle the commands applied at the previous boundary (the cycle in between has run), then apply these;
        hand the targets to the stream. Returns (token, outcome) for every command answered now."""
        self._targets(now, targets)
        answered = [(p.token, self._settle(p, now)) for p in self.pending]
        self.pending = []
        lc = self.controller.lifecycle
        if lc.state is not State.ACTIVE and not lc.armed:
            self.armed_by = None
        for command, token in commands:
            was = lc.state
            refusal = command.invalid or self._apply(command, now)
            if refusal:
                answered.append((token, self._answer(command, False, refusal, now, invalid=bool(command.invalid))))
            elif command.name in SETTLES_NEXT_CYCLE:
                self.pending.append(_Pending(command, token, was))
            else:
                answered.append((token, self._answer(command, True, None, now)))
        return answered

    # ---- the rules ------------------------------------------------------------------------------------------
    def _apply(self, command: Command, now: float) -> str:
        """Act on an accepted command; return why it is refused ('' when accepted)."""
        c, lc = self.controller, self.controller.lifecycle
        state = lc.state
        if command.name == "status":
            return ""
        if command.name == "disarm":
            c.disarm()
            if self.staged is not None:  # the staged path becomes the one the next arm runs
                c.start_motion(self.staged)
                self.staged = None
            return ""
        if state is State.STOPPING:
            return "the service is stopping"
        if command.name == "rearm":
            if state is not State.FAULT:
                return f"not in fault (state {state.value}): nothing to clear"
            c.rearm()
            return ""
        if command.name == "arm":
            return self._arm(command, now)
        if command.name in ("load", "stream"):
            return self._load(command, now)
        return f"unknown command {command.name!r}"

    def _arm(self, command: Command, now: float) -> str:
        c, lc = self.controller, self.controller.lifecycle
        state = lc.state
        if state is State.ACTIVE:
            if not c.holding:
                return (f"already active and moving ({c.phase} of {self._name(c.trajectory)!r}); arm starts a "
                        "path only while the leg holds at the end of a non-looping one")  # fmt: skip
            c.start_motion(self.staged or c.trajectory)
            self.staged = None
            self.armed_by = command.client
            return ""
        if state is State.FAULT:
            detail = f" ({lc.fault_detail})" if lc.fault_detail else ""
            return f"in fault: {lc.fault.value if lc.fault else '?'}{detail}; rearm first, then arm"
        if self.rate_check is not None and self.rate_check.refusal:
            return self.rate_check.refusal
        if state is State.STARTING:
            return "starting: no feedback from the rig yet; check that it runs and sends on the bus"
        age = self._feedback_age(now)
        if age > self._max_age():
            last = "never" if not np.isfinite(age) else f"{age * 1e3:.0f} ms ago"
            return (f"no fresh feedback (last displacement frame {last}, fresh within {self._max_age() * 1e3:.0f} "
                    "ms); check the rig and the CAN bus")  # fmt: skip
        stream = self.stream
        if stream is not None:  # the stream starts where the foot is now, not where it was at `stream`
            stream.restart(self.foot_now())
        c.arm()
        self.armed_by = command.client
        return ""

    def _load(self, command: Command, now: float) -> str:
        c, lc = self.controller, self.controller.lifecycle
        source = command.source if command.name == "load" else self._stream_source()
        if source is None:
            return "no feedback from the rig yet: the stream starts where the foot is"
        if lc.state is State.ACTIVE:
            if not c.holding:
                return (f"the leg is moving ({c.phase} of {self._name(c.trajectory)!r}): disarm first, or load while "
                        "it holds at the end of a non-looping path")  # fmt: skip
            if command.name == "stream":
                c.start_motion(source)  # from holding, the stream starts where the leg is
                return ""
            self.staged = source
            return ""
        c.start_motion(source)
        self.staged = None
        return ""

    def _stream_source(self) -> StreamSource | None:
        foot = self.foot_now()
        if not np.all(np.isfinite(foot)):
            return None
        c = self.controller
        if self._stream_solver is None:  # stateless solves (reset before each: no rate limit), apart from the cycle's
            self._stream_solver = EiknnSolver(c.solver.net, c.solver.mode, c.leg, period=c.period)
        control = c.config.control
        return StreamSource(foot, c.period, self._stream_solver, control.stream_timeout, control.stream_speed,
                            c.leg, self.counters)  # fmt: skip

    # ---- streamed targets -----------------------------------------------------------------------------------
    def _targets(self, now: float, targets: Sequence[Target]) -> None:
        stream = self.stream
        for target in targets:
            if target.invalid:
                why = target.invalid
                self.counters.received += 1
                self.counters.rejected += 1
                self.counters.last_rejection = why
            elif stream is None:
                self.counters.received += 1
                self.counters.rejected += 1
                why = self.counters.last_rejection = "not in stream mode (hil ctl stream first)"
            else:
                resumed = stream.silent
                why = stream.offer(target.x, target.y, target.t, target.arrival)
                if not why:
                    self._taken.append(target.arrival)
                    self.controller.path_changed = True  # /path: the stream's new target
                    if resumed:
                        self._note(now, "info", f"stream resumed: target ({target.x:.4f}, {target.y:.4f}) m")
            if why:
                self._rejected_since_note += 1
                if now - self._rejection_noted >= REJECTION_NOTE_EVERY:
                    self._note(now, "info", f"streamed target rejected ({self._rejected_since_note} since the last "
                                            f"note, {self.counters.rejected} in all): {why}")  # fmt: skip
                    self._rejection_noted, self._rejected_since_note = now, 0
        if stream is not None and stream.tick(now):
            self._note(now, "info", f"stream silent for more than {stream.timeout:g} s: decelerating to hold at "
                                    f"({stream.pos[0]:.4f}, {stream.pos[1]:.4f}) m")  # fmt: skip

    def sent(self, t: float) -> None:
        """The cycle's command is on the bus at ``t`` (same clock as the arrivals): the targets it took have their
        target-in → command-out latency."""
        self.latencies_us.extend((t - arrival) * 1e6 for arrival in self._taken)
        self._taken.clear()

    def _note(self, now: float, kind: str, text: str) -> None:
        c = self.controller
        c.note({"t": now - (c.t0 if c.t0 is not None else now), "kind": kind, "text": text})

    def _settle(self, pending: _Pending, now: float) -> Outcome:
        lc, name = self.controller.lifecycle, pending.command.name
        state = lc.state
        if name == "arm" and state is not State.ACTIVE:
            self.armed_by = None
            # withdraw the request too: an arm that waits for fresh feedback would otherwise activate later, on its
            # own, after the client was told it was refused
            self.controller.disarm()
            why = f"{lc.fault.value}" + (f" ({lc.fault_detail})" if lc.fault_detail else "") if lc.fault else ""
            if not why and state is State.INACTIVE:
                why = "the feedback went stale before it could activate; arm again once there is fresh feedback"
            return self._answer(pending.command, False, f"not activated: the lifecycle went to {state.value}"
                                + (f": {why}" if why else ""), now)  # fmt: skip
        if name == "rearm" and state is State.FAULT:
            fault = lc.fault.value if lc.fault else "?"
            return self._answer(pending.command, False, f"the fault's cause is still present ({fault}); fix it, "
                                "then rearm", now)  # fmt: skip
        return self._answer(pending.command, True, None, now)

    # ---- status and records ---------------------------------------------------------------------------------
    def _answer(self, command: Command, ok: bool, reason: str | None, now: float, invalid: bool = False) -> Outcome:
        status = self.status(now)
        outcome = Outcome(command.name, ok, reason, status, invalid)
        c = self.controller
        verdict = "accepted" if ok else ("invalid" if invalid else "refused")
        text = f"{command.name} from {command.client}: {verdict}"
        if command.name == "load" and command.source is not None:
            text += f" ({self._name(command.source)})"
        text += f"; state {status['state']}" + (f": {reason}" if reason else "")
        if command.name != "status":  # a status query changes nothing: not worth a record per poll
            c.note({"t": now - (c.t0 if c.t0 is not None else now), "kind": "command", "text": text,
                    "command": command.name, "client": command.client, "ok": ok, "reason": reason or "",
                    "to_state": status["state"]})  # fmt: skip
        return outcome

    def status(self, now: float) -> dict[str, Any]:
        c = self.controller
        lc = c.lifecycle
        armed = lc.armed or lc.state is State.ACTIVE
        shown = self.staged or c.trajectory
        return {"state": lc.state.value, "fault": lc.fault.value if lc.fault else None,
                "fault_detail": lc.fault_detail, "trajectory": self._name(shown), "staged": self.staged is not None,
                "mode": "stream" if isinstance(shown, StreamSource) else "trajectory", "phase": c.phase,
                "holding": c.holding, "loop": bool(shown.loop),
                "armed_by": (self.armed_by or "startup (control.arm or --arm)") if armed else None,
                "cycle": c.cycle, "targets": self.target_counts(), "plan": path_plan(shown),
                "leg": None if c.leg_check is None else c.leg_check.as_status(),
                "rate": None if self.rate_check is None else self.rate_check.as_dict()}  # fmt: skip

    def target_counts(self) -> dict[str, Any]:
        k = self.counters
        out: dict[str, Any] = {"received": k.received, "rejected": k.rejected, "last_rejection": k.last_rejection,
                               "silences": k.silences}  # fmt: skip
        stream = self.stream
        if stream is not None:
            out.update(silent=stream.silent, foot=stream.pos.tolist(),
                       target=None if stream.target is None else stream.target.tolist())
        if self.latencies_us:
            a = np.asarray(self.latencies_us)
            out["latency_us"] = {"n": len(a), "p50": float(np.percentile(a, 50)),
                                 "p99": float(np.percentile(a, 99)), "max": float(a.max())}  # fmt: skip
        return out

    @staticmethod
    def _name(source: Any) -> str:
        foot = source.trajectory
        return foot.name if foot.source == "file" else foot.source

    def _feedback_age(self, now: float) -> float:
        t = self.controller.feedback.dx_time
        return float("inf") if t is None else now - t

    def _max_age(self) -> float:
        c = self.controller
        return max(c.config.estimator.max_age_s, 2 * c.period)

    def foot_now(self) -> np.ndarray:
        """The foot where the leg is (forward kinematics of the latest displacement frame; NaN before one)."""
        c = self.controller
        s = c.feedback.dx if c.feedback.dx is not None else np.full(3, np.nan)
        return foot_position(joint_angle(s + c.leg.limits.L0, c.leg), c.leg)
