"""The service and the simulated rig together on a python-can ``virtual`` bus: in real time (``hil demo``) or in
lockstep on a shared simulated clock (deterministic tests).

Both report the same :class:`ClosedLoopResult`: tracking error from forward kinematics of the measured displacements,
the energy the controller accounted next to the rig's ground truth (the same model P on the true states), rate and
deadline misses, and where the log is.
"""

from __future__ import annotations

import gc
import logging
import threading
import time
import uuid
from collections.abc import Callable, Collection, Mapping
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import can
import numpy as np

from firmware_sim.faults import FaultSchedule
from firmware_sim.firmware import FirmwareConfig, Rig
from firmware_sim.lockstep import LockstepRig
from firmware_sim.main import run as run_rig_realtime
from firmware_sim.plant import DEFAULT_PLANT, PlantConfig
from hil.cycle.controller import Controller, CycleOutput
from hil.cycle.leg_check import LegCheck
from hil.cycle.trajectory_source import TrajectorySource, build_trajectory
from hil.dp.planner import PlannedSolver, plan_hip
from hil.eiknn import EiknnSolver, load_model
from hil.eiknn.modelfile import SERVICE_MODEL
from hil.leg.drive import joint_angle
from hil.leg.params import Leg
from hil.service.config import Config
from hil.service.mcap_log import McapLogger
from hil.service.path_energy import PATH_METHODS, PLANNER_METHOD, PathEnergyJob, sample_times, service_path
from hil.service.path_publisher import PathPublisher
from hil.service.path_start import FOR_SIGNALS, plan_path
from hil.service.runner import Service
from hil.service.telemetry import TelemetryPublisher

log = logging.getLogger("hil.service")

# Where the simulated rig's pistons rest at power-up: mid-stroke, so the approach move is a real move
HOME_DISPLACEMENT = np.array([0.035, 0.035, 0.035])
PATH_WAIT_S = 300.0  # s the result waits at most for the methods' energy on the path (seconds on an idle machine)


def build_controller(config: Config, leg: Leg | None = None, warn: bool = True) -> Controller:
    """Controller from a configuration: the model file, the EIKNN mode, the trajectory (errors name the part).
    ``leg``: what the service believes (None: the configured one, ``[model] leg``); a model trained on another
    leg is logged as a warning (unless not ``warn``: the warm-up's controller) and kept in ``leg_check``."""
    leg = config.leg if leg is None else leg
    model = config.model.path or SERVICE_MODEL
    net = load_model(model, leg, any_leg=True)
    check = LegCheck(leg.digest(), config.model.leg if leg is config.leg else None, net.trained_leg)
    if warn and (warning := check.warning(str(model))) is not None:
        log.warning("%s", warning)
    foot = build_trajectory(config.trajectory, leg)
    horizon = getattr(net, "preview_horizon", 0.0)
    if horizon > foot.duration:
        raise ValueError(f"model {config.model.path or 'shipped default'} previews {horizon:g} s of path, but the "
                         f"trajectory lasts {foot.duration:g} s; use a longer trajectory or a model with a shorter "
                         "preview")  # fmt: skip
    source = TrajectorySource(foot, config.control.period, config.trajectory.loop)
    if config.control.planner == "dp":  # the DP's θ1 over the whole path, planned now (PlanError: a ValueError)
        plan = plan_hip(service_path(source.trajectory, source.loop), sample_times(source), cyclic=source.loop,
                        leg=leg)  # fmt: skip
        solver = PlannedSolver(plan, source.loop, leg, period=config.control.period)
    else:
        solver = EiknnSolver(net, config.control.mode, leg, period=config.control.period)  # type: ignore[arg-type]
        plan_path(source, net, config, leg)
    controller = Controller(config, solver, source, leg)  # type: ignore[arg-type]
    controller.leg_check = check
    if config.control.energy_comparison and foot.source not in FOR_SIGNALS:
        planner = (PLANNER_METHOD,) if config.control.planner == "dp" else ()
        controller.path_energy = PathEnergyJob(source, net, PATH_METHODS + planner, leg)
    return controller


def rig_home(leg: Leg) -> np.ndarray:
    """The simulated rig's joint angles at power-up (HOME_DISPLACEMENT on its own leg)."""
    return joint_angle(HOME_DISPLACEMENT + leg.limits.L0, leg)


