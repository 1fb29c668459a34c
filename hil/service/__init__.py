"""The online controller service, the shell around the cycle (hil.cycle): bus, pacing, signals, configuration, MCAP
log, Zenoh telemetry, the control interface, the warm-up, and the operator tools (ctl, monitor, report)."""
