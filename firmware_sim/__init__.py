"""Simulated rig: HDU firmware and hydraulic plant of the 3-DOF leg, on any python-can bus."""