@dataclass
class Tracking:
    """Peak foot error while following the trajectory (not during the approach move)."""

    travel: np.ndarray
    peak: np.ndarray = field(default_factory=lambda: np.zeros(2))
    samples: int = 0
    started_at: float | None = None
    e_model_p_start: float | None = None

    def add(self, out: CycleOutput) -> None:
        foot = out.records.get("/foot")
        if foot is None or not foot.get("tracking"):
            return
        err = np.abs(np.asarray(foot["actual"]) - np.asarray(foot["desired"]))
        if np.all(np.isfinite(err)):
            self.peak = np.maximum(self.peak, err)
            self.samples += 1

    @property
    def peak_pct(self) -> dict[str, float]:
        pct = 100.0 * self.peak / np.where(self.travel > 0, self.travel, np.nan)
        return {"x": float(pct[0]), "y": float(pct[1])}


@dataclass
class ClosedLoopResult:
    mode: str  # "realtime" | "lockstep"
    rate_hz: float
    achieved_hz: float
    cycles: int
    deadline_misses: int
    peak_error_pct: dict[str, float]
    peak_error_m: dict[str, float]
    energy_J: dict[str, Any]
    state: str
    fault: str | None
    mcap: str | None
    tracked_cycles: int
    frames: dict[str, int]
    timing: dict[str, Any]
    rejected: dict[str, int]

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _unique_channel() -> str:
    return f"eiknn-{uuid.uuid4().hex[:8]}"


def _energy(controller: Controller, rig: Rig, window: _Window,
            path: tuple[dict[str, float | None], list[float]] | None = None) -> dict[str, Any]:
    """Accounted vs ground-truth energy, J, over the tracked window when there is one, else the whole run: model P
    (``accounted_model_P``, ``ground_truth``) and the hydraulic energy drawn from the supply (``accounted_drawn``,
    ``ground_truth_drawn``; per HDU in ``*_drawn_hdu``)."""
    run = _Snapshot.of(controller, rig)
    if window.start is None or window.end is None:
        return {"accounted_model_P": run.model_p, "ground_truth": run.truth_model_p, **run.drawn(), "window": "run"}
    a, b = window.start, window.end
    out: dict[str, Any] = {
        "accounted_model_P": b.model_p - a.model_p, "ground_truth": b.truth_model_p - a.truth_model_p,
        **b.drawn(a), "window": "tracking",
        "accounted_model_P_run": run.model_p, "ground_truth_run": run.truth_model_p,
        "accounted_drawn_run": float(np.sum(run.drawn_hdu)),
        "ground_truth_drawn_run": float(np.sum(run.truth_drawn_hdu))}  # fmt: skip
    if path is not None:  # the methods on the same foot path over the window (hil.service.path_energy)
        out["path_model_P"], out["path_window_s"] = path  # type: ignore[assignment]
    return out


def _path_figures(controller: Controller, window: _Window) -> tuple[dict[str, float | None], list[float]] | None:
    """Each method's model-P energy on the foot path over the tracking window, and where the window starts and ends
    along the path (s); waits for the comparison if it is still being computed. None: not computed, failed, or no
    window."""
    job = controller.path_energy
    if job is None or window.samples is None:
        return None
    table = job.wait(PATH_WAIT_S)
    job.close()
    if table is None:
        return None
    k0, k1 = window.samples
    start, end = table.at(k0), table.at(k1)
    figures = {m: None if e is None or start[m] is None else e - start[m] for m, e in end.items()}  # type: ignore
    return figures, [k0 * controller.period, k1 * controller.period]


@dataclass(frozen=True)
class _Snapshot:
    """The accounted and the rig's true energy totals at one cycle: model P (J) and drawn per HDU (J)."""

    model_p: float
    truth_model_p: float
    drawn_hdu: np.ndarray
    truth_drawn_hdu: np.ndarray

    @classmethod
    def of(cls, controller: Controller, rig: Rig) -> _Snapshot:
        totals = controller.accounting.totals
        return cls(totals.model_p, float(np.sum(rig.truth.E_P)), totals.drawn.copy(), rig.truth.E_drawn.copy())

    def drawn(self, since: _Snapshot | None = None) -> dict[str, Any]:
        """The drawn energy since ``since`` (None: since the start), accounted and true, total and per HDU."""
        acc = self.drawn_hdu - (0.0 if since is None else since.drawn_hdu)
        true = self.truth_drawn_hdu - (0.0 if since is None else since.truth_drawn_hdu)
        return {"accounted_drawn": float(np.sum(acc)), "ground_truth_drawn": float(np.sum(true)),
                "accounted_drawn_hdu": acc.tolist(), "ground_truth_drawn_hdu": true.tolist()}


