"""The start-up rate check (hil/service/rate_check.py) and the deadline grid it shares with the service
(hil/service/pacing.py): the verdict from figures, the arms it holds back or refuses (in lockstep), and `hil run`
reporting it. No timing is asserted: the verdict is judged either way, from the figures the run reports."""

from __future__ import annotations

import json
import subprocess
import sys
import uuid
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from firmware_sim.firmware import FirmwareConfig
from hil.service.closed_loop import build_controller, run_lockstep
from hil.service.config import ConfigError, load_config, parse_config
from hil.service.control.core import Command, ControlCore
from hil.service.pacing import MISS_MARGIN_PCT, PacingFigures, bare_loop, next_slot
from hil.service.rate_check import MIN_CYCLES, MIN_EXCESS_MISSES, RateCheck, judge, rate_that_would_hold

compute = pytest.mark.compute  # the tests that only compute (tests/conftest.py); the last one runs `hil run`


def _bare(misses: int, cycles: int = 1000) -> PacingFigures:
    return PacingFigures(1000.0, 1.0, cycles, misses, 20.0)


@compute
def test_the_grid_skips_ahead_after_an_overrun_and_counts_it() -> None:
    t0, period = 10.0, 0.001
    assert next_slot(10.0005, t0, 1, period) == (1, False)  # ended before the next deadline
    assert next_slot(10.0010, t0, 1, period) == (1, False)  # exactly on it: not late
    assert next_slot(10.0011, t0, 1, period) == (2, True)  # past it: the next deadline still ahead
    assert next_slot(10.0052, t0, 1, period) == (6, True)  # five periods lost: one miss, no burst


@compute
def test_the_verdict_from_the_compute_and_the_misses_beside_the_bare_loops() -> None:
    fast = [300.0] * 990 + [400.0] * 10
    held = judge(1000.0, fast, 2, _bare(2), allow_overrun=False)  # as many misses as the machine alone
    assert held.holds and held.would_hold_hz is None and "holds on this machine" in held.line()
    # the cycle's misses beyond the bare loop's by the margin (0.2 % of 1000 cycles): not held, though the compute fits
    missed = judge(1000.0, fast, 2 + MIN_EXCESS_MISSES, _bare(2), allow_overrun=False)
    assert MIN_EXCESS_MISSES / 1000 * 100 >= MISS_MARGIN_PCT  # two misses are beyond the margin at 1 kHz
    # one miss beyond the machine's in a short window (200 cycles: 0.5 %) is not evidence of a 0.1 % rate
    assert judge(200.0, fast[:200], 1, PacingFigures(200.0, 1.0, 200, 0, 20.0), False).holds
    assert not judge(200.0, fast[:200], 2, PacingFigures(200.0, 1.0, 200, 0, 20.0), False).holds
    assert not missed.holds and missed.would_hold_hz == 500.0  # below the configured rate, room for 2 × p99
    assert "not arming" in missed.line() and "control.allow_overrun = true" in missed.line()
    # the compute p99 over the period: not held, whatever the misses
    slow = judge(1000.0, [900.0] * 980 + [1375.0] * 20, 0, _bare(0), allow_overrun=True)
    assert not slow.holds and slow.compute_p99_us == pytest.approx(1375.0)
    assert slow.would_hold_hz == 200.0 and "arming anyway" in slow.line()
    assert rate_that_would_hold(150_000.0, 1000.0) is None  # not even 5 Hz: said so
    assert "no rate down to 5 Hz" in judge(10.0, [150_000.0] * 30, 0, _bare(0), False).line()
    assert not judge(1000.0, [], 0, _bare(0), False).holds  # nothing measured holds nothing


@compute
def test_the_bare_loop_runs_the_grid_and_stops_when_asked() -> None:
    figures = bare_loop(200.0, 0.1)
    assert 0 < figures.cycles <= 21 and 0 <= figures.misses <= figures.cycles and figures.late_p99_us >= 0.0
    calls: list[int] = []
    stopped = bare_loop(200.0, 60.0, stop=lambda: calls.append(1) or len(calls) >= 3)  # type: ignore[func-returns-value]
    assert stopped.cycles == 2  # the third check ends it, long before its 60 s


@compute
def test_allow_overrun_is_a_checked_control_setting() -> None:
    assert load_config().control.allow_overrun is False  # the shipped file: a rate that does not hold never arms
    assert parse_config({"control": {"allow_overrun": True}}).control.allow_overrun is True
    with pytest.raises(ConfigError, match=r"control.allow_overrun = 'yes': expected true or false"):
        parse_config({"control": {"allow_overrun": "yes"}})


