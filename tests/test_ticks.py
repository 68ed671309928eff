"""Warm starts from tick to tick: the clock shift read off the problems, and the stateful solver."""

from __future__ import annotations

import dataclasses

from solver_core.check import check_schedule
from solver_core.network import Network
from solver_core.rhc import advance
from solver_core.scenarios import irish
from solver_core.solvers.ticks import TickSolver, steps_between


def test_steps_between_reads_the_clock() -> None:
    p = irish(1, seed=0)  # 5-min steps from 8:00, horizon 48
    at = lambda h: dataclasses.replace(p, start_hour=h)  # noqa: E731
    assert steps_between(p, at(8.0)) == 0
    assert steps_between(p, at(8.0 + 1 / 12)) == 1
    assert steps_between(p, at(12.0 - 1 / 12)) == 47  # one step of the old plan left
    assert steps_between(p, at(12.0)) is None  # at the old horizon: nothing to reuse
    assert steps_between(p, at(8.02)) is None  # off the step grid
    late = dataclasses.replace(p, start_hour=23.95)
    assert steps_between(late, dataclasses.replace(p, start_hour=0.0333333333333)) == 1  # wraps at midnight
    assert steps_between(p, dataclasses.replace(p, step_minutes=10.0)) is None


def test_tick_solver_warm_starts_the_next_tick_and_forgets_on_a_new_network(data_dir) -> None:  # type: ignore[no-untyped-def]
    solve = TickSolver()
    p0 = irish(40, seed=6)
    s0 = solve(p0, 4.0)
    assert check_schedule(p0, s0) == []
    assert s0.notes[0].startswith("auto: ran scalable") and not any("warm start" in n for n in s0.notes)
    p1 = advance(p0, s0, 1)
    s1 = solve(p1, 4.0)
    assert check_schedule(p1, s1) == []
    served = len(s1.cars)
    assert any(f"warm start: {served} of {served} cars replay their previous plan" in n for n in s1.notes)
    # same cars on a changed network (one edge dropped): nothing of the old tick is reused
    net = p1.network
    changed = Network(net.nodes, net.edges[:-1], net.name)
    p2 = dataclasses.replace(advance(p1, s1, 1), network=changed)
    s2 = solve(p2, 4.0)
    assert check_schedule(p2, s2) == []
    assert not any("warm start" in n for n in s2.notes)
