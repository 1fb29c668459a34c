"""EIKNN: the feed-forward network that learned minimum-energy IK, its model file, and its two online modes.

    from hil.eiknn import load_model, EiknnSolver
    net = load_model()                        # the shipped default model
    solver = EiknnSolver(net, mode="exact")   # or "network" (the paper's pure-network IK)
    theta = solver.solve(X_prev, X)           # (..., 3) joint angles, rad
"""

from hil.eiknn.modelfile import DEFAULT_MODEL, ModelFileError, load_model, save_model
from hil.eiknn.network import Eiknn, network_inputs
from hil.eiknn.solver import EiknnSolver

__all__ = ["DEFAULT_MODEL", "Eiknn", "EiknnSolver", "ModelFileError", "load_model", "network_inputs", "save_model"]
