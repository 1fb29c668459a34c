"""The cycle thread's claim on the OS: CPU affinity and SCHED_FIFO, applied where the machine allows, reported where
it does not.

``control.cpu_affinity`` (a list of CPU numbers) pins the cycle thread; ``control.realtime_priority`` (1..99) runs it
under SCHED_FIFO at that priority, so a logger, a publisher or another process at normal priority cannot preempt it
between its sleeps (the kernel keeps 5 % of each second for everything else: ``kernel.sched_rt_runtime_us``). Both
act on the calling thread only, so :class:`~hil.service.runner.Service` applies them from the cycle thread after the
logger and publisher threads have started (threads inherit both). Without the privilege (not root, no
``LimitRTPRIO=`` / ``CPUSchedulingPolicy=fifo`` in the unit) or with a CPU the process may not use, nothing fails:
:func:`claim` says what it could not do and why, and the loop runs as before.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass, field


@dataclass(frozen=True)
class RealtimeSettings:
    cpu_affinity: tuple[int, ...] = ()  # CPUs of the cycle thread; empty: leave as it is
    priority: int = 0  # SCHED_FIFO priority 1..99; 0: normal scheduling


@dataclass
class RealtimeClaim:
    """What the cycle thread got: its CPUs, its policy, and what was refused."""

    cpus: list[int]
    policy: str  # "fifo" or "other"
    priority: int
    refused: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, object]:
        return {"cpus": self.cpus, "policy": self.policy, "priority": self.priority, "refused": self.refused}


def claim(settings: RealtimeSettings) -> RealtimeClaim:
    """Apply the settings to the calling thread; never raises for a refusal (it is in ``refused``)."""
    refused: list[str] = []
    if settings.cpu_affinity:
        allowed = os.sched_getaffinity(0)
        wanted = set(settings.cpu_affinity)
        if not wanted <= allowed:
            refused.append(f"cpu_affinity {sorted(wanted)}: CPU(s) {sorted(wanted - allowed)} not available to this "
                           f"process (it may use {sorted(allowed)})")  # fmt: skip
            wanted &= allowed
        if wanted:
            try:
                os.sched_setaffinity(0, wanted)
            except OSError as exc:
                refused.append(f"cpu_affinity {sorted(wanted)}: {exc.strerror}")
    if settings.priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(settings.priority))
        except PermissionError:
            refused.append(f"realtime_priority {settings.priority}: SCHED_FIFO not permitted (run as root, or give "
                           "the systemd unit CPUSchedulingPolicy=fifo or LimitRTPRIO=)")  # fmt: skip
        except OSError as exc:
            refused.append(f"realtime_priority {settings.priority}: {exc.strerror}")
    policy = os.sched_getscheduler(0)
    return RealtimeClaim(cpus=sorted(os.sched_getaffinity(0)), policy="fifo" if policy == os.SCHED_FIFO else "other",
                         priority=os.sched_getparam(0).sched_priority, refused=refused)  # fmt: skip


def release() -> None:
    """Back to normal scheduling for the calling thread (the shutdown after the loop needs no priority)."""
    with contextlib.suppress(OSError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
