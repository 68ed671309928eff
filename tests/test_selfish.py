"""Selfish baseline: feasible plans, FCFS queues, and coordination beats it when stations saturate."""

from __future__ import annotations

from solver_core.check import check_schedule
from solver_core.scenarios import irish
from solver_core.solvers.scalable import solve_scalable
from solver_core.solvers.selfish import solve_selfish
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
