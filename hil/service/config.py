"""Service configuration: one TOML file → frozen settings, every field checked with a message that says what to do.

``load_config(path)`` reads the file (``None``: the shipped ``hil/config/default.toml``, documented field by field).
Every error is a :class:`ConfigError` naming the field (``telemetry.rate_hz``), the bad value and what is allowed;
unknown keys get a did-you-mean suggestion; a missing file or bad TOML syntax says so with the line. Absent fields
take the defaults of the dataclasses they map onto, so the defaults live in one place (the owning module).
Relative input paths (model, leg file, trajectory file, Zenoh config file) are relative to the config file's folder; the
log folder, an output, is relative to the working directory (systemd's ``WorkingDirectory``).
"""

from __future__ import annotations

import difflib
import math
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import can

from hil.cycle.lifecycle import LifecycleSettings
from hil.cycle.tuning import EstimatorSettings, ServoGains
from hil.leg.legfile import LegFileError, load_leg
from hil.leg.params import LEG, Leg
from hil.service.mcap_log import LogSettings
from hil.service.realtime import RealtimeSettings
from hil.service.telemetry import TelemetrySettings

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "config" / "default.toml"


class ConfigError(ValueError):
    """A configuration problem, phrased for the operator (the CLI prints it as one line, exit status 2)."""


@dataclass(frozen=True)
class BusSettings:
    interface: str = "virtual"  # any python-can interface name
    channel: str | int = "eiknn"
    bitrate: int | None = None  # None: leave the interface's setting (SocketCAN sets it with `ip link`)
    receive_own_messages: bool = False


@dataclass(frozen=True)
class ControlSettings:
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

    @property
    def realtime(self) -> RealtimeSettings:
        return RealtimeSettings(self.cpu_affinity, self.realtime_priority)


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


@dataclass(frozen=True)
class Config:
    bus: BusSettings = field(default_factory=BusSettings)
    control: ControlSettings = field(default_factory=ControlSettings)
    servo: ServoGains = field(default_factory=ServoGains)
    estimator: EstimatorSettings = field(default_factory=EstimatorSettings)
    trajectory: TrajectorySettings = field(default_factory=TrajectorySettings)
    model: ModelSettings = field(default_factory=ModelSettings)
    logging: LogSettings = field(default_factory=LogSettings)
    telemetry: TelemetrySettings = field(default_factory=TelemetrySettings)
    source: Path | None = None

    @property
    def leg(self) -> Leg:
        """The leg every part of the service takes ([model] leg; nominal without one)."""
        return self.model.params

    @property
    def lifecycle(self) -> LifecycleSettings:
        c = self.control
        # a zero-order-held setpoint may lead the estimate by one period at full speed (the paper's 5 Hz: 20 mm)
        following = max(c.following_error, self.leg.limits.v_max * c.period)
        return LifecycleSettings(c.stale_periods, c.invalid_count, c.invalid_window_s, following)


# --- field checks: each returns the converted value or raises _NotAllowedError(what is allowed) ---------------


class _NotAllowedError(Exception):
    pass


Check = Callable[[Any], Any]


def _number(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False, integer: bool = False) -> Check:
    kind = "an integer" if integer else "a number"
    rng = (f" in ({lo}, {hi}]" if lo_open else f" in [{lo}, {hi}]") if lo is not None and hi is not None else (
        (f" > {lo}" if lo_open else f" ≥ {lo}") if lo is not None else "")
    allowed = kind + rng

    def check(v: Any) -> Any:
        if isinstance(v, bool) or not isinstance(v, int | float) or (integer and not isinstance(v, int)):
            raise _NotAllowedError(allowed)
        if not math.isfinite(v) or (lo is not None and (v <= lo if lo_open else v < lo)) or (hi is not None and v > hi):
            raise _NotAllowedError(allowed)
        return v if integer else float(v)

    return check


def _positive(integer: bool = False) -> Check:
    return _number(0, None, lo_open=True, integer=integer)


def _bool(v: Any) -> bool:
    if not isinstance(v, bool):
        raise _NotAllowedError("true or false")
    return v


def _choice(*options: str) -> Check:
    def check(v: Any) -> str:
        if v not in options:
            raise _NotAllowedError("one of " + ", ".join(f'"{o}"' for o in options))
        return v

    return check


def _text(v: Any) -> str:
    if not isinstance(v, str) or not v:
        raise _NotAllowedError("a non-empty string")
    return v


def _strings(v: Any) -> tuple[str, ...]:
    if not isinstance(v, list) or not all(isinstance(s, str) and s for s in v):
        raise _NotAllowedError('a list of strings, e.g. ["tcp/127.0.0.1:7447"]')
    return tuple(v)


