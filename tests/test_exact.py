"""The exact solver on hand-checkable instances, cross-checked against SCIP's MIQP and itself
without pruning; every schedule also goes through the independent plan checker."""

from __future__ import annotations

import dataclasses
import math

import pytest

from solver_core.network import Edge, Network, Node, Station
from solver_core.problem import Car, CarState, Position, Problem
from solver_core.schedule import Mode, Schedule, TerminationCondition
from solver_core.solvers.registry import solve
from tests.builders import at_node, line_network, problem


def checked(p: Problem, solver: str = "exact", **kw: object) -> Schedule:
    """Solve and assert the plan checker finds nothing."""
    s = solve(p, solver, **kw)
    from solver_core.check import check_schedule

    violations = check_schedule(p, s)
    assert not violations, violations
    return s


def test_single_car_no_charging_is_hand_checkable() -> None:
    p = problem(line_network((0, 0), 50.0), [at_node("c", "n0", "n1", 31.0)], horizon=12)
    s = checked(p)
    plan = s.cars[0]
    assert s.status.termination is TerminationCondition.OPTIMAL
    assert plan.arrived and plan.arrival_step == 6
    assert plan.arrival_energy_kwh == 20.0  # level 15 - 5
    assert [st.mode for st in plan.timeline] == [Mode.DRIVING] * 6 + [Mode.ARRIVED] * 6
    assert math.isclose(s.objective, 6 * 20 / 12 + 6 * 0.05, rel_tol=1e-9)


def test_charging_stop_is_hand_checkable() -> None:
    # 100 km at 100 km/h: 12 steps, 18 kWh = 9 levels; start level 8, arrive >= 4 -> +5 levels.
    p = problem(line_network((1, 0), 100.0), [at_node("c", "n0", "n1", 16.0)], horizon=20)
    s = checked(p)
    plan = s.cars[0]
    assert [sl.energy_kwh for sl in plan.charging_slots] == [10.0]
    assert plan.charging_slots[0].end_step - plan.charging_slots[0].start_step == 3
    assert plan.arrival_step == 15 and plan.arrival_energy_kwh == 8.0

    def wear(kwh: float) -> float:
        pw = kwh * 12
        return (2e-4 * pw**2 + 2e-3 * pw + 0.05) / 12

    expected = 3 * 20 / 12 + 10 * 0.22 + 2 * wear(4.0) + wear(2.0) + 20 + 12 * 0.05 + 0.1 * 0.5 * 20
    assert math.isclose(s.objective, expected, rel_tol=1e-9)
    assert math.isclose(s.costs.total, expected, rel_tol=1e-9)


def test_station_capacity_binds_and_one_car_waits() -> None:
    cars = [at_node("a", "n0", "n1", 16.0), at_node("b", "n0", "n1", 16.0)]
    p = problem(line_network((1, 0), 100.0), cars, horizon=24)
    s = checked(p)
    occupancy = s.stations[0].charging
    assert max(occupancy) == 1
    waits = sorted(sum(st.mode is Mode.WAITING for st in c.timeline) for c in s.cars)
    assert waits == [0, 3]
    assert math.isclose(sum(c.cost.waiting for c in s.cars), 0.1 * 9)


def test_unreachable_car_is_reported_and_others_planned() -> None:
    # 400 km without a station needs 72 kWh: more than the 67.5 kWh usable from full to reserve.
    net = Network((Node("a"), Node("b"), Node("c", Station(1))),
                  (Edge("a", "b", 400.0), Edge("a", "c", 40.0), Edge("c", "a", 40.0)))
    cars = [at_node("far", "a", "b", 30.0), at_node("near", "a", "c", 30.0)]
    p = problem(net, cars, horizon=12)
    s = checked(p)
    assert [u.car_id for u in s.unserved] == ["far"]
    assert "range" in s.unserved[0].reason or "energy" in s.unserved[0].reason
    assert [c.car_id for c in s.cars] == ["near"] and s.cars[0].arrived


