"""Identification of the rig's leg from the service's logs (`hil identify`, docs/identify.md).

Data flow: MCAP logs → per-cycle signals (signals.py: displacements, chamber pressures, valve commands) → least
squares on the plant's own equations (lsq.py), flow continuity per chamber (flow.py: valve area, supply pressure,
leakage) and the force balance per cylinder (force.py: link masses, friction, damping) → estimates with 95 %
intervals and the identified Leg (leg_fit.py) → a leg file (hil.leg.legfile). cli.py is the thin shell around it;
heldout.py measures it on simulated rigs whose legs differ from nominal. The path that makes a good log is the
excite kind (hil.trajectory.excite).
"""
