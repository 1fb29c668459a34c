"""The cycle thread's CPU affinity and SCHED_FIFO (hil.service.realtime): applied, refused with the reason, checked."""

from __future__ import annotations

import os
import threading

import pytest

from hil.service.config import ConfigError, parse_config
from hil.service.realtime import RealtimeSettings, claim, release


def in_thread(settings: RealtimeSettings) -> dict[str, object]:
    """Claim from a fresh thread (both act on the calling thread only) and report what that thread got."""
    out: dict[str, object] = {}

    def run() -> None:
        got = claim(settings)
        out.update(got.as_dict(), seen_policy=os.sched_getscheduler(0), seen_cpus=sorted(os.sched_getaffinity(0)))
        release()
        out["after_release"] = os.sched_getscheduler(0)

    t = threading.Thread(target=run)
    t.start()
    t.join()
    return out


def test_affinity_and_fifo_are_applied_to_the_calling_thread_only() -> None:
    cpu = max(os.sched_getaffinity(0))
    got = in_thread(RealtimeSettings(cpu_affinity=(cpu,), priority=10))
    assert got["seen_cpus"] == [cpu] and got["cpus"] == [cpu]
    if got["refused"]:  # not root and no RLIMIT_RTPRIO: refused, and it says how to allow it
        assert "SCHED_FIFO not permitted" in got["refused"][0] and got["policy"] == "other"
    else:
        assert got["policy"] == "fifo" and got["priority"] == 10 and got["seen_policy"] == os.SCHED_FIFO
    assert got["after_release"] == os.SCHED_OTHER
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # this thread untouched


def test_a_cpu_the_process_may_not_use_is_refused_with_the_reason() -> None:
    got = in_thread(RealtimeSettings(cpu_affinity=(4096,)))
    assert got["refused"] and "4096" in got["refused"][0] and "not available" in got["refused"][0]
    assert got["seen_cpus"] == sorted(os.sched_getaffinity(0))


def test_the_fields_are_checked() -> None:
    c = parse_config({"control": {"cpu_affinity": [1, 0, 1], "realtime_priority": 50}})
    assert (c.control.cpu_affinity, c.control.realtime_priority) == ((0, 1), 50)  # sorted, without repeats
    with pytest.raises(ConfigError, match=r"control\.cpu_affinity.*list of CPU numbers"):
        parse_config({"control": {"cpu_affinity": 1}})
    with pytest.raises(ConfigError, match=r"control\.cpu_affinity"):
        parse_config({"control": {"cpu_affinity": [-1]}})
    with pytest.raises(ConfigError, match=r"control\.realtime_priority.*\[0, 99\]"):
        parse_config({"control": {"realtime_priority": 100}})
