"""Offline tools: DP label generation, training and evaluation (thin shells around the pure cores)."""
