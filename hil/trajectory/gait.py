"""A cyclic swing gait for the single leg: the foot lifts, swings forward along an arc and returns along the ground.

Every piece is a rest-to-rest quintic, so the gait is C² (hence C¹) and periodic, and is evaluated exactly:
- swing (fraction 1 − duty of the period): x from the rear to the front end with quintic timing; y rises to
  ``step_height`` over the first half of the swing and comes back down over the second half (two quintics), so the
  foot path is an arc;
- stance (fraction ``duty``): the foot slides back along the ground line y = ``ground_y`` with quintic timing.
The foot is at rest at lift-off and touch-down (a single leg on a test bench, not a running robot).
"""

from __future__ import annotations

import numpy as np

from hil.leg.params import LEG, Leg
from hil.trajectory.foot import FootTrajectory, TrajectoryError
from hil.trajectory.quintic import quintic_scaling, segment_times
from hil.trajectory.reference import band_reference


def swing_gait(
    step_length: float = 0.2,
    step_height: float = 0.05,
    ground_y: float = -0.75,
    period: float = 4.0,
    cycles: int = 1,
    x_center: float = 0.15,
    duty: float = 0.5,
    dt: float = 1e-3,
    check: bool = True,
    leg: Leg = LEG,
) -> FootTrajectory:
    """``cycles`` periods of the gait (m, s). With ``check`` it is verified that a reference redundancy resolution
    keeps every HDU within its stroke, speed and acceleration limits, else TrajectoryError says what failed."""
    if not (step_length > 0 and step_height >= 0 and period > 0 and cycles >= 1 and 0 < duty < 1 and dt > 0):
        raise TrajectoryError(
            "swing gait: need step_length > 0, step_height ≥ 0, period > 0, cycles ≥ 1, 0 < duty < 1, dt > 0"
        )
    swing, stance = (1.0 - duty) * period, duty * period
    pieces = [swing / 2, swing / 2, stance] * cycles
    t, owner = segment_times(pieces, dt)
    starts = np.concatenate(([0.0], np.cumsum(pieces)[:-1]))
    phase = owner % 3
    durations = np.asarray(pieces)[owner]
    tau = np.clip((t - starts[owner]) / durations, 0.0, 1.0)
    s, ds, dds = quintic_scaling(tau)
    rear, front = x_center - step_length / 2, x_center + step_length / 2
    # x: swing spans both swing halves as one quintic in the swing's own time
    in_swing = phase < 2
    tau_x = np.where(in_swing, (tau + phase) / 2, tau)
    sx, dsx, ddsx = quintic_scaling(tau_x)
    x_dur = np.where(in_swing, swing, stance)
    x_from, x_to = np.where(in_swing, rear, front), np.where(in_swing, front, rear)
    x = x_from + sx * (x_to - x_from)
    vx = dsx / x_dur * (x_to - x_from)
    ax = ddsx / x_dur**2 * (x_to - x_from)
    # y: up in the first swing half, down in the second, flat in stance
    lift = np.select([phase == 0, phase == 1], [1.0, -1.0], 0.0) * step_height
    y = ground_y + np.select([phase == 0, phase == 1], [s * step_height, step_height * (1 - s)], 0.0)
    vy = lift * ds / durations
    ay = lift * dds / durations**2
    foot = FootTrajectory(
        name=f"gait-L{step_length:g}-H{step_height:g}-T{period:g}",
        source="gait",
        t=t,
        X=np.stack([x, y], axis=1),
        X_dot=np.stack([vx, vy], axis=1),
        X_ddot=np.stack([ax, ay], axis=1),
        cyclic=True,
    )
    if check:
        _check_limits(foot, leg)
    return foot


def _check_limits(foot: FootTrajectory, leg: Leg) -> None:
    ref = band_reference(foot, leg=leg)
    if not ref.feasible:
        raise TrajectoryError(f"swing gait {foot.name}: {ref.reason}; move x_center/ground_y into the workspace")
    v, a = ref.peak_hdu_rates()
    if np.any(v > leg.limits.v_max) or np.any(a > leg.limits.a_max):
        raise TrajectoryError(
            f"swing gait {foot.name}: peak HDU speed {v.max():.3f} m/s / acceleration {a.max():.3f} m/s² exceed "
            f"the limits {leg.limits.v_max} m/s / {leg.limits.a_max} m/s²; use a longer period"
        )
