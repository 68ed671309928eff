"""The independent plan checker: exact-solver plans pass it, hand-broken copies fail with the right code."""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path

import pytest

from solver_core.check import Violation, assert_valid, check_schedule
from solver_core.loaders.json_format import load_problem_json
from solver_core.network import Edge, Network, Node, Station
from solver_core.problem import Car, CarState, Position, Problem
from solver_core.schedule import CarPlan, Mode, Schedule, TimelineStep
from solver_core.solvers.registry import solve
from solver_core.vehicle import Vehicle

EXAMPLE = Path(__file__).resolve().parents[1] / "solver_core" / "data" / "example.json"


# --------------------------------------------------------------------------------- builders
def _line_network(b_chargers: int = 2) -> Network:
    """A <-> B <-> C, 25 km each (3 steps, 3 levels); stations at A (2 plugs) and B; none at C."""
    nodes = (Node("A", Station(2, 50.0)), Node("B", Station(b_chargers, 50.0)), Node("C"))
    edges = tuple(Edge(t, h, 25.0) for t, h in (("A", "B"), ("B", "A"), ("B", "C"), ("C", "B")))
    return Network(nodes, edges, name="line")


def _at(node: str, kwh: float, *, plugged: bool = False) -> CarState:
    return CarState(Position.CHARGING if plugged else Position.AT_NODE, kwh, node=node)


def _problem(cars: list[Car], horizon: int = 16, network: Network | None = None) -> Problem:
    return Problem(network or _line_network(), tuple(cars), horizon=horizon)


def _codes(found: list[Violation]) -> set[str]:
    return {v.code for v in found}


def _solved(problem: Problem) -> Schedule:
    s = solve(problem, "exact", hard_deadline=False)
    assert s.status.is_ok, s.status
    return s


def _edit(schedule: Schedule, car_id: str, steps: dict[int, TimelineStep]) -> Schedule:
    """A deep copy of `schedule` with some timeline steps of one car replaced."""
    out = copy.deepcopy(schedule)
    plan = out.plan_of(car_id)
    assert plan is not None
    for k, st in steps.items():
        plan.timeline[k] = st
    return out


def _plan(schedule: Schedule, car_id: str) -> CarPlan:
    plan = schedule.plan_of(car_id)
    assert plan is not None
    return plan


def _first(plan: CarPlan, mode: Mode) -> int:
    return next(s.k for s in plan.timeline if s.mode is mode)


# ------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def example() -> Problem:
    return load_problem_json(EXAMPLE)


@pytest.fixture(scope="module")
def example48(example: Problem) -> tuple[Problem, Schedule]:
    return example, _solved(example)


@pytest.fixture(scope="module")
def contended() -> tuple[Problem, Schedule]:
    """Three cars at B (1 charger) must each charge once before driving to C: capacity binds, two wait."""
    cars = [Car(f"c{i}", "C", _at("B", 10.0), waited_steps=2) for i in range(3)]
    p = _problem(cars, horizon=12, network=_line_network(b_chargers=1))
    return p, _solved(p)


@pytest.fixture(scope="module")
def pending_at_c() -> tuple[Problem, Schedule]:
    """A car at C (no station) that may leave only at step 2."""
    p = _problem([Car("p", "A", _at("C", 40.0), earliest_departure_min=10.0)], horizon=12)
    return p, _solved(p)


# ------------------------------------------------------------------------- valid schedules
@pytest.mark.parametrize("horizon", [10, 20, 48, 96])
def test_example_horizons_are_valid(example: Problem, horizon: int) -> None:
    p = dataclasses.replace(example, horizon=horizon)
    s = _solved(p)
    assert check_schedule(p, s) == []
    if horizon == 10:  # too short for either trip: both pay a terminal cost
        assert all(not c.arrived and c.cost.terminal > 0 for c in s.cars)


@pytest.mark.parametrize("horizon", [2, 12])
def test_mid_edge_start_is_valid(horizon: int) -> None:
    state = CarState(Position.ON_EDGE, 20.0, edge=("A", "B"), progress_km=5.0)
    p = _problem([Car("e", "C", state)], horizon=horizon)
    s = _solved(p)
    assert check_schedule(p, s) == []
    tl = _plan(s, "e").timeline
    assert tl[0].mode is Mode.DRIVING and tl[0].edge == ("A", "B")
    if horizon == 2:  # still on the edge at H: rest of the edge + V(head)
        assert _plan(s, "e").final_edge == ("A", "B") and _plan(s, "e").cost.terminal > 0


def test_plugged_in_start_is_valid() -> None:
    p = _problem([Car("pl", "C", _at("A", 10.0, plugged=True))])
    s = _solved(p)
    assert check_schedule(p, s) == []
    assert _plan(s, "pl").timeline[0].mode is Mode.CHARGING


