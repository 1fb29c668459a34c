"""`hil view`: the leg in Foxglove, live beside the service or afterwards from its log.

Data flow: telemetry records (a Zenoh subscription, `live`, or an MCAP log, `replay`) → `picture.LegPicture`
(pure: records → Foxglove messages: frame transforms, the scene, the records as they are) → `server.ViewServer`
(the foxglove-sdk WebSocket server on 127.0.0.1:8765). `layout` builds ops/foxglove/eiknn-leg.json; `client` is a
minimal Foxglove WebSocket client for checks and benchmarks. The service does no work for a view.
"""