class _Window:
    """Snapshots of the energy totals when tracking starts and at its last cycle."""

    def __init__(self, controller: Controller, rig: Rig) -> None:
        self.controller, self.rig = controller, rig
        self.start: _Snapshot | None = None
        self.end: _Snapshot | None = None
        self.samples: tuple[int, int] | None = None  # the trajectory samples of the first and the last tracked cycle

    def add(self, out: CycleOutput) -> None:
        foot = out.records.get("/foot")
        if foot is None or not foot.get("tracking"):
            return
        snap = _Snapshot.of(self.controller, self.rig)
        if self.start is None:
            self.start = snap
        self.end = snap
        k = self.controller.tracked_sample
        self.samples = (k, k) if self.samples is None else (self.samples[0], k)


def run_lockstep(config: Config, seconds: float, firmware: FirmwareConfig | None = None,
                 faults: FaultSchedule | None = None, logger: McapLogger | None = None,
                 telemetry: TelemetryPublisher | None = None, arm: bool = True,
                 on_cycle: Callable[[int, float, CycleOutput, Rig], None] | None = None,
                 theta0: np.ndarray | None = None,
                 controller: Controller | None = None, late_wakes: Mapping[int, float] | None = None,
                 overruns: Collection[int] = (), stop: threading.Event | None = None,
                 plant: PlantConfig = DEFAULT_PLANT) -> tuple[ClosedLoopResult, Controller, Rig]:  # fmt: skip
    """Controller and rig on a virtual bus, advanced one control period at a time on a simulated clock.
    ``controller``: a fresh one built from ``config`` by the caller, who may then act on it from ``on_cycle``
    (re-arm it, say); None builds one here. ``late_wakes``: cycle index -> s that cycle wakes after its deadline (a
    loaded machine), the rig running on meanwhile; the cycle after it is on time again. ``overruns``: cycle indices
    whose deadline passes without a cycle (the one before overran), as the real-time loop skips ahead. ``stop``: set
    it to end the run early (after the cycle in progress). ``plant``: the rig's plant (its integration step)."""
    channel = _unique_channel()
    bus_ctrl = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    bus_rig = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    controller = build_controller(config) if controller is None else controller
    if controller.path_energy is not None:  # simulated time: waiting costs none, and every run then sees it alike
        controller.path_energy.wait(PATH_WAIT_S)
    theta0 = rig_home(plant.leg) if theta0 is None else theta0
    rig = Rig(theta0, firmware or FirmwareConfig(), plant, faults=faults)
    stepper = LockstepRig(rig, bus_rig)
    if arm:
        controller.arm()
    tracking = Tracking(controller.trajectory.travel)
    window = _Window(controller, rig)
    if logger is not None:
        logger.start()
    if telemetry is not None:
        telemetry.start()
    paths = PathPublisher.beside(logger, telemetry)
    paths.start(telemetry.session if telemetry is not None else None)
    T = config.control.period
    n = round(seconds / T)
    sent = received = 0
    try:
        rig_t = 0.0
        for k in range(n):
            if stop is not None and stop.is_set():
                n = k
                break
            deadline = k * T
            t = deadline + (late_wakes or {}).get(k, 0.0)
            # the rig runs at its own frame rate: advance it tick by tick up to the controller's time
            while rig_t + rig.frame_period <= t + 1e-12:
                rig_t += rig.frame_period
                stepper.advance(rig_t)
            stepper.advance(t)
            if k in overruns:
                continue  # the frames wait on the bus for the next cycle
            frames = []
            while (msg := bus_ctrl.recv(timeout=0.0)) is not None:
                frames.append((msg.arbitration_id, bytes(msg.data), msg.timestamp))
            received += len(frames)
            out = controller.step(t, frames, deadline)
            for f in out.frames:
                bus_ctrl.send(can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=False,
                                          timestamp=t))  # fmt: skip
                sent += 1
            tracking.add(out)
            window.add(out)
            _log(logger, telemetry, out, t)
            if out.path is not None:
                paths.changed(out.path, int(t * 1e9))
            if on_cycle is not None:
                on_cycle(k, t, out, rig)
        last = controller.stop("lockstep run finished")
        for f in last.frames:
            bus_ctrl.send(can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=False))
        stepper.advance(n * T)
        _log(logger, telemetry, last, n * T)
    finally:
        paths.stop()
        if telemetry is not None:
            telemetry.stop()
        if logger is not None:
            logger.stop()
        bus_ctrl.shutdown()
        bus_rig.shutdown()
    result = _result("lockstep", config, controller, rig, tracking, window, n, 0, 1.0 / T, logger,
                     {"sent": sent, "received": received}, {})  # fmt: skip
    return result, controller, rig


def _log(logger: McapLogger | None, telemetry: TelemetryPublisher | None, out: CycleOutput, t: float) -> None:
    t_ns = int(t * 1e9)
    for channel, record in out.records.items():
        if logger is not None:
            logger.submit(channel, t_ns, record)
        if telemetry is not None:
            telemetry.submit(channel, record)
    for event in out.events:
        if logger is not None:
            logger.submit("/events", t_ns, event)
        if telemetry is not None:
            telemetry.submit("/events", event)


