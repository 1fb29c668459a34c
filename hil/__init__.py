"""eiknn-hil: energy-efficient inverse kinematics (EIKNN) controller for a 3-DOF hydraulic leg."""

__version__ = "0.1.0"
