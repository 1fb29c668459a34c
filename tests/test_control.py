"""The control interface's rules (hil.service.control.core) on the closed loop, on its simulated clock: commands
applied at cycle boundaries of a real controller driving the simulated rig; and a loaded path's validation."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from firmware_sim.faults import FaultSchedule, make_fault
from firmware_sim.firmware import FirmwareConfig
from hil.cycle.path_record import path_record
from hil.cycle.trajectory_source import TrajectorySource, build_trajectory
from hil.eiknn import PAPER_MODEL
from hil.service.closed_loop import build_controller, run_lockstep
from hil.service.config import load_config, parse_config
from hil.service.control import schemas
from hil.service.control.core import Command, ControlCore, Target
from hil.service.control.paths import check_commanded, loaded_source
from hil.trajectory import TrajectoryError

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

REPO = Path(__file__).resolve().parents[1]
RATE = 200.0
F_CSV = "t,x,y\n0,0.10,-0.65\n1.5,0.16,-0.65\n"
G_CSV = "t,x,y\n0,0.16,-0.62\n1.5,0.10,-0.62\n"


def _config(**trajectory: Any) -> Any:
    """The shipped configuration at RATE, without the two searches a path's load runs beside the cycle: the path
    energy comparison (a DP over the path) and the acceleration trim. They were 80 % of this file's CPU (88 s of
    the suite's), and the rules here do not depend on them; a load with both runs in tests/test_control_process.py
    (the lab workflow, the shipped configuration) and the VM scenarios, each search in its own tests."""
    config = load_config()
    control = replace(config.control, rate_hz=RATE, energy_comparison=False, trim="none")
    return replace(config, control=control,
                   trajectory=replace(config.trajectory, **{"loop": False, **trajectory}))  # fmt: skip


class Script:
    """Commands at given cycles, applied at the boundary after that cycle; the outcomes and the records kept."""

    def __init__(self, controller: Any, at: dict[int, list[Command]],
                 targets: dict[int, list[tuple[float, ...]]] | None = None) -> None:  # fmt: skip
        self.core = ControlCore(controller)
        self.at, self.targets = at, targets or {}
        self.feet: list[tuple[list[float], list[float]]] = []
        self.v_ref: list[list[float]] = []
        self.outcomes: dict[str, list[Any]] = {}
        self.events: list[dict[str, Any]] = []
        self.enabled: list[bool] = []
        self.states: list[str] = []
        self.phases: list[str] = []
        self.previews: list[str] = []
        self.paths: dict[int, dict[str, Any]] = {}  # cycle -> the /path record of the cycles that changed it

    def __call__(self, k: int, t: float, out: Any, rig: Any) -> None:
        self.events += out.events
        self.enabled.append(out.records["/command"]["enabled"])
        self.states.append(out.state.value)
        self.phases.append(self.core.controller.phase)
        self.previews.append(out.records["/health"]["preview"])
        if out.path is not None:
            self.paths[out.records["/health"]["cycle"]] = path_record(out.path)
        self.feet.append((out.records["/foot"]["desired"], out.records["/foot"]["actual"]))
        self.v_ref.append(out.records["/setpoint"]["v_ref"])
        commands = [(c, f"{c.name}@{k}") for c in self.at.get(k, [])]
        targets = [Target(t, *xy) for xy in self.targets.get(k, [])]
        for token, outcome in self.core.boundary(t, commands, targets):
            self.outcomes.setdefault(token, []).append(outcome)

    def outcome(self, token: str) -> Any:
        (outcome,) = self.outcomes[token]
        return outcome


def _run(config: Any, seconds: float, at: dict[int, list[Command]], faults: FaultSchedule | None = None,
         targets: dict[int, list[tuple[float, ...]]] | None = None) -> Script:
    controller = build_controller(config)
    script = Script(controller, at, targets)
    firmware = FirmwareConfig(command_timeout=5.0 / RATE)  # as hil demo sets it for its rate
    run_lockstep(config, seconds, firmware=firmware, arm=False, controller=controller, on_cycle=script, faults=faults)
    return script


def _load(config: Any, csv: str, name: str, controller: Any) -> Command:
    request = {"csv": csv, "name": name}
    return Command("load", "tester", source=loaded_source(request, config, controller.solver))


def test_arm_load_disarm_follow_the_rules_and_every_command_is_an_event() -> None:
    config = _config()
    probe = build_controller(config)  # validation uses its own solver, as the server does
    F, G = _load(config, F_CSV, "F", probe), _load(config, G_CSV, "G", probe)
    at = {20: [Command("status", "tester"), F],  # inactive: replaces the path
          21: [Command("arm", "tester")],
          60: [G],  # moving: refused
          80: [Command("rearm", "tester")],  # not in fault
          120: [Command("disarm", "tester")]}  # fmt: skip
    s = _run(config, 0.8, at)
    assert s.outcome("status@20").status["state"] == "inactive"
    load = s.outcome("load@20")
    assert load.ok and load.status["trajectory"] == "F" and load.status["state"] == "inactive"
    arm = s.outcome("arm@21")  # answered a cycle later, with the state that cycle reached
    assert arm.ok and arm.status["state"] == "active" and arm.status["armed_by"] == "tester"
    assert s.states[22] == "active" and s.enabled[22]
    refused = s.outcome("load@60")
    assert not refused.ok and "moving" in refused.reason and refused.status["trajectory"] == "F"
    assert not s.outcome("rearm@80").ok
    disarm = s.outcome("disarm@120")
    assert disarm.ok and disarm.status["state"] == "inactive" and disarm.status["armed_by"] is None
    assert not s.enabled[121]  # the cycle after the boundary sends the null command (within 2 periods)
    records = [e for e in s.events if e["kind"] == "command"]
    assert [(e["command"], e["ok"]) for e in records] == [
        ("load", True), ("arm", True), ("load", False), ("rearm", False), ("disarm", True)]
    assert all(schemas_ok(e) for e in records) and records[1]["client"] == "tester"


def test_the_path_is_sent_on_the_cycles_that_change_it_and_on_no_other() -> None:
    """/path: the configuration's line at the first cycle, a load, the motion's start after the approach (t_start),
    the disarm (t_start back to null); the cycles in between carry none."""
    config = _config()
    F = _load(config, F_CSV, "F", build_controller(config))
    s = _run(config, 2.5, {20: [F], 21: [Command("arm", "tester")], 450: [Command("disarm", "tester")]})
    settled = s.phases.index("track") - 1  # the settle's last cycle: its time is the path's time 0
    assert sorted(s.paths) == [0, 21, settled, 451], sorted(s.paths)
    first, loaded, started, stopped = (s.paths[k] for k in sorted(s.paths))
    assert first["name"] == "table8" and loaded["name"] == started["name"] == stopped["name"] == "F"
    np.testing.assert_array_equal(loaded["points"], F.source.samples[::round(0.02 * RATE)])  # every 20 ms
    assert loaded["dt"] == pytest.approx(0.02) and not loaded["loop"]
    assert [r["t_start"] for r in (first, loaded, stopped)] == [None, None, None]
    assert started["t_start"] == pytest.approx(settled / RATE)
    from hil.service.schemas import problems

    assert all(problems("/path", r) == [] for r in s.paths.values())


def test_arm_is_refused_before_any_feedback() -> None:
    core = ControlCore(build_controller(_config()))
    ((_, outcome),) = core.boundary(0.0, [(Command("arm", "early"), None)])
    assert not outcome.ok and "starting" in outcome.reason and outcome.status["state"] == "starting"
    assert not core.controller.lifecycle.armed


def test_an_arm_refused_because_the_feedback_went_stale_does_not_activate_later() -> None:
    # the bus falls silent; arm is sent at the last boundary at which the feedback is still fresh, so the request is
    # accepted and the next cycle finds the feedback stale: the reply is a refusal, and when the frames come back
    # the leg must stay inactive until someone arms it again (it used to activate on its own)
    config = _config()
    controller = build_controller(config)
    core = ControlCore(controller)
    limit = core._max_age()
    sent: list[float] = []
    outcomes: list[Any] = []
    states: list[str] = []

    def on_cycle(k: int, t: float, out: Any, rig: Any) -> None:
        states.append(out.state.value)
        commands = []
        if not sent and t > 0.5 and limit - controller.period < core._feedback_age(t) <= limit:
            commands = [(Command("arm", "late"), "arm")]
            sent.append(t)
        outcomes.extend(o for _, o in core.boundary(t, commands))

    faults = FaultSchedule([make_fault({"kind": "bus_silence", "at_s": 0.5, "until_s": 0.6})])
    run_lockstep(config, 1.0, firmware=FirmwareConfig(command_timeout=5.0 / RATE), arm=False, controller=controller,
                 on_cycle=on_cycle, faults=faults)  # fmt: skip
    (arm,) = outcomes
    assert not arm.ok and arm.status["state"] == "inactive"
    assert states[-1] == "inactive" and "active" not in states  # the frames came back at 0.6 s; nobody armed again
    assert not controller.lifecycle.armed
    assert "stale" in arm.reason and "arm again" in arm.reason  # and the reply says what to do (the scenarios retry
    assert "fresh feedback" in arm.reason  # an arm refused for "fresh feedback": ops/rig_check.py, systemd_check.py)


def schemas_ok(event: dict[str, Any]) -> bool:
    from hil.service.schemas import problems

    return problems("/events", event) == []


def test_a_path_loaded_while_holding_at_its_end_is_staged_until_arm_starts_it() -> None:
    config = _config(kind="table8", start=(0.10, -0.65), end=(0.14, -0.65), duration=0.6)
    probe = build_controller(config)
    G = _load(config, G_CSV, "G", probe)
    # the load comes after the path's end: approach, settle and 0.6 s of motion take well under 3 s (600 cycles)
    at = {2: [Command("arm", "tester")], 600: [G], 601: [Command("status", "tester")], 620: [Command("arm", "tester")]}
    s = _run(config, 4.5, at)
    staged = s.outcome("load@600")
    assert staged.ok and staged.status["staged"] and staged.status["holding"], staged
    assert s.outcome("status@601").status["trajectory"] == "G" and s.states[610] == "active"
    assert s.phases[615] == "track"  # still holding the old path's end: nothing moves before arm
    assert s.previews[615] == "path"  # the policy network (the service's default) sees the (held) path ahead
    start = s.outcome("arm@620")
    assert start.ok and start.status["state"] == "active" and start.status["trajectory"] == "G"
    assert not start.status["staged"] and s.phases[622] in ("approach", "settle")
    assert "track" in s.phases[700:] and all(s.enabled[20:])


def test_rearm_clears_a_fault_once_its_cause_is_gone_then_arm_moves_again() -> None:
    config = _config()
    silence = FaultSchedule([make_fault({"kind": "bus_silence", "at_s": 0.3, "until_s": 0.4})])
    at = {10: [Command("arm", "tester")], 70: [Command("rearm", "tester")], 100: [Command("arm", "tester")],
          101: [Command("rearm", "tester")], 110: [Command("arm", "tester")]}  # fmt: skip
    s = _run(config, 0.8, at, faults=silence)
    assert s.states[65] == "fault"
    assert not s.outcome("arm@100").ok or s.outcome("rearm@70").ok
    rearm = s.outcome("rearm@70")  # the bus is back at 0.4 s (cycle 80): the cause is still present at 70
    assert not rearm.ok and rearm.status["state"] == "fault"
    assert not s.outcome("arm@100").ok and "rearm first" in s.outcome("arm@100").reason
    assert s.outcome("rearm@101").ok and s.outcome("rearm@101").status["state"] == "inactive"
    assert s.outcome("arm@110").ok and s.states[112] == "active"


def test_a_loaded_path_is_validated_like_a_file() -> None:
    config = _config()
    solver = build_controller(config).solver
    with pytest.raises(TrajectoryError, match="outside the leg's reachable workspace"):
        loaded_source({"csv": "t,x,y\n0,0.1,-0.65\n2,1.1,-0.65\n", "name": "far"}, config, solver)
    with pytest.raises(TrajectoryError, match="beyond the limits"):  # in the workspace, far too fast
        loaded_source({"csv": "t,x,y\n0,0.0,-0.6\n0.2,0.3,-0.7\n", "name": "fast"}, config, solver)
    with pytest.raises(TrajectoryError, match="header"):
        loaded_source({"csv": "x,y\n1,2\n", "name": "bad"}, config, solver)
    with pytest.raises(TrajectoryError, match=r"trajectory\.duration"):
        loaded_source({"kind": "table8", "params": {"duration": -1}}, config, solver)
    gait = loaded_source({"kind": "gait"}, config, solver)  # the kind's default period is within the limits
    assert gait.loop and gait.trajectory.source == "gait"
    line = loaded_source({"kind": "table8", "params": {"start": [0.0, -0.6], "end": [0.2, -0.65],
                                                       "duration": 3.0}}, config, solver)  # fmt: skip
    assert not line.loop and np.allclose(line.start, [0.0, -0.6])


@pytest.mark.parametrize("rate", [200.0, 1000.0])
def test_every_shipped_trajectory_default_is_within_the_limits(rate: float) -> None:
    """The papercut: kind = "gait" with its default duration was refused (a 2 s gait is too fast)."""
    config = load_config()
    config = replace(config, control=replace(config.control, rate_hz=rate))
    solver = build_controller(config).solver
    for kind in ("table8", "gait", "random"):
        settings = parse_config({"trajectory": {"kind": kind}}).trajectory
        check_commanded(TrajectorySource(build_trajectory(settings), 1 / rate, settings.loop), solver)


def test_docs_carry_the_control_tables() -> None:
    assert schemas.markdown() in (REPO / "docs" / "control.md").read_text(), \
        "regenerate: python -m hil.service.control.schemas"
    assert schemas.problems(schemas.REPLY, schemas.EXAMPLES["reply"]) == []
    assert schemas.problems(schemas.REQUESTS["load"], schemas.EXAMPLES["request load"]) == []
    assert schemas.problems(schemas.TARGET_SCHEMA, schemas.EXAMPLES["target"]) == []
    assert schemas.problems(schemas.REQUESTS["arm"], {"client": "x", "force": True})  # unknown field named


def test_streamed_targets_are_followed_within_the_limits_rejected_outside_and_held_when_silent() -> None:
    config = _config()
    config = replace(config, control=replace(config.control, stream_timeout=0.3))
    at = {5: [Command("stream", "joystick")], 6: [Command("arm", "joystick")]}
    # after the approach (the stream starts where the foot is: a short settle), targets every 50 ms for 1.5 s along
    # a 40 mm line, one far outside the workspace; then silence
    line = {100 + 10 * i: [(0.10 + 0.04 * i / 30, -0.66)] for i in range(31)}
    line[155] = [(1.5, -0.66)]
    s = _run(config, 3.5, at, targets=line)
    assert s.outcome("stream@5").ok and s.outcome("stream@5").status["mode"] == "stream"
    assert s.outcome("arm@6").ok and all(s.enabled[8:])
    counts = s.core.target_counts()
    assert counts["received"] == 32 and counts["rejected"] == 1 and "workspace" in counts["last_rejection"]
    desired = np.array([d for d, _ in s.feet])
    actual = np.array([a for _, a in s.feet])
    # the foot goes to the last target (0.14, -0.66) and holds there after the silence
    np.testing.assert_allclose(desired[-1], [0.14, -0.66], atol=1e-4)
    assert counts["silences"] == 1 and counts["silent"]
    assert np.abs(desired[-50:] - desired[-1]).max() < 1e-9  # holding: not a micron of motion
    # within the HDU speed and acceleration limits while following (measured: 0.050 m/s, 0.49 m/s²), and followed:
    # the foot error stays small (measured 1.5 mm)
    track = int(np.argmax([p == "track" for p in s.phases]))
    v_ref = np.array(s.v_ref)[track + 1:]
    limits = build_controller(config).leg.limits
    assert np.abs(v_ref).max() <= limits.v_max
    assert np.abs(np.diff(v_ref, axis=0)).max() / (1 / RATE) <= limits.a_max
    assert np.nanmax(np.linalg.norm(desired[track:] - actual[track:], axis=1)) < 3e-3
    texts = [e["text"] for e in s.events if e["kind"] == "info"]
    assert any("rejected" in t for t in texts) and any("stream silent" in t for t in texts)
    # /path: in stream mode, each target taken (the one outside the workspace is not), at the cycle after it came
    streamed = {k: r["target"] for k, r in s.paths.items() if r["mode"] == "stream" and r["target"] is not None}
    assert streamed == {k + 1: list(xy) for k, (xy,) in line.items() if k != 155}


def test_the_network_says_what_it_saw_of_the_path_ahead() -> None:
    """/health.preview: the policy network (the default) sees the path while it follows a trajectory and only the
    posture on streamed targets (no path ahead); the paper's network takes no preview."""
    config = _config()
    assert config.model.path is None  # the service's default model
    s = _run(config, 1.5, {2: [Command("arm", "tester")]})
    track = s.phases.index("track")
    assert set(s.previews[track:]) == {"path"}
    s = _run(config, 1.5, {5: [Command("stream", "tester")], 6: [Command("arm", "tester")]},
             targets={200: [(0.12, -0.66)]})  # fmt: skip
    track = s.phases.index("track")
    assert set(s.previews[track:]) == {"posture_only"}
    paper = replace(config, model=replace(config.model, path=PAPER_MODEL))
    s = _run(paper, 1.5, {2: [Command("arm", "tester")]})
    track = s.phases.index("track")
    assert set(s.previews[track:]) == {"not_used"}
