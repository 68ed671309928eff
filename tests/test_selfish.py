"""Selfish baseline: feasible plans, FCFS queues, and coordination beats it when stations saturate."""

from __future__ import annotations

import pytest

from solver_core.check import check_schedule
from solver_core.network import Edge, Network, Node, PriceSegment, Station, TouPrices
from solver_core.problem import Problem
from solver_core.scenarios import irish
from solver_core.schedule import Mode
from solver_core.solvers.scalable import solve_scalable
from solver_core.solvers.selfish import solve_selfish, solve_selfish_cheapest
from tests.builders import at_node, line_network, problem


def test_selfish_is_feasible_and_queues() -> None:
    net = line_network((1, 0, 0), length_km=60.0)
    cars = [at_node(f"c{i}", "n0", "n2", 12.0) for i in range(3)]
    p = problem(net, cars, horizon=30)
    s = solve_selfish(p)
    assert check_schedule(p, s) == []
    assert max(max(o.charging) for o in s.stations) <= 1
    assert s.costs.waiting > 0  # the queue really costs
    assert s.objective is not None


def test_coordinated_beats_selfish_when_saturated() -> None:
    # two one-plug stations; all cars need a charge; selfish all go to the cheaper one
    net = line_network((1, 1, 0, 0), length_km=50.0)
    cars = [at_node(f"c{i}", "n0", "n3", 14.0) for i in range(6)]
    p = problem(net, cars, horizon=40)
    self_s = solve_selfish(p)
    coord = solve_scalable(p, time_limit=20, target_gap=1e-3)
    assert check_schedule(p, self_s) == [] and check_schedule(p, coord) == []
    assert coord.objective < self_s.objective


def test_selfish_on_irish(data_dir) -> None:  # type: ignore[no-untyped-def]
    p = irish(150, seed=2)
    s = solve_selfish(p)
    assert check_schedule(p, s) == []
    assert len(s.cars) + len(s.unserved) == 150


def _tou_problem() -> Problem:
    """One car that must charge at n1 (reached at 8:30), where electricity is dear until 9:00."""
    tou = TouPrices((PriceSegment(0.0, 2.0), PriceSegment(9.0, 0.05)))
    nodes = (Node("n0"), Node("n1", Station(1, 50.0, tou)), Node("n2"))
    edges = (Edge("n0", "n1", 50.0, 100.0), Edge("n1", "n2", 50.0, 100.0))
    net = Network(nodes, edges, "tou-line")
    return problem(net, [at_node("c0", "n0", "n2", 20.0)], horizon=40, start_hour=8.0)


def test_fastest_charges_at_once_cheapest_waits_for_the_cheap_hour() -> None:
    p = _tou_problem()
    fast = solve_selfish(p)
    cheap = solve_selfish_cheapest(p)
    assert check_schedule(p, fast) == [] and check_schedule(p, cheap) == []
    f, c = fast.cars[0], cheap.cars[0]
    modes = [s.mode for s in f.timeline]
    # fastest: 6 steps to n1 (50 km at 100 km/h, 5-min steps), charge, 6 steps on: no step lost
    assert Mode.WAITING not in modes and f.arrived
    assert f.arrival_step == 6 + modes.count(Mode.CHARGING) + 6
    # cheapest: waits the 6 steps to 9:00 (0.1 * 6^2 = 3.6 $) to save 1.95 $/kWh on 8 kWh
    assert [s.mode for s in c.timeline].count(Mode.WAITING) == 6
    assert [s.k for s in c.timeline if s.mode is Mode.CHARGING] == [12, 13]
    assert cheap.costs.waiting == pytest.approx(3.6)
    assert cheap.costs.electricity < fast.costs.electricity
    assert cheap.objective < fast.objective
    assert c.arrival_step == f.arrival_step + 6
    assert fast.solver == "selfish" and cheap.solver == "selfish-cheapest"
