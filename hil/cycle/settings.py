"""The settings the control cycle is built from, and the shape of the configuration it reads them through.

The service's configuration (``hil.service.config.Config``: these tables plus the bus, the log and the telemetry)
is parsed and checked in the shell; the cycle names only what it reads (:class:`CycleConfig`), so it imports nothing
of the shell. The defaults here are a configuration built in code (tests, tools); the shipped file
(``hil/config/default.toml``) sets the lab's values where they differ, each said there.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from hil.cycle.lifecycle import LifecycleSettings
from hil.cycle.tuning import EstimatorSettings, ServoGains
from hil.leg.params import LEG, Leg


@dataclass(frozen=True)
class ControlSettings:
    # 1 kHz in code (the lockstep tools and tests, where no deadline can be missed); the shipped file sets the rate
    # that holds on the lab PC (200 Hz, `hil bench`), and `hil run` refuses to arm at one that does not
    rate_hz: float = 1000.0
    arm: bool = False  # activate once the sensors are ready; otherwise only an explicit arm does
    stale_periods: int = 1  # null command within 2 periods of the feedback going stale
    invalid_count: int = 5
    invalid_window_s: float = 0.1
    following_error: float = LifecycleSettings.following_error_m  # m, |s_ref − ŝ| beyond which commanding stops
    approach_speed: float = 0.5  # of the HDU speed and acceleration limits, for the move to the trajectory's start
    settle_tolerance: float = 0.0005  # m, |s_start − ŝ| of every HDU at which the trajectory's motion may begin
    settle_timeout: float = 2.0  # s after the approach's end; a leg still further off is a following-error fault
    # Stuck-sensor check: a reading that stays bit-identical while the commanded flow should have moved the piston
    # this many displacement quanta means the loop does not move what it measures (a stuck sensor, a blocked or
    # saturated valve): sensor noise alone changes a live reading every few frames, and 20 quanta is far above what a
    # valve null leaks. 0 turns it off: only for a simulator slower than real time (ops/rig-scenario).
    stuck_sensor_quanta: int = 20
    mode: str = "exact"  # EIKNN "exact": network picks θ1, IK case 1 closes the foot exactly; "network": pure NN
    # "clock": cycles on a free-running deadline grid; "feedback": each cycle starts when the displacement frame
    # arrives (the grid locked onto the frames; half a period late at most, then a predict-only cycle)
    trigger: str = "clock"
    stream_timeout: float = 0.5  # s without a streamed target before the foot decelerates and holds (stream mode)
    stream_speed: float = 0.5  # of the HDU speed and acceleration limits, for following streamed targets
    # Score exact-closure EIKNN, the geometric constraint, DLS and the DP on the known path with hil evaluate's
    # functions, in a child process started at load, and publish their energies on /energy (hil.service.path_energy).
    # Off here, so that a configuration built in code (tests, tools) starts no process; the shipped file turns it on.
    energy_comparison: bool = False
    # Who picks the hip angle θ1: "network" (EIKNN, the default) or "dp": the lattice DP plans it over the whole
    # known path at load and the cycle follows the plan through the same exact closure (hil.dp.planner)
    planner: str = "network"
    # The policy network's start posture on a known path: "searched" (the cheapest of its own exact-closure rollouts
    # from a grid of hip angles over the band, chosen at load: hil.eiknn.start_search) or "network" (its start
    # network's guess, as on a stream, whose path is not known)
    start: str = "searched"
    # A trim on the policy network's hip acceleration along a known path: "searched" (segment by segment, from its
    # own rollouts, at load: hil.eiknn.trim_search) or "none". A search takes seconds (a few for a 10 s path), so a
    # configuration built in code (tests, tools) does without; the shipped file turns it on.
    trim: str = "none"
    # The cycle thread's CPUs (empty: as the process has them) and SCHED_FIFO priority (0: normal scheduling);
    # refused without the privilege, and then reported (hil.service.realtime)
    cpu_affinity: tuple[int, ...] = ()
    realtime_priority: int = 0
    # hil run measures its own cycle for its first second and refuses to arm where the rate does not hold on the
    # machine (hil.service.rate_check); true: say so and arm all the same (a slow test host, an emulated CPU)
    allow_overrun: bool = False

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class TrajectorySettings:
    kind: str = "table8"  # "table8" | "gait" | "excite" | "random" | "file"
    loop: bool = True
    start: tuple[float, float] = (0.0, -0.6)  # m, foot position (table8)
    end: tuple[float, float] = (0.4, -0.7)  # m
    duration: float | None = None  # s, one pass (table8: 2 s, gait: its own 4 s period, excite: 60 s); None: the
    # kind's default
    seed: int = 0  # random
    path: Path | None = None  # file


@dataclass(frozen=True)
class ModelSettings:
    path: Path | None = None  # None: the shipped model
    # The leg the service believes (hil.leg.legfile): servo inversion, estimator, kinematics and limits, energy
    # accounting, path checks and searches all take it. None: the nominal leg (hil.leg.params.LEG)
    leg: Path | None = None
    params: Leg = LEG  # the leg file's leg, read when the configuration is


class CycleConfig(Protocol):
    """What the controller reads of its configuration (``hil.service.config.Config`` is one)."""

    @property
    def control(self) -> ControlSettings: ...

    @property
    def servo(self) -> ServoGains: ...

    @property
    def estimator(self) -> EstimatorSettings: ...

    @property
    def trajectory(self) -> TrajectorySettings: ...

    @property
    def model(self) -> ModelSettings: ...

    @property
    def leg(self) -> Leg: ...

    @property
    def lifecycle(self) -> LifecycleSettings: ...
