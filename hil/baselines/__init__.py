"""The IK methods EIKNN is compared against (docs/model.md §2.5): geometric constraint, damped least squares (open loop
and CLIK), the paper's "gradient projection" (plain gradient-descent IK) and a true null-space gradient projection.
Each is a pure function from a FootTrajectory to a JointTrajectory."""
