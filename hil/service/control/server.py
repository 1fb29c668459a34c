"""The control interface's I/O: Zenoh queryables on the service's telemetry session, one worker thread.

Threads and who does what:

- Zenoh's callback threads only hand the query (or the target sample) to a queue and return: they never block and
  never touch the controller.
- One worker thread takes the queries in arrival order, one at a time (several clients are serialised here), decodes
  and validates each request (a load's path is built and checked here, off the cycle), puts the command as a value
  into the cycle's inbox and waits for its outcome, then replies and finalises the query.
- The cycle calls :meth:`ControlServer.boundary` between two cycles (from the runner): the pure
  :class:`~hil.service.control.core.ControlCore` applies the inbox to the controller and answers.

A client's identity is what its request says (``client``) and, where Zenoh carries it, the querying session's id.
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from hil.cycle.controller import Controller
from hil.eiknn import EiknnSolver
from hil.service.control import schemas
from hil.service.control.core import Command, ControlCore, Outcome, Target
from hil.service.control.paths import loaded_source
from hil.service.schemas import encode
from hil.trajectory import TrajectoryError

log = logging.getLogger("hil.service.control")

ANSWER_TIMEOUT = 5.0  # s the worker waits for the cycle to answer (a cycle runs every few ms)


class _Waiter:
    """The worker's handle on one command in the inbox: the cycle sets the outcome."""

    def __init__(self) -> None:
        self._done = threading.Event()
        self.outcome: Outcome | None = None

    def set(self, outcome: Outcome) -> None:
        self.outcome = outcome
        self._done.set()

    def wait(self, timeout: float) -> Outcome | None:
        self._done.wait(timeout)
        return self.outcome


