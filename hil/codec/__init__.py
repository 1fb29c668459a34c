"""CAN frame codec: the DBC in dbc/eiknn_leg.dbc is the only definition of the frames (work in progress)."""
