"""Lagrangian decomposition over cars: value tensors per (vehicle, destination) group, vectorised
backward dynamic programming across groups, and forward simulation of all cars at once."""
