"""DP label jobs on a dask.distributed cluster (``hil policy --scheduler tcp://HOST:PORT``).

Why dask.distributed (not Ray): the jobs are independent pure functions of picklable numpy inputs whose results come
back to one process, which is ``Client.map`` + ``gather`` exactly; it installs from PyPI as plain Python wheels
(no separate runtime, no object store to size), a cluster is ``dask scheduler`` plus ``dask worker ADDRESS`` on
each machine, and ``LocalCluster`` gives the same API on one machine for the test. Results come back in job order,
so the labels do not depend on which worker ran what.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

CONNECT_TIMEOUT_S = 10.0


class ClusterError(RuntimeError):
    """The scheduler cannot be reached or the cluster failed; the message says which address and what to do."""


def map_on_cluster(fn: Callable[[Any], Any], jobs: Sequence[Any], address: str,
                   progress: Callable[[int], None] | None = None,
                   timeout: float = CONNECT_TIMEOUT_S) -> list[Any]:  # fmt: skip
    """``[fn(job) for job in jobs]`` on the cluster whose scheduler listens at ``address``, in job order."""
    try:
        from distributed import Client, as_completed
    except ImportError:  # pragma: no cover - a declared dependency
        raise ClusterError("dask.distributed is not installed: pip install 'dask[distributed]'") from None
    try:
        client = Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise ClusterError(f"--scheduler {address}: no dask scheduler answers there within {timeout:g} s "
                           f"({type(exc).__name__}); start one (`dask scheduler`) or check the address") from None
    try:
        futures = client.map(fn, list(jobs), pure=False)
        if progress is not None:
            for _ in as_completed(futures):
                progress(1)
        return list(client.gather(futures))
    finally:
        client.close()