def test_earliest_departure_is_valid(pending_at_c: tuple[Problem, Schedule]) -> None:
    p, s = pending_at_c
    assert check_schedule(p, s) == []
    assert [st.mode for st in _plan(s, "p").timeline[:3]][:2] == [Mode.PENDING, Mode.PENDING]


def test_unreachable_car_is_unserved_others_planned() -> None:
    nodes = (*_line_network().nodes, Node("far"))
    edges = (*_line_network().edges, Edge("C", "far", 600.0), Edge("far", "C", 600.0))
    net = Network(nodes, edges)
    p = _problem([Car("ok", "C", _at("A", 30.0)), Car("no", "far", _at("A", 70.0))], network=net)
    s = _solved(p)
    assert [u.car_id for u in s.unserved] == ["no"] and [c.car_id for c in s.cars] == ["ok"]
    assert check_schedule(p, s) == []
    # And the checker notices a plannable car wrongly reported unserved.
    broken = copy.deepcopy(s)
    broken.unserved.append(dataclasses.replace(broken.unserved[0], car_id="ok"))
    assert {"unserved", "duplicate_car"} <= _codes(check_schedule(p, broken))


def test_trip_longer_than_horizon_pays_terminal() -> None:
    p = _problem([Car("t", "C", _at("A", 40.0))], horizon=4)
    s = _solved(p)
    plan = _plan(s, "t")
    assert not plan.arrived and plan.cost.terminal > 0
    assert check_schedule(p, s) == []


def test_waiting_and_binding_capacity_are_valid(contended: tuple[Problem, Schedule]) -> None:
    p, s = contended
    assert check_schedule(p, s) == []
    assert max(s.stations[[o.station for o in s.stations].index("B")].charging) == 1
    assert sum(c.cost.waiting > 0 for c in s.cars) >= 2  # waited_steps=2: W0 > 0 and W > 0
    assert all(c.arrived for c in s.cars)


# ---------------------------------------------------------------------------- broken copies
def test_teleport_is_adjacency(example48: tuple[Problem, Schedule]) -> None:
    p, s = example48
    plan = _plan(s, "car-1")
    k0 = _first(plan, Mode.DRIVING)
    edge = plan.timeline[k0].edge
    assert edge is not None
    bad = next(e for e in p.network.edges if e.tail != edge[0])
    steps = {st.k: dataclasses.replace(st, edge=(bad.tail, bad.head)) for st in plan.timeline if st.edge == edge}
    assert "adjacency" in _codes(check_schedule(p, _edit(s, "car-1", steps)))


def test_short_travel_time(example48: tuple[Problem, Schedule]) -> None:
    p, s = example48
    plan = _plan(s, "car-1")
    k0 = _first(plan, Mode.DRIVING)
    edge = plan.timeline[k0].edge
    last = max(st.k for st in plan.timeline if st.edge == edge)
    nxt = plan.timeline[last + 1]
    assert nxt.node == edge[1]
    found = check_schedule(p, _edit(s, "car-1", {last: dataclasses.replace(nxt, k=last, mode=Mode.WAITING,
                                                                                  charge_kwh=0.0)}))
    assert "travel_time" in _codes(found)


def test_energy_increase_while_waiting(contended: tuple[Problem, Schedule]) -> None:
    p, s = contended
    plan = next(c for c in s.cars if any(st.mode is Mode.WAITING for st in c.timeline))
    k = _first(plan, Mode.WAITING)
    nxt = plan.timeline[k + 1]
    found = check_schedule(p, _edit(s, plan.car_id, {k + 1: dataclasses.replace(nxt, energy_kwh=nxt.energy_kwh + 2)}))
    assert any(v.code == "energy_dynamics" and v.step == k + 1 for v in found)


def test_charge_above_rate(example48: tuple[Problem, Schedule]) -> None:
    p, s = example48
    plan = _plan(s, "car-1")
    k = _first(plan, Mode.CHARGING)
    st = plan.timeline[k]
    found = check_schedule(p, _edit(s, "car-1", {k: dataclasses.replace(st, charge_kwh=st.charge_kwh + 20.0)}))
    assert any(v.code == "charge_rate" and v.step == k for v in found)


def test_charge_without_station(pending_at_c: tuple[Problem, Schedule]) -> None:
    p, s = pending_at_c
    plan = _plan(s, "p")
    k = _first(plan, Mode.DRIVING)  # leaves C at its departure step
    assert plan.timeline[k - 1].node == "C"
    # Charge at C in the step before leaving, i.e. as if it left one step later and charged first.
    st = dataclasses.replace(plan.timeline[k - 1], mode=Mode.CHARGING, charge_kwh=2.0)
    found = check_schedule(p, _edit(s, "p", {k - 1: st}))
    assert any(v.code == "no_station" and v.step == k - 1 for v in found)


