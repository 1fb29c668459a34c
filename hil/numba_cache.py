"""Where every command finds the compiled numba kernels, and for which CPU they are compiled.

One location for every command (``hil run``, ``hil demo``, ``firmware-sim``, the tests, the VM guest): the
``.cache/numba`` folder of the checkout, unless ``NUMBA_CACHE_DIR`` is set. The kernels are compiled for the generic
x86-64 CPU with no extra ISA features, because numba keys its cache by CPU name and features: the QEMU guest of the
VM rig emulates another CPU than the host's, and kernels compiled for the host would be compiled again inside the
guest (minutes under TCG). The loop's kernels are scalar arithmetic on a few floats, where the host's wider vector
units buy nothing measurable.

:func:`configure` runs when :mod:`hil` is imported, before any kernel is defined; an explicit ``NUMBA_CACHE_DIR`` /
``NUMBA_CPU_NAME`` in the environment wins.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

# the checkout's root: hil/ lives directly under it (an editable install, as ops/setup.sh makes)
DEFAULT_CACHE_DIR = Path(__file__).resolve().parent.parent / ".cache" / "numba"
CPU_NAME = "generic"


def configure() -> Path:
    """Point numba at the one cache and the generic CPU; returns the cache folder in use."""
    os.environ.setdefault("NUMBA_CACHE_DIR", str(DEFAULT_CACHE_DIR))
    os.environ.setdefault("NUMBA_CPU_NAME", CPU_NAME)
    numba = sys.modules.get("numba")
    if numba is not None:
        # numba read its configuration when it was imported (by whoever imported it before hil): set it there too.
        # Both are read again at the first compile and at each kernel's definition, so this still takes effect.
        config = numba.config
        if not config.CACHE_DIR:
            config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]
        if config.CPU_NAME is None:
            config.CPU_NAME = os.environ["NUMBA_CPU_NAME"]
            if config.CPU_FEATURES is None and config.CPU_NAME == CPU_NAME:
                config.CPU_FEATURES = ""
    return cache_dir()


def cache_dir() -> Path:
    """The cache folder in use (:func:`configure` ran when :mod:`hil` was imported)."""
    return Path(os.environ.get("NUMBA_CACHE_DIR") or DEFAULT_CACHE_DIR)
