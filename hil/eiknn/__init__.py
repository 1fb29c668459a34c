"""EIKNN: the feed-forward network that learned minimum-energy IK, its model file, and its two online modes.

    from hil.eiknn import load_model, EiknnSolver
    net = load_model()                        # the shipped default: the policy network (hil.eiknn.policy)
    solver = EiknnSolver(net, "exact", period=1e-3)
    theta, ok, clamped = solver.step(x_prev, y_prev, x, y, preview)   # preview (m, 2) at net.offsets, or None
    paper = load_paper_model()                # the paper's 4-input network
    theta = EiknnSolver(paper, mode="exact").solve(X_prev, X)          # or "network" (pure-network IK)
"""

from hil.eiknn.modelfile import (
    DEFAULT_MODEL,
    PAPER_MODEL,
    ModelFileError,
    load_model,
    load_paper_model,
    save_model,
)
from hil.eiknn.network import Eiknn, network_inputs
from hil.eiknn.policy import PolicyNet
from hil.eiknn.solver import EiknnSolver

__all__ = ["DEFAULT_MODEL", "PAPER_MODEL", "Eiknn", "EiknnSolver", "ModelFileError", "PolicyNet", "load_model",
           "load_paper_model", "network_inputs", "save_model"]