def test_capacity_exceeded(contended: tuple[Problem, Schedule]) -> None:
    p, s = contended
    waiter = next(c for c in s.cars if any(st.mode is Mode.WAITING for st in c.timeline))
    k = _first(waiter, Mode.WAITING)
    assert s.stations[[o.station for o in s.stations].index("B")].charging[k] == 1  # another car charges
    st = dataclasses.replace(waiter.timeline[k], mode=Mode.CHARGING, charge_kwh=2.0)
    found = check_schedule(p, _edit(s, waiter.car_id, {k: st}))
    assert any(v.code == "capacity" and v.step == k for v in found)
    assert any(v.code == "station_occupancy" and v.step == k for v in found)


def test_wrong_cost_term(example48: tuple[Problem, Schedule]) -> None:
    p, s = example48
    broken = copy.deepcopy(s)
    _plan(broken, "car-2").cost.electricity += 0.5
    found = check_schedule(p, broken)
    assert [(v.code, v.car_id) for v in found] == [("cost_mismatch", "car-2")]


def test_wrong_objective(example48: tuple[Problem, Schedule]) -> None:
    p, s = example48
    broken = copy.deepcopy(s)
    assert broken.objective is not None
    broken.objective += 1.0
    assert _codes(check_schedule(p, broken)) == {"objective_mismatch"}


def test_missing_car(example48: tuple[Problem, Schedule]) -> None:
    p, s = example48
    broken = copy.deepcopy(s)
    broken.cars = [c for c in broken.cars if c.car_id != "car-2"]
    found = check_schedule(p, broken)
    assert any(v.code == "missing_car" and v.car_id == "car-2" for v in found)


def test_unknown_car_and_timeline_length(example48: tuple[Problem, Schedule]) -> None:
    p, s = example48
    broken = copy.deepcopy(s)
    ghost = copy.deepcopy(broken.cars[0])
    ghost.car_id = "ghost"
    broken.cars.append(ghost)
    broken.cars[0].timeline.pop()
    codes = _codes(check_schedule(p, broken))
    assert {"unknown_car", "timeline_length"} <= codes


def test_energy_below_reserve(example48: tuple[Problem, Schedule]) -> None:
    p, s = example48
    plan = _plan(s, "car-1")
    k = _first(plan, Mode.DRIVING)
    steps = {st.k: dataclasses.replace(st, energy_kwh=st.energy_kwh - 6.0) for st in plan.timeline if st.k >= k}
    found = check_schedule(p, _edit(s, "car-1", steps))
    assert "energy_bounds" in _codes(found)


def test_arrived_not_at_destination(example48: tuple[Problem, Schedule]) -> None:
    p, s = example48
    plan = _plan(s, "car-1")
    k = _first(plan, Mode.ARRIVED)
    steps = {st.k: dataclasses.replace(st, node="3") for st in plan.timeline if st.k >= k}
    found = check_schedule(p, _edit(s, "car-1", steps))
    assert any(v.code == "arrival" and v.step == k for v in found)


def test_initial_state_mismatch(example48: tuple[Problem, Schedule]) -> None:
    p, s = example48
    st0 = _plan(s, "car-2").timeline[0]
    found = check_schedule(p, _edit(s, "car-2", {0: dataclasses.replace(st0, energy_kwh=st0.energy_kwh + 2.0)}))
    assert any(v.code == "initial_state" and v.step == 0 for v in found)
    other = next(n.id for n in p.network.nodes if n.id != st0.node)
    if st0.mode is not Mode.DRIVING:
        found = check_schedule(p, _edit(s, "car-2", {0: dataclasses.replace(st0, node=other)}))
        assert any(v.code == "initial_state" for v in found)


def test_assert_valid_raises_with_codes(example48: tuple[Problem, Schedule]) -> None:
    p, s = example48
    assert_valid(p, s)
    broken = copy.deepcopy(s)
    broken.objective = (broken.objective or 0.0) + 5.0
    with pytest.raises(AssertionError, match="objective_mismatch"):
        assert_valid(p, broken)


def test_small_vehicle_mid_edge_terminal_uses_head_level() -> None:
    """An on-edge car at H: the checker's terminal (rest of edge + V(head, arrival level)) matches the plan."""
    veh = Vehicle(capacity_kwh=40.0)
    state = CarState(Position.ON_EDGE, 30.0, edge=("B", "C"), progress_km=0.0)
    p = _problem([Car("m", "A", state, vehicle=veh)], horizon=2)
    s = _solved(p)
    assert _plan(s, "m").final_remaining_steps == 1
    assert check_schedule(p, s) == []
