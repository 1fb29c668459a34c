"""The excite path: a foot path that makes a log from which the rig's leg can be identified (hil.identify).

What identification needs, and how the path gives it:
- both flow directions of every HDU at several speeds (the valve's rated area, the supply pressure, damping against
  Coulomb friction): the foot tours via points spread over the leg's working area, so every cylinder extends and
  retracts; each straight segment is a rest-to-rest quintic, which sweeps its piston speeds from zero to its peak
  and back, and the segments cycle through :data:`SPEEDS`, fractions of their quickest in-limit timing (the
  random paths' timing, :func:`hil.trajectory.random_paths.via_plan`: 80 % of v_max and a_max for a reference
  resolution), from 64 % of v_max down to a few mm/s, where the Stribeck hump (v_s = 10 mm/s) shows;
- several chamber pressures: the load on each cylinder changes with the posture and the metering drop with the
  flow, so the tour's postures and speeds spread p1 and p2 over most of the supply range;
- gravity-loaded postures (the link masses): the via points differ in height and reach, so the three gravity
  regressors (hip, knee, ankle loads of each link's mass) are not collinear;
- holds (:data:`HOLD`) at every via point: the valve then supplies only the internal leakage, which separates C_ip
  from the flow the motion takes.
Its duration is a parameter: the tour repeats for as many whole segments as fit, and the holds are stretched so
the path ends exactly at ``duration`` (stretching only slows it, so the limits stay kept). Deterministic.
"""

from __future__ import annotations

import numpy as np

from hil.leg.params import LEG, Leg
from hil.trajectory.foot import FootTrajectory, TrajectoryError
from hil.trajectory.quintic import quintic_path
from hil.trajectory.random_paths import via_plan

EXCITE_DURATION = 60.0  # s, the default: about a minute of log identifies every parameter of the leg file
# foot via points (m): the Table-8 area and around it, high and low, near and far, visited in this order so that
# consecutive segments reverse most cylinders
TOUR = ((0.15, -0.70), (0.42, -0.66), (0.00, -0.64), (-0.08, -0.78), (0.30, -0.84), (0.42, -0.72),
        (0.05, -0.82), (0.25, -0.60), (0.15, -0.70))  # fmt: skip
# speed of each segment in turn, as a fraction of its quickest timing within 80 % of the limits
SPEEDS = (0.8, 0.3, 0.12, 0.5, 0.06)
HOLD = 0.5  # s at rest at every via point (at least; stretched to reach the duration)
MIN_SEGMENTS = len(SPEEDS)  # every speed at least once


def excite_path(duration: float = EXCITE_DURATION, dt: float = 1e-3, leg: Leg = LEG) -> FootTrajectory:
    """The excite path lasting exactly ``duration`` s (raises TrajectoryError when that is too short)."""
    if not duration > 0:
        raise TrajectoryError(f"excite path: duration must be positive, got {duration!r}")
    tour = np.asarray(TOUR)
    quickest = via_plan(tour, leg=leg).durations  # per tour segment, s
    points, moves = [tour[0]], []
    k, total = 0, HOLD
    while True:
        seg = k % len(quickest)
        move = quickest[seg] / SPEEDS[k % len(SPEEDS)]
        if total + move + HOLD > duration:
            break
        points.append(tour[seg + 1])
        moves.append(move)
        total += move + HOLD
        k += 1
    if len(moves) < MIN_SEGMENTS:
        shortest = HOLD + sum(quickest[i % len(quickest)] / SPEEDS[i] + HOLD for i in range(MIN_SEGMENTS))
        raise TrajectoryError(f"excite path: duration {duration:g} s is too short; it needs at least "
                              f"{np.ceil(shortest):.0f} s (one segment at each of its {len(SPEEDS)} speeds)")
    hold = HOLD + (duration - total) / (len(moves) + 1)
    # a hold is a zero-length segment: the foot rests there
    via = [points[0]]
    durations = [hold]
    for point, move in zip(points[1:], moves, strict=True):
        via += [point, point]
        durations += [move, hold]
    via.insert(0, points[0])
    durations[-1] = duration - sum(durations[:-1])  # the rounding of the sum lands on the last hold
    return quintic_path(np.asarray(via), durations, dt, name=f"excite-{duration:g}", source="excite")
