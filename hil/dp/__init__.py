"""Minimum-energy redundancy resolution by dynamic programming (docs/model.md §3).

``lattice`` is the recommended second-order lattice DP (§3.2); ``paper`` is the paper's Algorithm 1 made
consistent (§3.4), kept for reproduction; ``nodes`` builds the node tables both share.
"""
