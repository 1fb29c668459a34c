"""eiknn-hil: energy-efficient inverse kinematics (EIKNN) controller for a 3-DOF hydraulic leg."""

from hil.numba_cache import configure as _configure_numba_cache

_configure_numba_cache()  # before any module defines a kernel: every command shares one cache (hil.numba_cache)

__version__ = "0.1.0"