def _point(v: Any) -> tuple[float, float]:
    if not (isinstance(v, list) and len(v) == 2 and all(isinstance(c, int | float) and not isinstance(c, bool)
                                                         and math.isfinite(c) for c in v)):
        raise _NotAllowedError("a foot position [x, y] in metres")
    return (float(v[0]), float(v[1]))


def _interface(v: Any) -> str:
    if v not in can.VALID_INTERFACES:
        raise _NotAllowedError("a python-can interface: " + ", ".join(sorted(can.VALID_INTERFACES)))
    return v


def _channel(v: Any) -> str | int:
    if isinstance(v, bool) or not isinstance(v, str | int) or v == "":
        raise _NotAllowedError('a channel name or number, e.g. "can0", "vcan0", "eiknn"')
    return v


def _cpus(v: Any) -> tuple[int, ...]:
    if not (isinstance(v, list) and all(isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in v)):
        raise _NotAllowedError("a list of CPU numbers, e.g. [1] (empty: leave the affinity as it is)")
    return tuple(sorted(set(v)))


def _endpoint_list(v: Any) -> tuple[str, ...]:
    eps = _strings(v)
    for ep in eps:
        proto, _, addr = ep.partition("/")
        if proto not in ("tcp", "udp", "tls", "quic", "unixsock-stream") or not addr:
            raise _NotAllowedError(f'Zenoh endpoints like "tcp/127.0.0.1:7447" ({ep!r} is not one)')
    return eps


class _Path:
    """Marker: a path, resolved against the config file's folder."""


def _section(name: str, table: Any, spec: Mapping[str, Check | type[_Path]], base: Path) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise ConfigError(f"[{name}] must be a table of settings, got {table!r}")
    out: dict[str, Any] = {}
    for key, value in table.items():
        if key not in spec:
            close = difflib.get_close_matches(key, list(spec), n=1)
            hint = f"; did you mean {name}.{close[0]}?" if close else ""
            raise ConfigError(f"{name}.{key}: unknown setting{hint} (known: {', '.join(spec)})")
        check = spec[key]
        if check is _Path:
            if not isinstance(value, str) or not value:
                raise ConfigError(f"{name}.{key} = {value!r}: expected a file or folder path as a string")
            p = Path(value).expanduser()
            out[key] = p if p.is_absolute() else base / p
            continue
        try:
            out[key] = check(value)  # type: ignore[operator]
        except _NotAllowedError as exc:
            raise ConfigError(f"{name}.{key} = {value!r}: expected {exc}") from None
    return out


# --- sections --------------------------------------------------------------------------------------------------------

_BUS = {"interface": _interface, "channel": _channel, "bitrate": _positive(integer=True),
        "receive_own_messages": _bool}
_CONTROL = {"rate_hz": _number(5, 5000), "arm": _bool, "stale_periods": _number(1, None, integer=True),
            "invalid_burst": None, "following_error": _positive(), "approach_speed": _number(0.01, 1.0),
            "settle_tolerance": _positive(), "settle_timeout": _positive(),
            "stuck_sensor_quanta": _number(0, None, integer=True),
            "mode": _choice("exact", "network"), "trigger": _choice("clock", "feedback"),
            "stream_timeout": _positive(), "stream_speed": _number(0.01, 1.0),
            "energy_comparison": _bool, "planner": _choice("network", "dp"),
            "start": _choice("searched", "network"), "trim": _choice("searched", "none"),
            "cpu_affinity": _cpus, "realtime_priority": _number(0, 99, integer=True), "allow_overrun": _bool}
_BURST = {"count": _number(1, None, integer=True), "window_s": _positive()}
_SERVO = {"kp": _number(0, None), "kv": _number(0, None), "ki": _number(0, None), "ff": _number(0, 2),
          "dp_floor": _positive(), "i_max": _number(0, None), "position_margin": _number(0, 0.01),
          "adapt_rate": _number(0, None), "adapt_coupling": _number(0, 1), "adapt_speed": _positive(),
          "gain_min": _number(0.05, 1), "gain_max": _number(1, 20), "offset_rate": _number(0, None),
          "offset_max": _number(0, None), "leak_rate": _number(0, None), "leak_max": _number(1, 100)}
_ESTIMATOR = {"quantum": _positive(), "noise_sigma": _number(0, None), "accel_sigma": _positive(),
              "gate": _positive(), "reinit_after": _number(1, None, integer=True), "max_age_s": _positive(),
              "v_sigma0": _positive(), "timing": _choice("counter", "arrival")}
