"""The exact closure (IK case 1: θ1 given, knee and ankle from the law of cosines) as plain arithmetic, and the limit
box a pose is checked against: the floor that the vectorised kinematics (:mod:`hil.leg.kinematics`) and its compiled
feasibility (:mod:`hil.leg.feasibility`) both stand on, so that neither imports the other's floor.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hil.leg.params import LEG, Leg

Array = NDArray[np.float64]

# Tolerances of the limit check: the stroke ends are exact images of the joint limits (docs/model.md §5.2) to ~0.3 µm
STROKE_TOL = 1e-9  # m
BOX_TOL = 1e-6  # rad


def joint_limits(leg: Leg = LEG) -> tuple[Array, Array]:
    """(θ_min, θ_max) joint boxes, the images of the HDU stroke ends."""
    return np.asarray(leg.limits.theta_min), np.asarray(leg.limits.theta_max)


def ik_hip_kernel(
    x: Array, y: Array, theta1: Array, l1: float, l2: float, l3: float, branch: float
) -> tuple[Array, Array]:
    """(θ2, θ3) of IK case 1 from plain arrays or floats; NaN where unreachable.

    Only numpy arithmetic, so ``numba.njit`` compiles it for the online EIKNN step (one formula, two speeds).
    """
    dx = x - l1 * np.cos(theta1)
    dy = y - l1 * np.sin(theta1)
    th3 = branch * np.arccos((dx * dx + dy * dy - l2 * l2 - l3 * l3) / (2.0 * l2 * l3))
    th2 = np.arctan2(dy, dx) - theta1 - np.arctan2(l3 * np.sin(th3), l2 + l3 * np.cos(th3))
    # wrap to (−π, π]
    th2 = np.pi - np.mod(np.pi - th2, 2.0 * np.pi)
    return th2, th3
