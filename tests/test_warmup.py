"""Nothing compiles while the leg moves: the first `hil demo` after setup, with no numba cache at all, compiles
every kernel before it arms and ends active (it ended in a stale-feedback or following-error fault while the rig's
plant compiled under an armed leg); one cache location for every command."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

from hil import numba_cache


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _demo(tmp_path: Path, env: dict[str, str], *flags: str) -> tuple[int, dict, str]:
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "demo", "--seconds", "3", "--json", *flags,
                           "--log-dir", str(tmp_path / "logs"), "--port", str(free_port())],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env)  # fmt: skip
    assert proc.returncode in (0, 1), proc.stderr[-3000:]  # 1: the run ended in a fault (its JSON says which)
    return proc.returncode, json.loads(proc.stdout), proc.stderr


def test_the_first_demo_with_an_empty_cache_compiles_before_arming_and_ends_active(tmp_path: Path) -> None:
    """As a new user runs it, first with no cache at all: the warm-up is what makes this pass (without it the plant
    compiled in the rig's thread while the service, armed, waited for feedback: `fault: stale_feedback`, 2 runs of
    2). The first run is in lockstep, so that it is judged whatever the host's speed: every kernel compiled before
    arming and none in the loop (a compile there is counted whether the clock is simulated or not), the leg active
    and tracking. Then the same command in real time on the cache it filled: nothing compiles there either (a kernel
    that only the real-time path calls would); its state is the host's speed as much as the code's (a slow hour
    ended it in stale_feedback in CI), so it is reported, not asserted."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "empty-cache")}
    rc, result, stderr = _demo(tmp_path, env, "--lockstep")
    assert rc == 0, stderr[-3000:]
    kernels = result["kernels"]
    assert kernels["cache"] == str(tmp_path / "empty-cache")
    assert kernels["compiled"] >= 10, kernels  # the cache really was empty: the warm-up compiled them all
    assert kernels["compiled_while_running"] == 0, kernels
    assert result["state"] == "active" and result["fault"] is None, result
    assert result["tracked_cycles"] > 0

    rc, live, stderr = _demo(tmp_path, env)
    assert live["kernels"]["compiled_while_running"] == 0, live["kernels"]
    print(f"hil demo in real time after it: {live['state']} (fault {live['fault']}), {live['cycles']} cycles, "
          f"{live['deadline_misses']} deadline misses, achieved {live['achieved_hz']:.1f} Hz")


def test_every_command_finds_the_one_cache_for_the_generic_cpu() -> None:
    """The checkout's .cache/numba unless NUMBA_CACHE_DIR says otherwise, compiled for the generic CPU (the VM
    guest's emulated CPU differs from the host's: one cache serves both only so)."""
    show = "print(numba.config.CACHE_DIR); print(numba.config.CPU_NAME, repr(numba.config.CPU_FEATURES))"
    code = "import hil, numba; " + show
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True,
                         cwd="/").stdout.split("\n")  # fmt: skip
    assert out[0] == str(numba_cache.DEFAULT_CACHE_DIR)
    assert out[1] == "generic ''"
    # numba imported first, hil after: the same settings
    code_first = "import numba, hil; " + show
    out = subprocess.run([sys.executable, "-c", code_first], capture_output=True, text=True, env=env, check=True,
                         cwd="/").stdout.split("\n")  # fmt: skip
    assert out[0] == str(numba_cache.DEFAULT_CACHE_DIR) and out[1] == "generic ''"


LOAD_AFTER_WARM_UP = """
import gc
from numba.core.registry import CPUDispatcher
from hil.eiknn import EiknnSolver
from hil.service.closed_loop import build_controller
from hil.service.config import Config
from hil.service.control.paths import loaded_source
from hil.service.warmup import warm_up

warm_up()
def overloads():
    return {id(d): len(d.overloads) for d in gc.get_objects() if isinstance(d, CPUDispatcher)}
before = overloads()
c = build_controller(Config())
solver = EiknnSolver(c.solver.net, c.solver.mode, c.leg, period=c.period)
loaded_source({"csv": "t,x,y\\n0,0.2,-0.7\\n3,0.21,-0.71\\n", "name": "probe"}, c.config, solver, c.leg)
print(sum(n - before.get(k, 0) for k, n in overloads().items()))
"""


def test_the_warm_up_covers_a_path_loaded_at_runtime() -> None:
    """`hil ctl load` validates its path in the running service: in the VM guest its workspace check compiled a
    kernel the cycle does not use, 20 s with the leg armed and holding. In a fresh process (nothing else has run),
    after warm_up() such a load must need no kernel that is not already compiled or loaded."""
    out = subprocess.run([sys.executable, "-c", LOAD_AFTER_WARM_UP], capture_output=True, text=True, check=True,
                         timeout=120).stdout  # fmt: skip
    assert out.strip() == "0", out