def run_realtime(config: Config, seconds: float, firmware: FirmwareConfig | None = None,
                 logger: McapLogger | None = None, telemetry: TelemetryPublisher | None = None, arm: bool = True,
                 plant: PlantConfig = DEFAULT_PLANT) -> tuple[ClosedLoopResult, Controller, Rig]:  # fmt: skip
    """The rig in a thread (its own real-time loop) and the service in this one, on a virtual bus. ``plant``: the
    rig's plant (its integration step)."""
    channel = _unique_channel()
    bus_ctrl = can.Bus(interface="virtual", channel=channel)
    bus_rig = can.Bus(interface="virtual", channel=channel)
    controller = build_controller(config)
    if controller.path_energy is not None:
        # rig and service share one interpreter here, and the comparison's child computes on the other core: while
        # the leg moved that cost following-error faults in 2 demos of 3 on the 2-core machine (3 of 3 without it)
        controller.path_energy.wait(PATH_WAIT_S)
    # In one interpreter the rig's loop stalls while the service holds it: a burst of the missed samples afterwards
    # would be more work for that interpreter just when it is behind. Here the rig sends the newest sample after a
    # stall, as it did before its transmit FIFO (firmware_sim.firmware.TX_FIFO_SAMPLES: with the FIFO,
    # tests/test_realtime.py's feedback-trigger run failed in 2 of 6 full suites; not shown to be the cause).
    rig = Rig(rig_home(plant.leg), replace(firmware or FirmwareConfig(), tx_fifo=1), plant)
    stop_rig = threading.Event()
    # the rig wakes once per frame period, not every millisecond: each wake-up is the service waiting for the
    # interpreter (it still handles each command on arrival; at 100 Hz: 0 misses in 4 demos against 0-1). The ticks
    # fall on the feedback slots counted from boot; after a simulated reboot a frame may leave up to a period late
    rig_thread = threading.Thread(target=run_rig_realtime, args=(rig, bus_rig, None, stop_rig),
                                  kwargs={"tick": rig.frame_period}, name="firmware-sim", daemon=True)  # fmt: skip
    service = Service(controller, bus_ctrl, logger, telemetry)
    tracking = Tracking(controller.trajectory.travel)
    window = _Window(controller, rig)

    def on_cycle(out: CycleOutput) -> None:
        tracking.add(out)
        window.add(out)

    if arm:
        controller.arm()
    # what start-up allocated (the start search's rollouts among it) is collected now and then left out of the
    # collections in the loop, as hil demo and hil run do for the whole process: a full collection in a process with
    # torch and numba loaded stalls both loops at once (a stale_feedback fault needs 50 ms here, DEMO_PAUSE_S)
    gc.collect()
    gc.freeze()
    rig_thread.start()
    t0 = time.monotonic()
    try:
        with service.signals():  # SIGTERM/SIGINT end the run as at its end (main thread only)
            service.run(duration=seconds, on_cycle=on_cycle)
    finally:
        gc.unfreeze()
        elapsed = time.monotonic() - t0
        stop_rig.set()
        rig_thread.join(2.0)
        bus_ctrl.shutdown()
        bus_rig.shutdown()
    timing = service.timing.summary()
    result = _result("realtime", config, controller, rig, tracking, window, service.timing.cycles,
                     service.timing.overruns, service.timing.cycles / max(elapsed, 1e-9), logger,
                     {"sent": service.sent_frames, "received": service.received_frames}, timing)  # fmt: skip
    return result, controller, rig


def _result(mode: str, config: Config, controller: Controller, rig: Rig, tracking: Tracking, window: _Window,
            cycles: int, misses: int, achieved: float, logger: McapLogger | None, frames: dict[str, int],
            timing: dict[str, Any]) -> ClosedLoopResult:  # fmt: skip
    files = logger.stats().files if logger is not None else ()
    lc = controller.lifecycle
    state = lc.state
    return ClosedLoopResult(
        mode=mode, rate_hz=config.control.rate_hz, achieved_hz=achieved, cycles=cycles, deadline_misses=misses,
        peak_error_pct=tracking.peak_pct, peak_error_m={"x": float(tracking.peak[0]), "y": float(tracking.peak[1])},
        energy_J=_energy(controller, rig, window, _path_figures(controller, window)),
        state=(controller.state_before_stop or state).value,
        fault=lc.fault.value if lc.fault else None, mcap=str(files[-1]) if files else None,
        tracked_cycles=tracking.samples, frames=frames, timing=timing,
        rejected=controller.receiver.counters.as_dict(),
    )  # fmt: skip