class ControlServer:
    """Queryables ``<prefix>/control/<command>`` on an open session; :meth:`boundary` from the cycle."""

    def __init__(self, controller: Controller, key_prefix: str,
                 clock: Callable[[], float] = time.monotonic) -> None:  # fmt: skip
        self.core = ControlCore(controller)
        self.prefix = key_prefix
        self._clock = clock  # the cycle's clock, for a target's arrival (the simulated one in lockstep)
        self._queries: queue.SimpleQueue[zenoh.Query | None] = queue.SimpleQueue()
        self._inbox: queue.SimpleQueue[tuple[Command, _Waiter]] = queue.SimpleQueue()
        self._targets: queue.SimpleQueue[tuple[float, bytes]] = queue.SimpleQueue()
        solver = controller.solver  # a separate solver for validating paths: the cycle's keeps its own state
        self._solver = EiknnSolver(solver.net, solver.mode, controller.leg, period=controller.period)
        self._config = controller.config
        self._leg = controller.leg
        self._thread: threading.Thread | None = None
        self._queryable: Any = None
        self._subscriber: Any = None
        self._stopping = threading.Event()
        self._cycling = True  # False once the loop has ended: the worker answers without the cycle

    # ---- session side -------------------------------------------------------------------------------------------
    def start(self, session: zenoh.Session) -> None:
        self._queryable = session.declare_queryable(self.prefix + schemas.CONTROL + "/*", self._queries.put)
        self._subscriber = session.declare_subscriber(self.prefix + schemas.TARGET, self._on_target)
        self._thread = threading.Thread(target=self._serve, name="hil-control", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        """Stop taking commands (the cycle has ended); the query in hand is answered, the rest are dropped."""
        self._cycling = False
        self._stopping.set()
        self._queries.put(None)
        if self._thread is not None:
            self._thread.join(timeout)
        for entity in (self._queryable, self._subscriber):
            if entity is not None:
                with contextlib.suppress(zenoh.ZError):  # the session closed first: its entities went with it
                    entity.undeclare()
        self._queryable = self._subscriber = None
        while True:  # commands the cycle never took
            try:
                _, waiter = self._inbox.get_nowait()
            except queue.Empty:
                break
            waiter.set(Outcome("status", False, "the service stopped", {"state": "stopping"}))

    def sent(self, t: float) -> None:
        """The runner has put this cycle's command on the bus (for the target-in → command-out latency)."""
        self.core.sent(t)

    def _on_target(self, sample: zenoh.Sample) -> None:
        self._targets.put((self._clock(), sample.payload.to_bytes()))  # stamped on arrival; decoded by the cycle

    # ---- cycle side --------------------------------------------------------------------------------------------
    def boundary(self, now: float) -> None:
        """Between two cycles (the cycle's thread): apply what arrived, answer what is settled. Never blocks."""
        commands: list[tuple[Command, _Waiter]] = []
        while True:
            try:
                commands.append(self._inbox.get_nowait())
            except queue.Empty:
                break
        targets = []
        while True:
            try:
                targets.append(_target(*self._targets.get_nowait()))
            except queue.Empty:
                break
        if not commands and not targets and not self.core.pending and self.core.stream is None:
            return
        try:
            answered = self.core.boundary(now, commands, targets)
        except Exception as exc:  # a defect in a rule must not stop the cycle: refuse, log, carry on
            log.exception("control boundary failed")
            status = {"state": self.core.controller.lifecycle.state.value, "fault": None, "trajectory": "",
                      "mode": "trajectory", "armed_by": None}  # fmt: skip
            answered = [(w, Outcome(c.name, False, f"internal error: {exc}", status)) for c, w in commands]
        for waiter, outcome in answered:
            waiter.set(outcome)

    # ---- worker ------------------------------------------------------------------------------------------------
    def _serve(self) -> None:
        while not self._stopping.is_set():
            query = self._queries.get()
            if query is None:
                return
            try:
                self._answer(query)
            except Exception:  # one bad query must not end the interface
                log.exception("control query %s failed", query.key_expr)
            finally:
                query.drop()

    def _answer(self, query: zenoh.Query) -> None:
        name = str(query.key_expr).rsplit("/", 1)[-1]
        payload = query.payload.to_bytes() if query.payload is not None else b""
        command = self._command(name, payload, query)
        waiter = _Waiter()
        outcome = None
        if self._cycling:
            self._inbox.put((command, waiter))
            outcome = waiter.wait(ANSWER_TIMEOUT)
        if outcome is None:
            reply = {"ok": False, "command": name if name in schemas.COMMANDS else "status", "state": "stopping",
                     "reason": "the service is not cycling (stopping or stalled)", "invalid": False,
                     "status": {"state": "stopping", "fault": None, "trajectory": "", "mode": "trajectory",
                                "armed_by": None}}  # fmt: skip
        else:
            reply = outcome.reply()
        query.reply(query.key_expr, encode(reply), encoding=zenoh.Encoding.APPLICATION_JSON)

    def _command(self, name: str, payload: bytes, query: zenoh.Query) -> Command:
        """The command a query asks for, validated here (off the cycle); an invalid one carries why."""
        if name not in schemas.COMMANDS:
            return Command("status", "unknown", invalid=f"unknown command {name!r}; commands: "
                                                        f"{', '.join(schemas.COMMANDS)}")  # fmt: skip
        try:
            request = schemas.decode(payload, schemas.REQUESTS[name])
        except ValueError as exc:
            return Command(name, _client({}, query), invalid=str(exc))
        client = _client(request, query)
        if name != "load":
            return Command(name, client)
        try:
            t0 = time.perf_counter()
            source = loaded_source(request, self._config, self._solver, self._leg)
            log.info("load from %s: %r validated in %.0f ms", client, source.trajectory.name,
                     (time.perf_counter() - t0) * 1e3)  # fmt: skip
        except TrajectoryError as exc:
            return Command(name, client, invalid=str(exc))
        return Command(name, client, source=source)


def _target(arrival: float, payload: bytes) -> Target:
    try:
        value = schemas.decode(payload, schemas.TARGET_SCHEMA, "target")
    except ValueError as exc:
        return Target(arrival, invalid=str(exc))
    x, y, t = float(value["x"]), float(value["y"]), value.get("t")
    if not all(math.isfinite(v) for v in (x, y, 0.0 if t is None else float(t))):
        return Target(arrival, invalid=f"target ({x}, {y}, t={t}): not finite numbers")
    return Target(arrival, x, y, None if t is None else float(t))


def _client(request: dict[str, Any], query: zenoh.Query) -> str:
    """Who sent it: the request's own words and, where Zenoh carries it, the querying session's id."""
    said = request.get("client") or "unnamed client"
    try:
        info = query.source_info
    except Exception:  # an unstable API: absent in some builds
        info = None
    return f"{said} [zid {info.source_id.zid}]" if info is not None else said
