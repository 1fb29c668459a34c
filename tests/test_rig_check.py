"""ops/rig_check.py's verdict on how the rig scenario operated the service with hil ctl (arm; one pass and the hold at
its end; load back.csv while holding; arm to start it). The scenario itself runs in the VM (.ci/run); here the
evidence is made the same way on the simulated rig: the service's controller and its control core
(hil.service.control.core) in lockstep, driven as ops/rig-scenario drives them, with the scenario's rate, servo
gains and allowances (shorter passes, the shipped approach speed and a 0.35 s staleness limit: a short run). The
records go into an MCAP file and the replies into ctl-NAME.json as `hil ctl --json` prints them, and
rig_check.gather reads the folder back. A good run passes; each way the operation can go wrong is caught, on a
real run (the load sent while the leg moves) or on the good run's evidence with one thing changed."""

from __future__ import annotations

import copy
import json
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Any
from unittest.mock import patch

import numpy as np
import pytest

from firmware_sim.faults import FaultSchedule, make_fault
from firmware_sim.firmware import FirmwareConfig, Rig
from firmware_sim.plant import PlantConfig
from hil.service import closed_loop
from hil.service.closed_loop import build_controller, run_lockstep
from hil.service.config import load_config
from hil.service.control.core import Command, ControlCore
from hil.service.control.paths import loaded_source
from hil.service.mcap_log import LogSettings, McapLogger
from hil.service.schemas import encode

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "ops"))
import rig_check  # noqa: E402

RATE = 10.0  # Hz, as the scenario
START, END = (0.278, -0.758), (0.178, -0.708)  # the scenario's line; the second path goes back along it
PASS_S = 2.5  # s per pass (the scenario: 12 s; shorter here, the rig's simulation costs CPU)
SILENCE = (0.5, 1.5)  # s: the rig sends nothing, so the first arm is refused for stale feedback and tried again
CLIENT = "hil ctl lab@rig pid 7"


def back_csv(pass_s: float = PASS_S) -> str:
    """The way back, END to START, with the first pass's rest-to-rest quintic timing (what the scenario writes)."""
    u = np.linspace(0.0, 1.0, 31)
    s = u**3 * (10 - 15 * u + 6 * u**2)
    x, y = END[0] + (START[0] - END[0]) * s, END[1] + (START[1] - END[1]) * s
    return "t,x,y\n" + "".join(f"{t:.3f},{a:.6f},{b:.6f}\n" for t, a, b in zip(pass_s * u, x, y, strict=True))


def _config(pass_s: float = PASS_S) -> Any:
    """rig.toml's settings, but for the approach speed (shipped: 0.5) and the staleness limit (3.5 periods, not the
    scenario's 1 s floor: the silence refuses the first arm sooner), and without the energy comparison's child."""
    c = load_config()
    return replace(c,
                   control=replace(c.control, rate_hz=RATE, stale_periods=3, following_error=0.05,
                                   stuck_sensor_quanta=0, energy_comparison=False, settle_timeout=10.0),
                   servo=replace(c.servo, kp=4.0, ki=10.0),
                   estimator=replace(c.estimator, max_age_s=3.5 / RATE, noise_sigma=1e-4),
                   trajectory=replace(c.trajectory, kind="table8", start=START, end=END, duration=pass_s,
                                      loop=False))  # fmt: skip


