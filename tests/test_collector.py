"""The cyclic garbage collector paused over a solve (`solver_core.collector`)."""

from __future__ import annotations

import gc

import pytest

from solver_core.collector import collector_paused
from tests.builders import at_node, line_network, problem


def test_the_pause_turns_the_collector_off_and_back_on_and_nested_pauses_leave_it_to_the_outermost() -> None:
    assert gc.isenabled()
    with collector_paused():
        assert not gc.isenabled()
        with collector_paused():
            assert not gc.isenabled()
        assert not gc.isenabled()  # the inner pause found it off: leaves it off
    assert gc.isenabled()
    with pytest.raises(RuntimeError), collector_paused():
        raise RuntimeError("a failing solve")
    assert gc.isenabled()  # on again after an exception too


def test_a_scalable_solve_runs_with_the_collector_paused_and_turns_it_on_again(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The solve's own work sees the collector off (its full collections had scanned the heap for
    0.15-0.19 s inside the budget), and it is on after the solve, which is still valid."""
    from solver_core.check import check_schedule
    from solver_core.solvers import scalable

    seen: list[bool] = []
    real = scalable.split_cars

    def spy(*args, **kw):  # type: ignore[no-untyped-def]
        seen.append(gc.isenabled())
        return real(*args, **kw)

    monkeypatch.setattr(scalable, "split_cars", spy)
    p = problem(line_network((1, 0, 0), length_km=60.0), [at_node(f"c{i}", "n0", "n2", 12.0) for i in range(3)],
                horizon=30)
    s = scalable.solve_scalable(p, time_limit=5, target_gap=1e-6)
    assert seen == [False]
    assert gc.isenabled()
    assert check_schedule(p, s) == []
