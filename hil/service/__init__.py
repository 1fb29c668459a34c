"""The online controller service: the control cycle and its side channels (MCAP log, Zenoh telemetry, tools)."""