class Operator:
    """ops/rig-scenario's step 4 at cycle boundaries: arm (tried again after a stale-feedback refusal); once the
    status says holding (or, with ``load_while_moving``, once the pass is under way), load back.csv, and a second
    later arm to start it; once the status says it tracks, the link goes down 7/12 of a pass later (the scenario:
    --track 7 of 12 s). Keeps what the scenario would leave: scenario.env's entries, the replies, the records with
    their log times."""

    def __init__(self, config: Any, load_while_moving: bool, pass_s: float = PASS_S) -> None:
        self.controller = build_controller(config)
        probe = build_controller(config)  # validation uses its own solver, as the server does
        self.load = Command("load", CLIENT, source=loaded_source({"csv": back_csv(pass_s), "name": "back"}, config,
                                                                 probe.solver))  # fmt: skip
        self.pass_s = pass_s
        self.core = ControlCore(self.controller)
        self.moving = load_while_moving
        self.step, self.since = "arm", 0.0
        self.env: dict[str, str] = {}
        self.replies: dict[str, Any] = {}
        self.records: list[tuple[str, float, dict[str, Any]]] = []
        self.stop = threading.Event()

    def __call__(self, k: int, t: float, out: Any, rig: Any) -> None:
        self.records += [(ch, t, out.records[ch]) for ch in ("/foot", "/health", "/command")]
        self.records += [("/events", t, e) for e in out.events]
        commands: list[tuple[Command, str]] = []
        status = self.core.status(t)
        if self.step == "arm" and t >= SILENCE[0] + 0.5 * (SILENCE[1] - SILENCE[0]) and not self.env:
            commands = [(Command("arm", CLIENT), "arm")]  # inside the silence: refused, no fresh feedback
        elif self.step == "arm" and t >= SILENCE[1] + 0.5:
            commands = [(Command("arm", CLIENT), "arm")]
        elif self.step == "armed" and (status["holding"] or (self.moving and status["phase"] == "track")):
            self.env["holding_at"], self.step, self.since = f"{t}", "hold", t
        elif self.step == "hold" and t >= self.since + 1.0:
            commands, self.step, self.since = [(self.load, "load")], "loaded", t
        elif self.step == "loaded" and t >= self.since + 1.0:
            self.env["start_sent_at"] = f"{t}"
            commands = [(Command("arm", CLIENT), "start")]
        elif self.step == "started" and status["phase"] == "track":  # after the start's approach and settle
            self.env["second_tracking_at"], self.step, self.since = f"{t}", "tracking", t
        elif self.step == "tracking" and t >= self.since + 7 / 12 * self.pass_s:
            self.env["link_down_at"] = f"{t}"
            self.stop.set()
        if commands:
            self.step = {"arm": "arming", "load": self.step, "start": "starting"}[commands[0][1]]
        for name, outcome in self.core.boundary(t, commands):
            self.replies[name] = json.loads(encode(outcome.reply()))  # as the server sends it, hil ctl prints it
            rc = 0 if outcome.ok else 2 if outcome.invalid else 1
            self.env[f"ctl_{name}_rc"] = f"{rc}"
            if name == "arm":
                self.env["ctl_arm_tries"] = f"{int(self.env.get('ctl_arm_tries', '0')) + 1}"
                self.step = "armed" if outcome.ok else "arm"
            if name == "start":
                self.env["second_path_at"], self.step, self.since = f"{t}", "started", t


class SlowRig(Rig):
    """The rig in slow motion, as firmware-sim --when-late slow leaves it on a CPU too slow for real time (the VM
    guest): its clock runs at SPEED of the service's; a frame leaves when its sample's time comes on the rig's clock,
    received at the service's time. Commands act from the rig's time of their arrival."""

    speed = 1.0

    def step_until(self, t: float) -> None:
        super().step_until(self.speed * t)

    def handle_frame(self, msg: Any, t: float | None = None) -> Any:
        return super().handle_frame(msg) if t is None else super().handle_frame(msg, t=self.speed * t)

    def frames_due(self, t: float) -> list[Any]:
        out = super().frames_due(self.speed * t)
        for msg in out:
            msg.timestamp /= self.speed
        return out


@contextmanager
def rig_at(speed: float) -> Iterator[None]:
    """run_lockstep's rig in slow motion at ``speed`` (1: as fast as the service's clock)."""
    slow = type("SlowRigAt", (SlowRig,), {"speed": speed})
    with patch.object(closed_loop, "Rig", slow):
        yield


def operated_run(folder: Path, load_while_moving: bool = False, pass_s: float = PASS_S, speed: float = 1.0) -> Path:
    """The scenario's operation on the simulated rig, its passes ``pass_s`` long, the rig at ``speed`` of real time
    (the service's clock): the bus silence at the same service time, the run as much longer as the rig is slower."""
    config = _config(pass_s)
    op = Operator(config, load_while_moving, pass_s)
    silence = FaultSchedule([make_fault({"kind": "bus_silence", "at_s": SILENCE[0] * speed,
                                         "until_s": SILENCE[1] * speed})])  # fmt: skip
    seconds = (30.0 + 4 * (pass_s - PASS_S)) / speed  # the link goes down before: op.stop ends it there
    with rig_at(speed):
        run_lockstep(config, seconds, firmware=FirmwareConfig(command_timeout=5.0 / RATE), faults=silence, arm=False,
                     controller=op.controller, on_cycle=op, stop=op.stop, plant=PlantConfig(step=1e-4))  # fmt: skip
    assert op.stop.is_set(), f"the operation did not get to the link-down point: {op.step}, {op.env}"
    logger = McapLogger(LogSettings(dir=folder / "logs"), run_id="rig")
    logger.start()
    for channel, t, record in op.records:
        assert logger.submit(channel, round(t * 1e9), record)
    assert logger.stop()
    (folder / "scenario.env").write_text("".join(f"{k}={v}\n" for k, v in op.env.items()))
    for name, reply in op.replies.items():
        (folder / f"ctl-{name}.json").write_text(json.dumps(reply) + "\n")
    (folder / "back.csv").write_text(back_csv(pass_s))
    return folder


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> rig_check.Evidence:
    return rig_check.gather(operated_run(tmp_path_factory.mktemp("rig")))