class _Operator:
    """hil ctl at given cycles of a lockstep run, with the rate check's verdict given at a cycle."""

    def __init__(self, controller: Any, check: RateCheck, verdict_at: int, compute_us: float) -> None:
        self.core = ControlCore(controller)
        self.core.rate_check = check
        self.check, self.verdict_at, self.compute_us = check, verdict_at, compute_us
        self.answers: dict[int, Any] = {}
        self.states: list[str] = []
        self.enabled: list[bool] = []

    def __call__(self, k: int, t: float, out: Any, rig: Any) -> None:
        self.states.append(out.state.value)
        self.enabled.append(out.records["/command"]["enabled"])
        if k == self.verdict_at:
            self.check.bare = _bare(0)
            self.check.finish([self.compute_us] * MIN_CYCLES, 0)
        commands = [(Command(name, "tester"), k) for name in (["arm"] if k in (10, 30) else ["status"])]
        for token, outcome in self.core.boundary(t, commands):
            self.answers.setdefault(token, []).append(outcome)


def _operate(compute_us: float, allow_overrun: bool = False) -> _Operator:
    config = load_config()
    config = replace(config, control=replace(config.control, rate_hz=200.0, energy_comparison=False, trim="none"),
                     trajectory=replace(config.trajectory, loop=False))  # fmt: skip
    controller = build_controller(config)
    op = _Operator(controller, RateCheck(200.0, allow_overrun, arm_requested=False), 20, compute_us)
    run_lockstep(config, 0.25, firmware=FirmwareConfig(command_timeout=0.025), arm=False, controller=controller,
                 on_cycle=op)  # fmt: skip
    return op


@compute
def test_an_arm_waits_for_the_check_and_a_rate_that_does_not_hold_refuses_it() -> None:
    held = _operate(compute_us=1000.0)  # 1 ms of a 5 ms period
    (early,) = held.answers[10]
    assert not early.ok and "measuring this machine's control cycle" in early.reason
    assert early.status["rate"]["measuring"] is True and early.status["state"] == "inactive"
    (late,) = held.answers[30]
    assert late.ok and held.states[31] == "active" and held.enabled[31]
    assert late.status["rate"]["holds"] is True and late.status["rate"]["compute_p99_us"] == 1000.0

    refused = _operate(compute_us=6000.0)  # 6 ms of a 5 ms period
    (answer,) = refused.answers[30]
    assert not answer.ok and "does not hold on this machine" in answer.reason and "50 Hz would" in answer.reason
    assert answer.status["rate"]["holds"] is False and answer.status["rate"]["would_hold_hz"] == 50.0
    assert set(refused.states) <= {"starting", "inactive"} and not any(refused.enabled)  # nothing ever moved

    allowed = _operate(compute_us=6000.0, allow_overrun=True)  # said, and armed all the same (also while measuring)
    assert allowed.answers[10][0].ok and allowed.states[11] == "active" and allowed.enabled[11]
    assert allowed.answers[30][0].status["rate"]["holds"] is False  # and status says so


def test_hil_run_measures_its_cycle_and_says_whether_the_rate_holds(tmp_path: Path) -> None:
    """The real service, its first second, on a virtual bus with no rig (the cycle waits in starting, valves at
    null): the verdict is in the summary and in one line of the log, whichever it is on this host."""
    config = tmp_path / "service.toml"
    config.write_text(f'[bus]\ninterface = "virtual"\nchannel = "rate-{uuid.uuid4().hex[:8]}"\n'
                      '[control]\nrate_hz = 200\narm = true\n[logging]\nenabled = false\n'
                      '[telemetry]\nenabled = false\n')  # fmt: skip
    summary = tmp_path / "summary.json"
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--config", str(config), "--seconds", "1.5",
                           "--summary-json", str(summary)], capture_output=True, text=True, timeout=180)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    check = json.loads(summary.read_text())["rate_check"]
    assert check["measuring"] is False and check["cycles"] >= MIN_CYCLES and check["rate_hz"] == 200.0
    assert 0.0 < check["compute_p99_us"] < 1e6 and check["allow_overrun"] is False
    said = [line for line in proc.stderr.splitlines() if "control.rate_hz = 200" in line]
    assert len(said) == 1, proc.stderr[-2000:]
    assert ("holds on this machine" in said[0]) is check["holds"]
    if not check["holds"]:
        assert "ERROR" in said[0] and "not arming" in said[0] and check["would_hold_hz"] in (100.0, 50.0, 20.0, 10.0,
                                                                                              5.0, None)
