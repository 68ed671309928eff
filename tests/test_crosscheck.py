"""Cross-checks of independent solvers on the one semantics of docs/model.md.

(a) exact (HiGHS MILP) == brute force (own enumeration and pricing) on 200 generated tiny
    instances, same unserved cars; exact-scip (MIQP) == exact and exact(prune=False) == exact on
    the same instances;
(b) the paper's big-M MLD model == exact on hand-made cases (bundled example at H = 10 and 12,
    a 3-node case with a contested charger, mid-edge and plugged-in starts) and on 30 generated
    tiny instances;
(c) every schedule produced here passes solver_core.check.check_schedule.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, note, settings

import solver_core
from solver_core.check import check_schedule
from solver_core.costs import CostWeights
from solver_core.loaders.json_format import load_problem_json
from solver_core.network import Edge, Network, Node, Station
from solver_core.problem import Car, CarState, Position, Problem
from solver_core.schedule import Schedule, TerminationCondition
from solver_core.solvers.brute import BruteForceTooLarge, solve_brute
from solver_core.solvers.registry import solve
from solver_core.vehicle import Vehicle
from tests.strategies import tiny_problems

REL = 1e-6
EXAMPLE = Path(solver_core.__file__).parent / "data" / "example.json"
PROPERTY = settings(max_examples=200, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def assert_checked(problem: Problem, schedule: Schedule) -> None:
    """The plan checker finds no violation."""
    found = check_schedule(problem, schedule)
    assert not found, f"{schedule.solver}: " + "; ".join(f"[{v.code}] {v.car_id} k={v.step}: {v.message}"
                                                         for v in found)


def assert_same(a: Schedule, b: Schedule) -> None:
    """Same optimal objective (rel 1e-6) and the same unserved cars."""
    assert {u.car_id for u in a.unserved} == {u.car_id for u in b.unserved}, (a.unserved, b.unserved)
    if a.objective is None or b.objective is None:
        assert a.objective is None and b.objective is None, (a.solver, a.objective, b.solver, b.objective)
        return
    assert b.objective == pytest.approx(a.objective, rel=REL, abs=REL), (a.solver, b.solver)


def optimal(s: Schedule) -> Schedule:
    assert s.status.termination is TerminationCondition.OPTIMAL, (s.solver, s.status)
    return s


# ------------------------------------------------------------------------------ (a) property
@PROPERTY
@given(tiny_problems())
def test_exact_equals_brute_force_and_scip_and_unpruned(problem: Problem) -> None:
    note(repr(problem))
    exact = optimal(solve(problem, "exact"))
    brute = optimal(solve_brute(problem))
    assert_same(exact, brute)
    scip = optimal(solve(problem, "exact-scip"))
    assert_same(exact, scip)
    unpruned = optimal(solve(problem, "exact", prune=False))
    assert_same(exact, unpruned)
    for s in (exact, brute, scip, unpruned):
        assert_checked(problem, s)


# ------------------------------------------------------------------------------ (b) mld
def _example(horizon: int) -> Problem:
    return dataclasses.replace(load_problem_json(EXAMPLE), horizon=horizon)


def _three_nodes() -> Problem:
    """A triangle with one fast charger that two cars want, a slow one, and an unreachable car."""
    nodes = (Node("x", Station(1, 50.0)), Node("y", Station(1, 11.0)), Node("z"))
    edges = (Edge("x", "y", 8.0, 48.0), Edge("y", "z", 14.0, 48.0), Edge("z", "x", 6.0, 48.0),
             Edge("x", "z", 17.0, 48.0))
    veh = Vehicle(capacity_kwh=12.0, consumption_kwh_per_km=0.2, max_power_kw=60.0)
    cars = (
        Car("c1", "z", CarState(Position.AT_NODE, 4.0, node="x"), veh, origin="x"),
        Car("c2", "z", CarState(Position.CHARGING, 3.0, node="x"), veh, origin="x", waited_steps=2),
        Car("c3", "y", CarState(Position.AT_NODE, 9.0, node="z"), veh, origin="z", earliest_departure_min=5.0),
        Car("c4", "x", CarState(Position.AT_NODE, 0.5, node="y"), veh, origin="y"),  # below the reserve
    )
    return Problem(Network(nodes, edges, "triangle"), cars, horizon=7, step_minutes=5.0,
                   weights=CostWeights(station_deviation=0.5, congestion_quadratic=0.3))


def _mid_edge() -> Problem:
    """The bundled network: one car part-way along an edge, one plugged in, one at a node."""
    base = _example(8)
    cars = (
        Car("e1", "4", CarState(Position.ON_EDGE, 20.0, edge=("1", "2"), progress_km=30.0), origin="1"),
        Car("e2", "1", CarState(Position.CHARGING, 14.0, node="3"), origin="3"),
        Car("e3", "3", CarState(Position.AT_NODE, 30.0, node="5"), origin="5", waited_steps=1),
    )
    return dataclasses.replace(base, cars=cars)


HAND_MADE = {
    "example-H10": lambda: _example(10),
    "example-H12": lambda: _example(12),
    "three-nodes": _three_nodes,
    "mid-edge": _mid_edge,
}


@pytest.mark.parametrize("name", list(HAND_MADE))
def test_mld_equals_exact_on_hand_made_cases(name: str) -> None:
    problem = HAND_MADE[name]()
    exact = optimal(solve(problem, "exact"))
    mld = optimal(solve(problem, "mld", time_limit=120.0))
    assert_same(exact, mld)
    assert mld.gap is not None and mld.gap <= 1e-6
    for s in (exact, mld):
        assert_checked(problem, s)


def test_mld_scip_and_brute_on_the_three_node_case() -> None:
    problem = dataclasses.replace(_three_nodes(), horizon=5)
    exact = optimal(solve(problem, "exact"))
    for s in (optimal(solve(problem, "mld", backend="scip")), optimal(solve_brute(problem))):
        assert_same(exact, s)
        assert_checked(problem, s)


@settings(max_examples=30, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(tiny_problems())
def test_mld_equals_exact_on_generated_cases(problem: Problem) -> None:
    note(repr(problem))
    exact = optimal(solve(problem, "exact"))
    mld = optimal(solve(problem, "mld"))
    assert_same(exact, mld)
    assert_checked(problem, mld)


# ------------------------------------------------------------------------------ brute limits
def test_brute_force_refuses_large_instances() -> None:
    with pytest.raises(BruteForceTooLarge, match="max_plans"):
        solve_brute(_example(6), max_plans=1000)