def problems(ev: rig_check.Evidence) -> tuple[dict[str, Any], list[str]]:
    fig: dict[str, Any] = {}
    return fig, rig_check.operation_problems(ev, fig)


def test_the_operation_as_the_scenario_does_it_passes(good: rig_check.Evidence) -> None:
    fig, found = problems(good)
    assert found == [], found
    assert fig["hil_ctl_exit"] == {"arm": "0", "load": "0", "start": "0"} and fig["arm_tries"] == "2"
    assert fig["commands_logged"] == rig_check.EXPECTED_COMMANDS
    assert [c for c, _ in fig["commands_refused"]] == ["arm"]  # the stale-feedback refusal, tried again
    assert fig["held_at_end_cycles"] >= 10 and fig["held_off_mm"] < 0.01  # 2 s at 10 Hz, at the end exactly
    assert 0.6 < fig["second_path_progress"] < 1.0  # the link went down while the leg was on its way back
    assert fig["second_path_error_pct"] < rig_check.PATH_BOUND_PCT / 2  # on its path, with room


def test_a_load_sent_while_the_leg_moves_is_caught(tmp_path: Path) -> None:
    ev = rig_check.gather(operated_run(tmp_path, load_while_moving=True))
    assert ev.ctl["load"]["ok"] is False and "moving" in ev.ctl["load"]["reason"]  # the service refused it
    _, found = problems(ev)
    assert any(p.startswith("hil ctl load: exit 1") for p in found), found
    assert any(p.startswith("hil ctl start: exit 1") for p in found), found  # arm while moving: refused too
    assert any("accepted commands" in p for p in found) and any("refused commands" in p for p in found), found
    assert any("no hold" in p for p in found), found


def changed(ev: rig_check.Evidence, **env: float | str) -> rig_check.Evidence:
    ev = copy.deepcopy(ev)
    ev.env.update({k: str(v) for k, v in env.items()})
    return ev


def test_each_other_way_the_operation_goes_wrong_is_a_problem(good: rig_check.Evidence) -> None:
    def caught(ev: rig_check.Evidence, text: str) -> bool:
        found = problems(ev)[1]
        return any(text in p for p in found)

    ev = changed(good, ctl_start_rc=124)  # the start's hil ctl call timed out (the scenario's bound)
    assert caught(ev, "hil ctl start: exit 124")
    ev = changed(good)
    ev.ctl["load"] = {}  # no reply written
    assert caught(ev, "hil ctl load: exit 0, ok None")
    ev = changed(good)
    ev.ctl["start"]["status"]["trajectory"] = "table8"  # the start ran the first path again, not the loaded one
    assert caught(ev, "hil ctl start")
    ev = changed(good)
    for _, record in ev.log["/events"]:
        if record.get("kind") == "command":
            record["client"] = "a script"
    assert caught(ev, "client")
    ev = changed(good)  # a refusal the scenario does not try again
    first = next(r for _, r in ev.log["/events"] if r.get("kind") == "command")
    first["reason"] = "starting: no feedback from the rig yet"
    assert caught(ev, "refused commands other than")
    ev = changed(good)
    ev.second_path = ev.second_path + np.array([0.0, 0.005, 0.0])  # held 5 mm away from where the second path starts
    assert caught(ev, "no hold")
    ev = changed(good)
    ev.second_path = None
    assert caught(ev, "back.csv")
    started = float(good.env["second_path_at"])
    assert caught(changed(good, link_down_at=started + 0.5), "not followed")  # the link down before it got far
    assert caught(changed(good, holding_at=float(good.env["start_sent_at"]) - 0.2), "no hold")  # 2 cycles held
    ev = changed(good)
    for t, record in ev.log["/foot"]:
        if t / 1e9 > started + 1.0:
            record["actual"] = [record["actual"][0] + 0.03, record["actual"][1]]  # 30 mm off on the way back
    assert caught(ev, "on the second path the foot left its path")


