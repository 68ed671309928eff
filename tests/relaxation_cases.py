"""Instances and helpers shared by the tests of the bounds with waiting priced per path (column
generation, `tests/test_colgen.py`; the stronger price iterations, `tests/test_strong.py`)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from solver_core.discretise import Discretisation
from solver_core.lagrange.core import Engine
from solver_core.lagrange.improve import plan_rows
from solver_core.problem import Problem
from solver_core.scenarios import sioux_falls
from solver_core.solvers.common import split_cars
from solver_core.solvers.registry import solve
from solver_core.solvers.selfish import selfish_plan
from tests.builders import at_node, line_network, problem


def selfish_engine(p: Problem) -> tuple[Engine, np.ndarray]:
    """The engine of `p`'s served cars and the selfish plan's decision rows."""
    disc = Discretisation(p)
    setups, _ = split_cars(disc)
    return Engine(disc, setups), plan_rows(selfish_plan(disc, setups)[1])


def tight_line() -> Problem:
    """Three cars that must all charge at the one single-plug station of a line."""
    return problem(line_network((1, 0, 0), length_km=60.0), [at_node(f"c{i}", "n0", "n2", 12.0) for i in range(3)],
                   horizon=30)


def congested_sioux_falls() -> Problem:
    """60 Sioux Falls trips (22 served) on few single-plug stations: queues decide the cost."""
    return sioux_falls(60, seed=1, chargers=1, station_fraction=0.1, departure_window_min=15, energy_min=0.15,
                       energy_max=0.35)


#: Instances whose exact optimum takes seconds.
SMALL_EXACT: list[Callable[[], Problem]] = [tight_line, lambda: sioux_falls(5, seed=3, horizon=24)]


def exact_optimum(p: Problem) -> float:
    """The exact solver's optimal objective of `p` (asserted optimal)."""
    ex = solve(p, "exact", time_limit=120)
    assert ex.status.termination.value == "optimal" and ex.objective is not None
    return ex.objective