_TRAJECTORY_KIND = {
    "table8": {"start": _point, "end": _point, "duration": _positive()},
    "gait": {"duration": _positive()},
    "excite": {"duration": _positive()},
    "random": {"seed": _number(0, None, integer=True), "duration": _positive()},
    "file": {"path": _Path},
}
# kinds whose whole path is known at load (the DP planner needs it); a new kind is refused until it is listed here
KNOWN_PATHS = ("table8", "gait", "excite", "random", "file")
_MODEL = {"path": _Path, "leg": _Path}
_LOGGING = {"dir": _Path, "enabled": _bool, "chunk_size": _positive(integer=True), "max_loss_s": _positive(),
            "rotate_bytes": _positive(integer=True), "rotate_seconds": _positive(),
            "queue": _positive(integer=True), "compression": _choice("zstd", "lz4", "none"), "fsync": _bool}
_TELEMETRY = {"enabled": _bool, "rate_hz": _number(0.1, 1000), "key_prefix": _text,
              "mode": _choice("peer", "client", "router"),
              "listen": _endpoint_list, "connect": _endpoint_list, "config_file": _Path,
              "queue": _positive(integer=True), "control": _bool}
_SECTIONS = ("bus", "control", "servo", "estimator", "trajectory", "model", "logging", "telemetry")


def _control(table: Any, base: Path) -> ControlSettings:
    raw = dict(table) if isinstance(table, dict) else table
    burst = raw.pop("invalid_burst", None) if isinstance(raw, dict) else None
    values = _section("control", raw, {k: v for k, v in _CONTROL.items() if v is not None}, base)
    if burst is not None:
        b = _section("control.invalid_burst", burst, _BURST, base)
        values.update({"invalid_count": b.get("count", ControlSettings.invalid_count),
                       "invalid_window_s": b.get("window_s", ControlSettings.invalid_window_s)})
    return ControlSettings(**values)


def _trajectory(table: Any, base: Path) -> TrajectorySettings:
    if not isinstance(table, dict):
        raise ConfigError(f"[trajectory] must be a table of settings, got {table!r}")
    raw = dict(table)
    kind = raw.pop("kind", TrajectorySettings.kind)
    try:
        _choice(*_TRAJECTORY_KIND)(kind)
    except _NotAllowedError as exc:
        raise ConfigError(f"trajectory.kind = {kind!r}: expected {exc}") from None
    loop = raw.pop("loop", TrajectorySettings.loop)
    try:
        loop = _bool(loop)
    except _NotAllowedError as exc:
        raise ConfigError(f"trajectory.loop = {loop!r}: expected {exc}") from None
    other = {k for spec in _TRAJECTORY_KIND.values() for k in spec} - set(_TRAJECTORY_KIND[kind])
    for key in raw:
        if key in other:
            raise ConfigError(f"trajectory.{key}: not a setting of kind = \"{kind}\" "
                              f"(its settings: kind, loop, {', '.join(_TRAJECTORY_KIND[kind])})")
    values = _section("trajectory", raw, _TRAJECTORY_KIND[kind], base)
    if kind == "file":
        if "path" not in values:
            raise ConfigError('trajectory.path: required for kind = "file" (a CSV of t, x, y)')
        if not values["path"].is_file():
            raise ConfigError(f"trajectory.path = {str(values['path'])!r}: no such file")
    return TrajectorySettings(kind=kind, loop=loop, **values)


def _owned(name: str, owner: type, values: dict[str, Any], renames: Mapping[str, str]) -> Any:
    """Build a settings class owned by another module, attributing its own validation errors to the field."""
    values = {renames.get(k, k): v for k, v in values.items()}
    for key, value in values.items():
        try:
            owner(**{key: value})
        except (TypeError, ValueError) as exc:
            toml_key = next((k for k, v in renames.items() if v == key), key)
            raise ConfigError(f"{name}.{toml_key} = {value!r}: {exc}") from None
    try:
        return owner(**values)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"[{name}]: {exc}") from None


def _model(table: Any, base: Path) -> ModelSettings:
    values = _section("model", table, _MODEL, base)
    path, leg = values.get("path"), values.get("leg")
    if path is not None and not path.is_file():
        raise ConfigError(f"model.path = {str(path)!r}: no such file (leave it out to use the shipped model)")
    if leg is None:
        return ModelSettings(path=path)
    try:
        params = load_leg(leg)
    except LegFileError as exc:
        raise ConfigError(f"model.leg: {exc} (leave it out for the nominal leg)") from None
    return ModelSettings(path=path, leg=leg, params=params)


