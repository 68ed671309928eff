"""Solver selection in one place: exact for small problems, scalable beyond, both under the budget.

The exact MILP has one binary per arc of every car's time-node-energy graph; measured while planning
(DESIGN.md section 7) it stalls past about 1M columns after pruning; with the exact bound-based
pruning of bounds.py, 10 cars on the Irish network or Sioux Falls (Hp = 48, about 7M arcs before
pruning) solve in about 1 s, 100 cars do not finish in 60 s.
`choose_solver` estimates the arc count before pruning and picks exact only when it is
well inside that range and the budget leaves room; `solve_auto` falls back to scalable when exact
returns no plan in time. The schedule's notes say which solver ran and why.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

from solver_core.discretise import Discretisation
from solver_core.problem import Problem
from solver_core.schedule import Schedule

if TYPE_CHECKING:
    from solver_core.solvers.scalable import WarmStart

#: Largest estimated arc count (all cars) for which exact is chosen.
EXACT_MAX_ARCS = 10_000_000
#: Largest car count for which exact is chosen.
EXACT_MAX_CARS = 10
#: Budget below which exact is not tried (its model build alone takes a moment).
EXACT_MIN_BUDGET_S = 2.0


def estimated_arcs(problem: Problem) -> int:
    """Estimate of the exact model's arcs before pruning: per car and step, drive + wait per level and
    one charge arc per (node, level, levels gained)."""
    disc = Discretisation(problem)
    total = 0
    n_nodes, n_edges = len(problem.network.nodes), len(problem.network.edges)
    for s in disc.cars:
        t = s.tables
        levels = t.lmax + 1 - t.lmin
        charge_arcs = int(t.gain[:, t.lmin:].sum())  # one arc per (node, level, d <= gain)
        total += problem.horizon * (levels * (n_edges + n_nodes) + charge_arcs)
    return total


def choose_solver(problem: Problem, time_budget: float) -> tuple[str, str]:
    """(solver name, reason)."""
    n_cars = len(problem.cars)
    if n_cars == 0:
        return "exact", "no cars: trivial"
    arcs = estimated_arcs(problem)
    if time_budget < EXACT_MIN_BUDGET_S:
        return "scalable", f"budget {time_budget:.1f} s < {EXACT_MIN_BUDGET_S} s leaves no room for the MILP"
    if n_cars > EXACT_MAX_CARS:
        return "scalable", f"{n_cars} cars > {EXACT_MAX_CARS}: the MILP does not scale (DESIGN.md section 7)"
    if arcs > EXACT_MAX_ARCS:
        return "scalable", f"about {arcs:,} arcs > {EXACT_MAX_ARCS:,}: MILP too large for the budget"
    return "exact", f"{n_cars} cars, about {arcs:,} arcs <= {EXACT_MAX_ARCS:,}: exact MILP is fast here"


def solve_auto(problem: Problem, *, time_limit: float = 60.0) -> Schedule:
    """Run the chosen solver under `time_limit`; if exact gives no plan in time, scalable uses the rest."""
    return solve_auto_state(problem, time_limit=time_limit)[0]


def solve_auto_state(problem: Problem, *, time_limit: float = 60.0,
                     warm_start: WarmStart | None = None) -> tuple[Schedule, WarmStart | None]:
    """`solve_auto`, warm-starting scalable from `warm_start` and returning its state for the next
    tick (None when exact ran)."""
    t0 = time.perf_counter()
    name, reason = choose_solver(problem, time_limit)
    if name == "exact":
        from solver_core.solvers.exact import solve_exact

        sched = solve_exact(problem, time_limit=max(1.0, 0.7 * time_limit))
        if sched.status.is_ok or not problem.cars:
            sched.notes.insert(0, f"auto: ran exact ({reason})")
            sched.wall_seconds = time.perf_counter() - t0
            return sched, None
        reason = f"exact returned no plan ({sched.status.message}); fell back to scalable"
    from solver_core.solvers.scalable import solve_scalable_state

    remaining = max(0.5, time_limit - (time.perf_counter() - t0))
    sched, state = solve_scalable_state(problem, time_limit=remaining, warm_start=warm_start)
    sched.notes.insert(0, f"auto: ran scalable ({reason})")
    sched.wall_seconds = time.perf_counter() - t0
    return sched, state