def test_trip_longer_than_horizon_pays_cost_to_go() -> None:
    p = problem(line_network((0, 0, 0), 100.0), [at_node("c", "n0", "n2", 70.0)], horizon=8)
    s = checked(p)
    plan = s.cars[0]
    assert not plan.arrived and plan.final_edge == ("n0", "n1")
    # rest of edge 1 (4 steps) + edge 2 (12 steps), each step value of time + congestion
    assert math.isclose(plan.cost.terminal, 16 * (20 / 12 + 0.05), rel_tol=1e-9)
    longer = checked(dataclasses.replace(p, horizon=30))
    assert math.isclose(longer.objective, s.objective, rel_tol=1e-9)  # the cost-to-go is exact here


def test_mid_edge_and_plugged_in_starts() -> None:
    net = line_network((1, 1, 0), 60.0)
    on_edge = Car("e", "n2", CarState(Position.ON_EDGE, 20.0, edge=("n0", "n1"), progress_km=30.0))
    plugged = Car("p", "n2", CarState(Position.CHARGING, 12.0, node="n1"), origin="n1")
    s = checked(problem(net, [on_edge, plugged], horizon=30))
    e, pl = s.plan_of("e"), s.plan_of("p")
    assert e is not None and pl is not None
    assert e.timeline[0].mode is Mode.DRIVING and e.timeline[0].progress_km == 30.0
    assert e.route[0].node == "n1" and e.route[0].arrival_step == 4  # 30 km: 18 min -> 4 steps
    assert pl.timeline[0].mode is Mode.CHARGING and pl.arrived


def test_earliest_departure_is_pending_and_free() -> None:
    p = problem(line_network((0, 0), 50.0), [at_node("c", "n0", "n1", 31.0, earliest_departure_min=20.0)],
                horizon=14)
    s = checked(p)
    modes = [st.mode for st in s.cars[0].timeline]
    assert modes[:4] == [Mode.PENDING] * 4 and modes[4] is Mode.DRIVING
    assert s.cars[0].cost.waiting == 0.0


def test_waited_steps_raise_the_marginal_cost_of_waiting() -> None:
    cars = [at_node("fresh", "n0", "n1", 16.0), at_node("tired", "n0", "n1", 16.0, waited_steps=10)]
    s = checked(problem(line_network((1, 0), 100.0), cars, horizon=24))
    waits = {c.car_id: sum(st.mode is Mode.WAITING for st in c.timeline) for c in s.cars}
    assert waits == {"fresh": 3, "tired": 0}  # the car that already waited goes first


@pytest.mark.parametrize("horizon", [10, 20, 48, 96])
def test_bundled_example_optimal_and_solvers_agree(example_problem: Problem, horizon: int) -> None:
    p = dataclasses.replace(example_problem, horizon=horizon)
    milp = checked(p)
    assert milp.status.termination is TerminationCondition.OPTIMAL and milp.gap is not None and milp.gap < 1e-6
    miqp = checked(p, "exact-scip")
    assert math.isclose(milp.objective, miqp.objective, rel_tol=1e-6)
    if horizon <= 20:
        unpruned = checked(p, prune=False)
        assert math.isclose(milp.objective, unpruned.objective, rel_tol=1e-6)


def test_cost_breakdown_by_stakeholder_sums_to_total(example_problem: Problem) -> None:
    s = checked(example_problem)
    parts = s.costs.by_stakeholder()
    assert set(parts) == {"drivers", "operators", "utility"}
    assert math.isclose(sum(parts.values()), s.costs.total)
    assert math.isclose(s.costs.total, s.objective, rel_tol=1e-9)


def test_time_limit_returns_a_valid_plan_with_bound_and_gap(example_problem: Problem) -> None:
    from solver_core.scenarios import with_cars

    p = dataclasses.replace(with_cars(example_problem, 20), horizon=20)
    s = checked(p, time_limit=3.0)
    assert s.status.is_ok and len(s.cars) == 20
    assert s.bound is not None and s.objective is not None and s.bound <= s.objective + 1e-6
    assert s.gap is not None and (s.status.termination is TerminationCondition.OPTIMAL) == (s.gap <= 1e-6)
    assert s.wall_seconds < 3.0 + 10.0  # solve limit plus build and the kill grace
