"""Where the leg's points lie in the hip frame: joints O, G, H, foot tip I and the HDU pins A–B, C–D, E–F.

docs/model.md §1.1-1.2 define each HDU by its lever triangle (levers a, b about the joint, included angle
φ = κ + σ·θ); the drive map needs only the lengths. Drawing the leg needs the levers' directions too, and Table 1's
angles fix them once each lever is measured from its own link (the proximal lever from the link pointing back to
the previous joint, the distal one from the link ahead):

- hip:   A on the body at β from +x, B on the thigh at θ1 + BOG;
- knee:  C on the thigh at (G→O) + OGC, D on the shank at (G→H) + HGD;
- ankle: E on the shank at (H→G) − GHE, F on the foot link at (H→I) + IHF.

With each lever measured from its own link, the knee's and ankle's signs are the only ones under which |CD| and
|EF| equal the drive map's s_i(θ_i) for every θ; the hip's lengths allow one more reading (B at θ1 − BOG with A at
β − 2·BOG), and the one above is taken because it makes β the body pin's angle from +x [A]. The tests check all
three lengths against `hil.leg.drive.hdu_length`. Vectorised: ``theta`` (..., 3), every point (..., 2).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hil.leg.params import LEG, Leg

Array = NDArray[np.float64]


class LegPoints(NamedTuple):
    """Joints and foot tip (O, G, H, I) and the pins of each HDU, (base pin, rod pin) per HDU (hip, knee, ankle);
    the base pin carries the cylinder barrel, the rod pin the piston rod's eye."""

    joints: Array  # (..., 4, 2): O, G, H, I
    pins: Array  # (..., 3, 2, 2): per HDU, (base, rod), (x, y)


def _towards(angle: Array, length: float) -> Array:
    return length * np.stack([np.cos(angle), np.sin(angle)], axis=-1)


def leg_points(theta: ArrayLike, leg: Leg = LEG) -> LegPoints:
    """The joints, foot tip and HDU pins of the pose ``theta`` in the hip frame, m."""
    g = leg.geometry
    th = np.asarray(theta, dtype=float)
    t1 = th[..., 0]
    t12 = t1 + th[..., 1]
    t123 = t12 + th[..., 2]
    O = np.zeros((*th.shape[:-1], 2))  # noqa: E741 - the paper's name of the hip joint
    G = _towards(t1, g.l1)
    H = G + _towards(t12, g.l2)
    I = H + _towards(t123, g.l3)  # noqa: E741 - the paper's name of the foot tip
    A = O + _towards(np.full_like(t1, g.beta), g.OA)
    B = O + _towards(t1 + g.BOG, g.OB)
    C = G + _towards(t1 + np.pi + g.OGC, g.GC)
    D = G + _towards(t12 + g.HGD, g.GD)
    E = H + _towards(t12 + np.pi - g.GHE, g.HE)
    F = H + _towards(t123 + g.IHF, g.HF)
    pins = np.stack([np.stack([A, B], axis=-2), np.stack([C, D], axis=-2), np.stack([E, F], axis=-2)], axis=-3)
    return LegPoints(np.stack([O, G, H, I], axis=-2), pins)
