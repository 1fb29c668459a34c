"""`hil bench` plumbing: the JSON shape, the markdown, the loop entry from a service summary, the rate search, the
CAN budget. No timing is asserted (benchmarks are not tests)."""

from __future__ import annotations

import contextlib
import copy
import io
import json
import math
import os
import random
import shutil
import subprocess
import threading
import time

import pytest

from hil.bench import closing_note
from hil.bench.anchors import can_budget
from hil.bench.loop import holds, loop_entry, max_rate, median_entry, private_network
from hil.bench.platform import gaps
from hil.bench.report import markdown
from hil.cli import main as cli_main


def _summary(cycles: int, overruns: int, fault: str | None = None) -> dict:
    pct = {"p50": 100.0, "p99": 200.0, "max": 300.0}
    return {"timing": {"cycles": cycles, "overruns": overruns, "latency_us": pct, "compute_us": pct,
                       "jitter_us": pct, "stages_us": {"read": pct, "ik": pct, "publish": pct}},
            "frames": {"received": 3 * cycles}, "rejected": {"unknown_id": cycles},
            "state_before_stop": "active", "fault": fault}  # fmt: skip


def test_loop_entry_from_a_service_summary() -> None:
    e = loop_entry(1000.0, 2.0, _summary(2000, 3))
    assert e["achieved_hz"] == 1000.0 and e["deadline_miss_pct"] == 0.15
    assert set(e["latency_us"]) == {"p50", "p99", "max"} and set(e["compute_us"]) == {"p50", "p99"}
    assert set(e["stages_us"]) == {"receive/decode", "setpoint (network)", "MCAP + telemetry"}
    assert not holds(e)  # 0.15 % misses
    assert holds(loop_entry(1000.0, 2.0, _summary(2000, 1)))
    assert not holds(loop_entry(1000.0, 2.0, _summary(2000, 0, fault="stale_feedback")))
    assert not holds(loop_entry(1000.0, 2.0, _summary(1500, 0)))  # a quarter of the cycles never ran


def test_median_of_repeats_and_rate_search_without_refinement() -> None:
    runs = [loop_entry(500.0, 1.0, _summary(500, k)) for k in (0, 5, 1)]
    m = median_entry(runs)
    assert m["deadline_misses"] == 1 and m["deadline_miss_pct_runs"] == [0.0, 1.0, 0.2] and m["runs"] == 3
    measured = [loop_entry(r, 1.0, _summary(int(r), 0 if r < 2000 else int(r))) for r in (100.0, 1000.0, 2000.0)]
    assert max_rate(measured, 1.0, refinements=0)["max_rate_hz"] == 1000.0
    assert max_rate(measured, 1.0, refinements=0)["first_failing_hz"] == 2000.0


def test_can_budget_is_the_bus_over_the_frames_per_cycle() -> None:
    can = can_budget()
    assert can["frames_per_cycle"] == 4 and "VALVE_CMD" in can["per_cycle_frames"]
    assert math.isclose(can["bus_frames_per_s"], 8696, abs_tol=1)
    assert can["max_rate_hz"] == round((can["bus_frames_per_s"] - can["fixed_frames_per_s"]) / 4)


@pytest.fixture(scope="module")
def quick_bench(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, str]:
    """`hil bench --quick --json --no-loop` once (its component benchmarks take a minute on 2 cores): the JSON it
    printed and the markdown it wrote. The markdown tests below start from a copy of that result."""
    out = tmp_path_factory.mktemp("bench") / "BENCHMARKS.md"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert cli_main(["bench", "--quick", "--json", "--no-loop", "--output", str(out)]) == 0
    return json.loads(printed.getvalue()), out.read_text()


def test_quick_without_loop_gives_the_json_and_the_markdown(quick_bench: tuple[dict, str]) -> None:
    result, text = quick_bench
    assert result["loop"] == [] and "max_rate_hz" in result and "not_measured" in result["loop_status"]
    for part in ("codec", "estimator", "servo", "mcap", "zenoh", "plant", "dp", "inference"):
        assert part in result["components"]
    assert "hil bench --quick" in text and "ros2_control" in text and "8,696" in text and "Not measured" in text
    assert result["components"]["dp"]["planner_gait_cyclic_s_per_s"] > 0.0 and "DP planner" in text


