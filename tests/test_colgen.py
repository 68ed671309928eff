"""Column generation: its columns and master. Its converged bound (below the exact optimum, equal to
its master LP, above the price iterations' bound at the same prices) is tested with the stronger
price iterations', the other method for the same relaxation, in `tests/test_strong.py`."""

from __future__ import annotations

import time

import numpy as np
import pytest

from solver_core.lagrange.colgen import Master, columns_of, refine_bound
from solver_core.lagrange.core import Engine
from solver_core.lagrange.improve import evaluate
from solver_core.problem import Car, CarState, Position
from solver_core.solvers.registry import solve
from tests.builders import at_node, line_network, problem
from tests.relaxation_cases import congested_sioux_falls, selfish_engine, tight_line


def _price_bound(eng: Engine) -> float:
    """The price iterations' bound (waiting by a shared price per group) at the engine's prices."""
    eng.backward()
    return eng.lower_bound(eng.car_values(), eng.sub_values()[0])


def test_columns_match_each_cars_own_evaluation() -> None:
    """The vectorised columns (edge cells with counts, station cells, true cost with waiting) equal
    what pricing each car alone gives, also for cars part-way along an edge and cars that waited."""
    net = line_network((1, 0, 1, 0), length_km=60.0)
    cars = [at_node(f"c{i}", "n0", "n3", 12.0, waited_steps=i) for i in range(3)]
    cars += [Car("e1", "n3", CarState(Position.ON_EDGE, 30.0, edge=("n0", "n1"), progress_km=20.0)),
             Car("e2", "n2", CarState(Position.ON_EDGE, 20.0, edge=("n1", "n2"), progress_km=5.0), waited_steps=4)]
    eng, rows = selfish_engine(problem(net, cars, horizon=30))
    assert eng.n_cars == 5 and (eng.entry_edge >= 0).sum() == 2
    cols = columns_of(eng, rows, np.arange(eng.n_cars))
    assert [c.car for c in cols] == list(range(eng.n_cars))
    for col in cols:
        mine = evaluate(eng, rows[rows[:, 0] == col.car], np.array([col.car]))
        v = mine.v.ravel()
        assert np.array_equal(col.edge_cells, np.flatnonzero(v > 0))
        assert np.array_equal(col.edge_counts, v[col.edge_cells])
        assert np.array_equal(col.station_cells, np.flatnonzero(mine.U.ravel() > 0))
        w0, W = int(eng.w0[col.car]), int(mine.W[col.car])
        assert col.cost == pytest.approx(float(mine.sep[col.car]) + eng.w_wait * ((w0 + W) ** 2 - w0**2))
    # all columns together give the plan's aggregate cost (congestion and stations from their cells)
    v = np.zeros(eng.E * eng.H)
    u = np.zeros(eng.st_all.size * eng.H)
    for col in cols:
        v[col.edge_cells] += col.edge_counts
        u[col.station_cells] += 1
    total = sum(c.cost for c in cols) + eng.w_cong * float((v**2).sum())
    total += eng.C * float(np.abs(u.reshape(-1, eng.H) - eng.rho * eng.S_all[:, None]).sum())
    assert total == pytest.approx(evaluate(eng, rows, np.arange(eng.n_cars)).cost)


def test_a_car_on_an_edge_past_the_horizon_has_a_column_without_decisions() -> None:
    # 300 km at 100 km/h: the car is still on its first edge at the end of a one-hour horizon
    net = line_network((0, 0), length_km=300.0)
    cars = [Car("far", "n1", CarState(Position.ON_EDGE, 75.0, edge=("n0", "n1"), progress_km=10.0))]
    eng, rows = selfish_engine(problem(net, cars, horizon=12))
    assert eng.n_cars == 1 and rows.shape[0] == 0
    (col,) = columns_of(eng, rows, np.arange(1))
    assert col.rows.shape[0] == 0 and col.station_cells.size == 0
    assert np.array_equal(col.edge_cells, np.arange(eng.H))  # on edge 0 at every step
    alone = evaluate(eng, rows, np.arange(1))
    assert col.cost == pytest.approx(float(alone.sep[0]))  # the column's own cost: no congestion in it
    m = Master(eng)
    m.add([col])
    sol = m.solve(10.0)
    assert sol is not None and sol[0] == pytest.approx(evaluate(eng, rows, np.arange(1)).cost)


def test_master_prices_each_plan_at_its_true_cost() -> None:
    # the master holding only the selfish plan: its LP value is that plan's aggregate cost
    eng, rows = selfish_engine(tight_line())
    m = Master(eng)
    assert m.add(columns_of(eng, rows, np.arange(eng.n_cars))) == eng.n_cars
    assert m.add(columns_of(eng, rows, np.arange(eng.n_cars))) == 0  # the same plans again are not new columns
    sol = m.solve(30.0)
    assert sol is not None
    assert sol[0] == pytest.approx(evaluate(eng, rows, np.arange(eng.n_cars)).cost, rel=1e-9)


def test_exact_solves_in_a_forked_child_after_highs_ran_in_this_process() -> None:
    """A fork copies HiGHS's thread-pool state but not its threads: without a fresh pool in the child,
    the exact solver's child fails every solve once this process has run HiGHS (a master LP)."""
    eng, rows = selfish_engine(tight_line())
    m = Master(eng)
    m.add(columns_of(eng, rows, np.arange(eng.n_cars)))
    assert m.solve(30.0) is not None  # HiGHS has run here
    ex = solve(tight_line(), "exact", time_limit=60)
    assert ex.status.termination.value == "optimal"


def test_best_choice_of_generated_plans_is_within_capacity_and_between_bound_and_start(data_dir) -> None:  # type: ignore[no-untyped-def]
    p = congested_sioux_falls()
    eng, rows = selfish_engine(p)
    start = evaluate(eng, rows, np.arange(eng.n_cars))
    eng.backward()
    cg = refine_bound(eng, [rows], (eng.mu.copy(), eng.lam.copy()), time.perf_counter() + 20, cap=8,
                      integer_seconds=5)
    assert cg.iterations >= 2 and cg.plan is not None  # a MIP only after two iterations
    chosen = evaluate(eng, cg.plan, np.arange(eng.n_cars))
    assert sorted(np.unique(cg.plan[:, 0]).tolist()) == list(range(eng.n_cars))  # one plan per car
    assert (chosen.U - eng.S_all[:, None]).max() <= 0  # capacity
    assert cg.lower <= chosen.cost + 1e-6 <= start.cost + 2e-6  # the start plan is one of the choices