def _slowed(ev: rig_check.Evidence, lag: int, off_m: float = 0.0) -> rig_check.Evidence:
    """The good run's evidence as a slower rig would leave it: the foot measured where the setpoint was ``lag``
    cycles earlier (behind it along the path, as a plant in slow motion lags), plus ``off_m`` across the path."""
    ev = copy.deepcopy(ev)
    since = 0  # cycles into the current run of tracking cycles (each starts settled at its path's start)
    history: list[list[float]] = []
    for _, record in ev.log["/foot"]:
        since = since + 1 if record.get("tracking") else 0
        history = history[-lag:] if since > 1 else []
        history.append(record["desired"])
        x, y = history[max(len(history) - 1 - lag, 0)]
        record["actual"] = [x + off_m * 0.447, y + off_m * 0.894]  # across the line (0.278,-0.758)->(0.178,-0.708)
    return ev


def test_the_scenario_passes_with_the_rig_at_half_speed(tmp_path: Path) -> None:
    """The operation with the scenario's own 12 s passes on a rig in slow motion at half speed (SlowRig; the VM
    guest's rig runs at 0.3-0.9x real time): the tracking bound and the operation's checks hold, while the error
    against the setpoint of the same cycle grows as the rig slows (reported). Measured with SPEED 1 / 0.5 / 0.25:
    off the path at most 1.65 / 2.93 / 4.1 % of its length; behind its setpoint up to 1.7 / 4.4 / 5.5 % of travel
    (40 s of compute each: the suite runs the half speed)."""
    speed = 0.5
    ev = rig_check.gather(operated_run(tmp_path, pass_s=12.0, speed=speed))
    fig, found = rig_check.assess(ev)
    print(f"rig at {speed:g}x: off its path {fig['path_error_pct']} %, second path {fig['second_path_error_pct']} %; "
          f"behind its setpoint {fig['peak_error_pct']} % of travel")
    assert max(fig["path_error_pct"], fig["second_path_error_pct"]) <= rig_check.PATH_BOUND_PCT, fig
    assert operation_problems_only(found) == [], found
    assert fig["second_path_progress"] >= rig_check.MIN_SECOND_PATH_PROGRESS and fig["tracked_s"] >= 10.0


def operation_problems_only(found: list[str]) -> list[str]:
    """The problems a lockstep run can have: not those of the scenario's processes and files, which it has none of
    (the broken run, exit statuses, telemetry, the link's lines)."""
    absent = ("hil run --channel vcan9", "process exit status", "frames not exchanged", "checksum errors",
              "subscriber", "no can_error", "did not return to inactive", "log lacks the line", "firmware-sim did not",
              "achieved control rate")  # fmt: skip
    return [p for p in found if not any(a in p for a in absent)]


def test_the_tracking_bound_does_not_depend_on_the_rigs_speed(good: rig_check.Evidence) -> None:
    """A leg behind its setpoint along the path (a rig at half speed and slower: 5 to 20 cycles at 10 Hz, up to 2 s
    behind) passes; a leg off its path by more than the bound fails at any speed."""
    for lag in (5, 10, 20):
        fig, found = rig_check.assess(_slowed(good, lag))
        assert fig["path_error_pct"] < 0.5 and not any("left its path" in p for p in found), (lag, fig, found)
        assert max(fig["peak_error_pct"]) > rig_check.PATH_BOUND_PCT  # behind the setpoint: reported, not judged
    # the safe state after the link goes down: within 2 s, or 4 of the run's own cycles where those are longer
    ev = changed(good, rate_hz=10)
    assert rig_check.safe_state_within_s(ev) == rig_check.SAFE_STATE_WITHIN_S  # no summary: as stated
    ev.summary = {"timing": {"compute_us": {"p99": 10e3}}}
    assert rig_check.safe_state_within_s(ev) == 2.0  # 4 x 0.11 s
    ev.summary = {"timing": {"compute_us": {"p99": 560e3}}}  # the guest at 0.2x: 0.66 s cycles
    assert rig_check.safe_state_within_s(ev) == pytest.approx(2.64)
    # the bound as stated down to half speed; below it the settle's transient grows (wound-up integrator): wider
    assert [rig_check.path_bound_pct(f) for f in (None, 1.0, 0.5, 0.25, 0.1)] == [5.0, 5.0, 5.0, 10.0, 15.0]
    off = 0.012  # 12 mm across the 112 mm line: 10.7 % of it
    for lag in (0, 10):
        fig, found = rig_check.assess(_slowed(good, lag, off))
        assert any("the foot left its path" in p for p in found), (lag, fig)
        assert any("on the second path the foot left its path" in p for p in found), (lag, found)
