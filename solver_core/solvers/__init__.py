"""Solvers: each is `solve(problem, *, time_limit) -> Schedule` (see registry)."""