def with_leg(config: Config, leg: Leg, path: Path | None) -> Config:
    """``config`` believing another leg (``hil demo --model-leg``): [model] leg replaced, and the filter's defaults that
    are the leg's limits with it where they were left at the old leg's."""
    old, e = config.leg.limits, config.estimator
    estimator = replace(e, accel_sigma=leg.limits.a_max if e.accel_sigma == old.a_max else e.accel_sigma,
                        v_sigma0=leg.limits.v_max if e.v_sigma0 == old.v_max else e.v_sigma0)
    return replace(config, model=replace(config.model, leg=path, params=leg), estimator=estimator)


def _logging(table: Any, base: Path) -> LogSettings:
    values = _section("logging", table, _LOGGING, base)
    if "dir" in values and not Path(table["dir"]).expanduser().is_absolute():
        values["dir"] = Path(table["dir"])  # an output: relative to the working directory
    return _owned("logging", LogSettings, values, {"queue": "queue_size"})


def _telemetry(table: Any, base: Path) -> TelemetrySettings:
    return _owned("telemetry", TelemetrySettings, _section("telemetry", table, _TELEMETRY, base),
                  {"queue": "queue_size"})


def parse_config(data: Mapping[str, Any], base: Path = Path("."), source: Path | None = None) -> Config:
    """Build a :class:`Config` from an already-parsed TOML document (paths relative to ``base``)."""
    for key in data:
        if key not in _SECTIONS:
            close = difflib.get_close_matches(key, _SECTIONS, n=1)
            hint = f"; did you mean [{close[0]}]?" if close else ""
            raise ConfigError(f"[{key}]: unknown section{hint} (known: {', '.join(_SECTIONS)})")
    bus = BusSettings(**_section("bus", data.get("bus", {}), _BUS, base))
    control = _control(data.get("control", {}), base)
    servo = ServoGains(**_section("servo", data.get("servo", {}), _SERVO, base))
    model = _model(data.get("model", {}), base)
    # the filter's defaults that are the leg's limits follow the configured leg (tuning.py: the nominal ones)
    limits = {"accel_sigma": model.params.limits.a_max, "v_sigma0": model.params.limits.v_max}
    estimator = EstimatorSettings(**{**limits, **_section("estimator", data.get("estimator", {}), _ESTIMATOR, base)})
    config = Config(bus=bus, control=control, servo=servo, estimator=estimator,
                    trajectory=_trajectory(data.get("trajectory", {}), base), model=model,
                    logging=_logging(data.get("logging", {}), base), telemetry=_telemetry(data.get("telemetry", {}),
                                                                                         base), source=source)
    _check_together(config)
    return config


def _check_together(c: Config) -> None:
    """Rules that tie fields of different sections (see hil.cycle.servo and estimator for the reasons)."""
    period = c.control.period
    if c.servo.kp * period >= 1.0:
        raise ConfigError(f"servo.kp = {c.servo.kp:g} with control.rate_hz = {c.control.rate_hz:g}: the sampled "
                          f"position loop is unstable unless kp < rate_hz (well damped at kp ≤ rate_hz/4 = "
                          f"{c.control.rate_hz / 4:g}); lower servo.kp or raise control.rate_hz")
    if c.estimator.max_age_s < period:
        raise ConfigError(f"estimator.max_age_s = {c.estimator.max_age_s:g} is shorter than one control period "
                          f"({period:g} s at control.rate_hz = {c.control.rate_hz:g}): every estimate would be "
                          f"stale; use at least {2 * period:g}")
    if c.control.planner == "dp" and c.trajectory.kind not in KNOWN_PATHS:
        raise ConfigError(f'control.planner = "dp" with trajectory.kind = "{c.trajectory.kind}": the DP plans the '
                          f"whole path at load, and this trajectory is not known in advance; use planner = "
                          f'"network" (kinds with a known path: {", ".join(KNOWN_PATHS)})')
    if c.bus.interface == "udp_multicast" and not str(c.bus.channel).startswith("239."):
        raise ConfigError(f"bus.channel = {c.bus.channel!r}: with udp_multicast use an administratively scoped IPv4 "
                          f'group such as "239.74.163.2" and run inside a private network namespace')


def load_config(path: Path | str | None = None) -> Config:
    """Read and check a TOML configuration file (``None``: the shipped default)."""
    path = DEFAULT_CONFIG if path is None else Path(path)
    try:
        text = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"config file {str(path)!r}: not found (the shipped default is {DEFAULT_CONFIG})") from None
    except OSError as exc:
        raise ConfigError(f"config file {str(path)!r}: cannot be read ({exc.strerror})") from None
    try:
        data = tomllib.loads(text.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(f"config file {str(path)!r}: not UTF-8 text (byte {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {str(path)!r}: TOML syntax error: {exc}") from None
    return parse_config(data, base=path.resolve().parent, source=path)
