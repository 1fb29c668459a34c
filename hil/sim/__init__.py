"""The tools that run the simulated rig and the service together in one process for a user: the demo and the
rig-mismatch campaign."""
