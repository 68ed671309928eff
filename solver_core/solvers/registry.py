"""Every solver by name, each `solve(problem, *, time_limit) -> Schedule`; imported lazily."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

from solver_core.problem import Problem
from solver_core.schedule import Schedule

SolveFn = Callable[..., Schedule]

#: name -> (module, function, one-line description)
SOLVERS: dict[str, tuple[str, str, str]] = {
    "exact": ("solver_core.solvers.exact", "solve_exact", "time-node-energy MILP, HiGHS (default)"),
    "exact-scip": ("solver_core.solvers.exact", "solve_exact_scip", "same model as MIQP, SCIP"),
    "mld": ("solver_core.solvers.mld", "solve_mld", "the paper's big-M mixed-logical-dynamical model"),
    "brute": ("solver_core.solvers.brute", "solve_brute", "enumerates every plan (tiny cases only)"),
    "scalable": ("solver_core.solvers.scalable", "solve_scalable", "Lagrangian decomposition, certified gap"),
    "selfish": ("solver_core.solvers.selfish", "solve_selfish", "each car alone fastest, first come first served"),
    "selfish-cheapest": ("solver_core.solvers.selfish", "solve_selfish_cheapest",
                         "each car alone cheapest (its own cost share), first come first served"),
    "auto": ("solver_core.solvers.select", "solve_auto", "exact when small, scalable beyond (solvers/select.py)"),
}


def get_solver(name: str) -> SolveFn:
    """The solve function registered under `name`; KeyError lists the known names."""
    if name not in SOLVERS:
        raise KeyError(f"unknown solver {name!r}; known: {', '.join(SOLVERS)}")
    module, func, _ = SOLVERS[name]
    return getattr(importlib.import_module(module), func)


def solve(problem: Problem, solver: str = "exact", **options: Any) -> Schedule:
    return get_solver(solver)(problem, **options)
