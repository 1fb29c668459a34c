"""Operating the running service: commands over Zenoh (status, arm, disarm, rearm, load, stream) and streamed foot
targets. ``schemas``: the protocol; ``core``: the rules (pure, at a cycle boundary); ``paths``: a loaded path's
validation; ``server``: the Zenoh side (queryables, one worker thread)."""