def test_markdown_and_note_with_a_loop_that_misses_the_aim(quick_bench: tuple[dict, str]) -> None:
    result = copy.deepcopy(quick_bench[0])
    result["loop"] = [median_entry([loop_entry(1000.0, 1.0, _summary(1000, 5))])]
    result["loop_status"] = {}
    note = closing_note(result)
    assert "not reached" in note and "receive/decode 100" in note and "setpoint (network) 100" in note
    assert f"on the cycle's CPU {result['platform'][-1]['cpu']}" in note  # the machine's own gaps, measured
    text = markdown(result, "hil bench --quick", note)
    assert "| 1000 | 1,000.0 | 0.500" in text and "Where a cycle's time goes" in text
    assert "## The machine's own interruptions" in text


def test_the_platform_probe_sees_the_cpu_taken_away() -> None:
    """A neighbour that holds the interpreter in one C call (sorting a long list) takes the CPU from the spinning
    thread as an interrupt or the hypervisor would: the probe must see that gap, and count nothing while it spins
    shorter than its threshold."""
    values = [random.random() for _ in range(2_000_000)]
    started = threading.Event()

    def neighbour() -> None:
        started.set()
        time.sleep(0.05)
        sorted(values)  # one C call, about 0.5 s here, that never lets the interpreter go

    t = threading.Thread(target=neighbour)
    t.start()
    started.wait()
    allowed = os.sched_getaffinity(0)
    entry = gaps(max(allowed), 0.3)
    t.join()
    assert entry["cpu"] == max(allowed) and os.sched_getaffinity(0) == allowed  # the affinity is given back
    assert entry["gaps_over_5ms"] >= 1 and entry["max_gap_ms"] > 5.0 and entry["lost_pct"] > 1.0
    assert entry["gaps"] >= entry["gaps_over_1ms"] >= entry["gaps_over_5ms"]


def test_bad_arguments_are_usage_errors(capsys) -> None:
    assert cli_main(["bench", "--seconds", "0", "--no-write"]) == 2
    assert cli_main(["bench", "--rates", "1", "--no-write"]) == 2


@pytest.mark.skipif(shutil.which("ip") is None, reason="iproute2 not installed")
def test_private_network_is_removed_afterwards() -> None:
    try:
        with private_network() as name:
            listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
            assert name in listed
    except Exception as exc:  # no permission here: the bench reports "not measured" in that case
        pytest.skip(f"no network namespace: {exc}")
    assert name not in subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout


def test_the_feedback_trigger_is_reported_beside_the_clock(quick_bench: tuple[dict, str]) -> None:
    result = copy.deepcopy(quick_bench[0])
    result["loop_status"] = {}
    clock = loop_entry(100.0, 1.0, _summary(100, 0))
    summary = _summary(100, 0)
    summary["timing"]["triggered"] = 95
    summary["timing"]["latency_us"] = {"p50": 50.0, "p99": 80.0, "max": 90.0}
    feedback = {**loop_entry(100.0, 1.0, summary), "trigger": "feedback"}
    assert feedback["triggered_pct"] == 95.0 and clock["triggered_pct"] == 0.0
    result["loop"] = [median_entry([clock])]
    result["loop_feedback"] = [median_entry([feedback])]
    text = markdown(result, "hil bench --quick", closing_note(result))
    assert "Cycle started by the feedback frame" in text
    assert "| 100 | clock | 100.0 |" in text
    assert "| 100 | feedback | 100.0 | 0.000 | 50.0 / 80.0 | 100.0 | 95.0 | active | 2.00× |" in text


def test_hil_bench_keeps_the_sections_other_benchmarks_wrote(tmp_path) -> None:
    from hil.bench.report import KEPT, kept_sections

    page = tmp_path / "BENCHMARKS.md"
    assert kept_sections(page) == ""  # no file yet
    page.write_text(f"# Benchmarks\n\nold figures\n\n{KEPT}\n\n## Streamed targets\n\nfigures\n")
    kept = kept_sections(page)
    assert kept.startswith(f"\n{KEPT}") and "## Streamed targets" in kept and "old figures" not in kept
