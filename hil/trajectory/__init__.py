"""Desired foot trajectories (Table-8 lines, random training/held-out paths, a swing gait, user CSV files) and the
joint trajectories that IK methods return for them."""

from hil.trajectory.foot import FootTrajectory, TrajectoryError
from hil.trajectory.joint import JointTrajectory
from hil.trajectory.quintic import quintic_line, quintic_path, quintic_scaling
from hil.trajectory.table8 import TABLE8_LINES, table8_line, table8_lines

__all__ = [
    "TABLE8_LINES",
    "FootTrajectory",
    "JointTrajectory",
    "TrajectoryError",
    "quintic_line",
    "quintic_path",
    "quintic_scaling",
    "table8_line",
    "table8_lines",
]
