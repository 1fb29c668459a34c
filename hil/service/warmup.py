"""Nothing compiles while the leg moves: every numba kernel is compiled (or loaded from the cache) before a command
reports ready or arms, and a compile that still happens afterwards is counted and logged.

A first compile costs seconds (the plant's RK4 alone about 10 s of CPU on the build machine): in the loop that is a
stale-feedback or following-error fault. :func:`warm_up` runs the service and the simulated rig together for a few
simulated seconds in lockstep (a virtual bus, no clock, no files): the same code paths as a real run, so the same
kernels with the same argument types, whatever a module adds later. With the cache filled (``ops/setup.sh`` runs
``python -m hil.service.warmup``) it takes a fraction of a second; the cache is :mod:`hil.numba_cache`'s.

:class:`~hil.compile_watch.CompileWatch` listens to numba's compile events from then on: ``hil run`` and ``hil demo``
report how many kernels compiled after the warm-up (zero is the expected figure, and a test holds it). The simulated
rig's own warm-up, for the ``firmware-sim`` process, is the rig's: :func:`firmware_sim.warmup.warm_up_rig`.
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace
from typing import Any

from firmware_sim.plant import MAX_STEP, PlantConfig
from hil.compile_watch import CompileWatch, WarmUp
from hil.numba_cache import cache_dir

WARM_RATE_HZ = 25.0  # control rate of the warm-up run: few cycles, the same kernels as at 1 kHz
WARM_SECONDS = 2.0  # simulated: the approach move and its settle, every stage of the cycle
WARM_FEEDBACK_HZ = 100.0  # the rig's frame rate in it: each frame is a Python step of the lockstep rig
# the rig's plant at the coarsest step it allows (100 µs, still RK4-stable): the warm-up needs the service's code
# paths, not the rig's fidelity, and the plant at 20 µs was half of it (15 s of a `hil run` start in the VM guest)
WARM_PLANT = PlantConfig(step=MAX_STEP)


def warm_up(config: Any = None) -> WarmUp:
    """Compile or load every kernel of the control cycle and the simulated rig; ``config`` (a
    :class:`hil.service.config.Config`, default the shipped one) gives the model and EIKNN mode to exercise."""
    from firmware_sim.firmware import FirmwareConfig
    from hil.service.closed_loop import build_controller, run_lockstep
    from hil.service.config import Config

    base = config if config is not None else Config()
    # no energy-comparison job and no DP plan: both run once at load, beside the cycle, not in it; the planned
    # hip angle is followed through the same exact-closure kernels as the network's. No trim search: it takes
    # seconds and calls the start search's kernels only (the search of the start, which runs, compiles them)
    control = replace(base.control, rate_hz=WARM_RATE_HZ, arm=True, trigger="clock", energy_comparison=False,
                      planner="network", trim="none")  # fmt: skip
    estimator = replace(base.estimator, max_age_s=max(base.estimator.max_age_s, 3.5 / WARM_RATE_HZ))
    warm_config = replace(base, control=control, estimator=estimator)
    t0 = time.perf_counter()
    with CompileWatch(warn=False) as watch:
        controller = build_controller(warm_config, warn=False)  # the service's own controller warns
        run_lockstep(warm_config, WARM_SECONDS, firmware=FirmwareConfig(rate=WARM_FEEDBACK_HZ, command_timeout=0.5),
                     controller=controller, plant=WARM_PLANT)  # fmt: skip
        _warm_load(controller)
    return WarmUp(time.perf_counter() - t0, tuple(watch.compiled), str(cache_dir()))


# A path that `hil ctl load` sends, near the rig's rest pose: a few mm in 2 s
WARM_LOAD_CSV = "t,x,y\n0,0.278,-0.758\n1,0.276,-0.757\n2,0.274,-0.756\n"


def _warm_load(controller: Any) -> None:
    """Validate a loaded path as the running service does (hil.service.control.server): the CSV's workspace check
    uses kernels the cycle does not, and compiling them in the guest stalled an armed service for 20 s."""
    from hil.eiknn import EiknnSolver
    from hil.service.control.paths import loaded_source

    c = controller
    solver = EiknnSolver(c.solver.net, c.solver.mode, c.leg, period=c.period)
    loaded_source({"csv": WARM_LOAD_CSV, "name": "warm-up"}, c.config, solver, c.leg)


def main() -> int:
    """``python -m hil.service.warmup``: fill the cache (``ops/setup.sh`` runs it once)."""
    report = warm_up()
    print(f"numba kernels: {len(report.compiled)} compiled, the rest loaded from {report.cache} "
          f"({report.seconds:.1f} s)", file=sys.stderr)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
