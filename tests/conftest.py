"""The suite on two cores: the tests timed by the wall clock and the tests that only compute run side by side.

pytest-xdist runs two workers (pyproject's addopts: ``-n 2 --dist loadgroup``), and every test is in one of two
groups, each run by one worker in file order:

- ``timed`` (the default): real-time loops, processes that talk over buses and Zenoh, figures of wall time. They run
  one at a time at normal priority, as the whole suite did before.
- ``compute``: the files marked ``pytestmark = pytest.mark.compute`` (lockstep runs, offline tools, codec, model:
  nothing in them depends on when it runs). Their worker runs in its own session (so its own autogroup, where the
  kernel groups by session) under SCHED_BATCH: a share of the CPU like any other session's, and the timed tests'
  threads preempt it whenever they wake. It ran at idle priority (SCHED_IDLE, autogroup nice 19) until a busy
  hour starved it: with six other sessions busy on the 2-core machine (load average 8-9) a lockstep test of 8 s of
  CPU (tests/test_control.py) ran into pytest-timeout's 300 s, and the suite did not finish in 13 minutes. The
  timed tests judge their real-time figures against the host's measured speed (tests/host_speed.py), the
  neighbour included.

Not every untimed file is marked: the timed worker also runs a few (test_evaluate, test_baselines), so that the
two workers finish together.

A test marked ``quiet`` (a comparison of p99 cycle times) runs at the end of the timed group and only once the
compute worker has finished: a neighbour that gives way still shares the caches and the memory bus, and that
comparison is noisy enough alone (its two identical conditions differ by up to 30 % in some runs here, with and
without a neighbour; it skips beyond 25 %). Without xdist (``-n 0`` or ``-p no:xdist``) every test runs in
one process in file order, as before. On the 2-core build machine the suite took 408 s in one process and 268 s
on the two workers (README, "Setup").
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Generator
from dataclasses import dataclass
from pathlib import Path

import pytest

COMPUTE, TIMED = "compute", "timed"
QUIET_WAIT_S = 900.0  # longest wait of a quiet test for the compute worker (it takes ~5 min on 2 cores)
_DONE = "compute-worker-done"


@dataclass
class _Worker:
    """What this process knows of the run (each xdist worker has its own)."""

    has_compute_tests: bool = False  # the run has compute tests (every worker collects the whole run)
    yielded: bool = False  # this worker runs them, in its own session under SCHED_BATCH
    run_dir: Path | None = None  # the folder the run's workers share (None outside xdist)


_this = _Worker()


def _worker(config: pytest.Config) -> bool:
    return hasattr(config, "workerinput")


def _is_compute(item: pytest.Item) -> bool:
    return item.get_closest_marker("compute") is not None


@pytest.hookimpl(tryfirst=True)  # before xdist's own hook reads the groups
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    items.sort(key=lambda item: item.get_closest_marker("quiet") is not None)  # stable: file order otherwise
    if not config.pluginmanager.hasplugin("xdist"):  # -p no:xdist: one process, no groups
        return
    for item in items:
        item.add_marker(pytest.mark.xdist_group(COMPUTE if _is_compute(item) else TIMED))
    _this.has_compute_tests = any(map(_is_compute, items))


def pytest_configure(config: pytest.Config) -> None:
    if _worker(config):  # xdist gives each worker the folder <the run's temporary folder>/popen-gwN
        _this.run_dir = Path(config.getoption("basetemp")).parent


def _yield_the_cpu() -> None:
    """This worker (and every process it starts) gives way to the timed worker's wake-ups, not its share of the CPU:
    at idle priority a busy machine starved it (the module's docstring)."""
    with contextlib.suppress(OSError):
        os.setsid()  # a session of its own: an autogroup of its own (nice 0), where the kernel groups by session
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))


def pytest_runtest_setup(item: pytest.Item) -> None:
    if _worker(item.config) and _is_compute(item) and not _this.yielded:
        _yield_the_cpu()
        _this.yielded = True


@pytest.hookimpl(hookwrapper=True, tryfirst=True)  # outside pytest-timeout's timer: the wait is not the test's time
def pytest_runtest_protocol(item: pytest.Item) -> Generator[None, None, None]:
    # (with one worker, -n 1, the quiet test's own worker ran the compute tests before it: nothing to wait for)
    if item.get_closest_marker("quiet") and _this.run_dir is not None and _this.has_compute_tests and not _this.yielded:
        _wait_for_the_compute_worker(_this.run_dir)
    yield


def _wait_for_the_compute_worker(run_dir: Path) -> None:
    done = run_dir / _DONE
    deadline = time.monotonic() + QUIET_WAIT_S
    while not done.exists() and time.monotonic() < deadline:
        time.sleep(0.5)  # polling a file another process writes; no event to wait on across workers


def pytest_sessionfinish(session: pytest.Session) -> None:
    if _this.yielded and _this.run_dir is not None:
        (_this.run_dir / _DONE).write_text(str(os.getpid()))
