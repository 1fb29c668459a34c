"""Desired foot trajectories (Table-8 lines, random training/held-out paths, a swing gait, user CSV files) and the
joint trajectories that IK methods return for them."""

from hil.trajectory.csvfile import TrajectoryLimitWarning, read_trajectory_csv, write_trajectory_csv
from hil.trajectory.foot import FootTrajectory, TrajectoryError
from hil.trajectory.gait import swing_gait
from hil.trajectory.joint import JointTrajectory
from hil.trajectory.quintic import quintic_line, quintic_path, quintic_scaling
from hil.trajectory.random_paths import HELDOUT_SEEDS, random_piecewise, random_set, random_via_plan
from hil.trajectory.table8 import TABLE8_LINES, table8_line, table8_lines

__all__ = [
    "HELDOUT_SEEDS",
    "TABLE8_LINES",
    "FootTrajectory",
    "JointTrajectory",
    "TrajectoryError",
    "TrajectoryLimitWarning",
    "quintic_line",
    "quintic_path",
    "quintic_scaling",
    "random_piecewise",
    "random_set",
    "random_via_plan",
    "read_trajectory_csv",
    "swing_gait",
    "table8_line",
    "table8_lines",
    "write_trajectory_csv",
]
