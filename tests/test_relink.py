"""Path relinking (`lagrange.relink`): the choice between two plans car by car is the best of all
their combinations within capacity (against enumerating them), never dearer than either plan, and
a valid schedule; the search relinks once with a second plan handed to it."""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest

from solver_core.check import check_schedule
from solver_core.deadline import can_fork
from solver_core.lagrange.assemble import car_paths
from solver_core.lagrange.core import Engine
from solver_core.lagrange.improve import evaluate, plan_rows
from solver_core.lagrange.relink import choose_between, differing_cars, within_capacity
from solver_core.lagrange.strong import strong_prices
from solver_core.lagrange.waited import capacity_walk
from solver_core.plan import assemble_schedule
from solver_core.problem import Problem
from solver_core.schedule import Status, TerminationCondition
from solver_core.solvers import scalable
from solver_core.solvers.common import split_cars
from tests.relaxation_cases import congested_sioux_falls, selfish_engine


def _two_plans(p: Problem) -> tuple[Engine, np.ndarray, np.ndarray]:
    """The engine of `p`, its selfish plan's rows, and the capacity walk along the slices of the
    last of 6 stronger price iterations from the selfish plan's prices (both within capacity)."""
    eng, rows = selfish_engine(p)
    plan = evaluate(eng, rows, np.arange(eng.n_cars))
    scalable.init_prices_from(eng, plan)
    walks: list[np.ndarray] = []
    strong_prices(eng, (eng.mu.copy(), eng.lam.copy()), time.perf_counter() + 60, lambda: plan.cost, cap=6,
                  max_iterations=6, on_slices=lambda stacks: walks.append(capacity_walk(eng, stacks)))
    assert len(walks) == 6
    walk = walks[-1]
    assert within_capacity(eng, evaluate(eng, walk, np.arange(eng.n_cars)))
    return eng, rows, walk


def _schedule_problems(p: Problem, eng: Engine, rows: np.ndarray) -> list[str]:
    """The plan checker's findings on the schedule of decision `rows`."""
    _, unserved = split_cars(eng.disc)
    sched = assemble_schedule(eng.disc, car_paths(eng, evaluate(eng, rows, np.arange(eng.n_cars))), unserved,
                              solver="test", status=Status(TerminationCondition.FEASIBLE, "relinked"),
                              objective=None, bound=None, wall_seconds=0.0, notes=[])
    return check_schedule(p, sched)


def test_differing_cars_are_those_whose_rows_differ() -> None:
    rows = np.array([[0, 0, 1, 2, 3, 4], [1, 0, 1, 2, 3, 4], [1, 1, 3, 0, 5, 2], [2, 4, 3, 0, 1, 1]])
    other = rows.copy()
    assert differing_cars(4, rows, other).tolist() == []
    other[2, 5] = 3  # car 1's end level
    assert differing_cars(4, rows, other).tolist() == [1]
    # rows in another order are the same plan; a car with no rows (3) against one with a row differs
    assert differing_cars(4, rows[::-1], other).tolist() == [1]
    extra = np.concatenate([rows, [[3, 0, 3, 0, 1, 1]]])
    assert differing_cars(4, rows, extra).tolist() == [3]


def test_the_choice_is_the_best_combination_of_the_two_plans() -> None:
    """8 cars whose two plans differ (the others' plans the same in both): enumerating all 256
    combinations (those past a station's chargers out) gives the choice's cost."""
    p = congested_sioux_falls()
    eng, rows, walk = _two_plans(p)
    differ = differing_cars(eng.n_cars, rows, walk)
    assert differ.size >= 8
    cur = evaluate(eng, rows, np.arange(eng.n_cars))
    # the 8 cars whose two plans differ most in cost
    own, other = evaluate(eng, rows, np.arange(eng.n_cars)), evaluate(eng, walk, np.arange(eng.n_cars))
    cars = differ[np.argsort(-np.abs(other.sep[differ] - own.sep[differ]), kind="stable")[:8]]
    partner = np.concatenate([rows[~np.isin(rows[:, 0], cars)], walk[np.isin(walk[:, 0], cars)]])
    assert differing_cars(eng.n_cars, rows, partner).tolist() == sorted(cars.tolist())
    best, infeasible = np.inf, 0
    for pick in itertools.product((rows, partner), repeat=cars.size):
        plan = np.concatenate([rows[~np.isin(rows[:, 0], cars)]]
                              + [src[src[:, 0] == c] for c, src in zip(cars.tolist(), pick, strict=True)])
        priced = evaluate(eng, plan, np.arange(eng.n_cars))
        if not within_capacity(eng, priced):
            infeasible += 1
            continue
        best = min(best, priced.cost)
    found, summary = choose_between(eng, cur, rows, partner, time.perf_counter() + 60)
    assert within_capacity(eng, found)
    assert found.cost == pytest.approx(best, rel=1e-9)
    assert summary.current == pytest.approx(cur.cost) and summary.partner == pytest.approx(
        evaluate(eng, partner, np.arange(eng.n_cars)).cost)
    assert best < min(summary.current, summary.partner) - 1e-6  # a combination beats both (else untested)
    assert summary.chosen == pytest.approx(best, rel=1e-9)
    assert infeasible  # capacity binds among these combinations


def test_relinking_two_whole_plans_is_never_dearer_and_valid() -> None:
    p = congested_sioux_falls()
    eng, rows, walk = _two_plans(p)
    cur = evaluate(eng, rows, np.arange(eng.n_cars))
    other = evaluate(eng, walk, np.arange(eng.n_cars))
    found, summary = choose_between(eng, cur, rows, walk, time.perf_counter() + 60)
    assert found.cost <= min(cur.cost, other.cost) + 1e-9
    assert within_capacity(eng, found)
    assert _schedule_problems(p, eng, plan_rows(found)) == []
    assert "relinking with a second plan" in summary.describe()


def test_the_search_relinks_with_each_second_plan_once() -> None:
    """Handed a second plan, the search takes it, searches from it and chooses between the two; a
    second plan handed later is taken in turn; a take that finds nothing ends the second starts
    (though `second_ready` always says yes here): the outcome says so, is no dearer than its start
    and passes the plan checker."""
    p = congested_sioux_falls()
    eng, rows, walk = _two_plans(p)
    start = evaluate(eng, rows, np.arange(eng.n_cars))
    handed = [walk]
    calls = []

    def second() -> list[np.ndarray]:
        calls.append(len(handed))
        out = handed[:]
        handed.clear()
        if len(calls) == 1:
            handed.append(walk.copy())  # a later second plan, ready at the next look
        return out

    out = scalable.local_search(eng, start, time.perf_counter() + 3.0, lambda plan: False, last=True,
                           second=second, second_ready=lambda: True)
    assert calls == [1, 1, 0]  # each plan taken once, then the empty take ends them
    assert out.relinked is not None
    assert out.relinked.partner < evaluate(eng, walk, np.arange(eng.n_cars)).cost  # the walk was searched
    plan = evaluate(eng, out.rows, np.arange(eng.n_cars))
    assert plan.cost <= start.cost and within_capacity(eng, plan)
    assert _schedule_problems(p, eng, out.rows) == []


def test_plans_too_far_apart_are_not_chosen_between(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """With RELINK_APART at 0 any two plans of different cost are too far apart: no MIP chooses
    between them, the cheaper is searched on, and the outcome says so."""
    monkeypatch.setattr(scalable, "RELINK_APART", 0.0)
    p = congested_sioux_falls()
    eng, rows, walk = _two_plans(p)
    start = evaluate(eng, rows, np.arange(eng.n_cars))
    handed = [walk]

    def second() -> list[np.ndarray]:
        out = handed[:]
        handed.clear()
        return out

    out = scalable.local_search(eng, start, time.perf_counter() + 3.0, lambda plan: False, last=True,
                                second=second, second_ready=lambda: True)
    assert out.relinked is not None and out.relinked.apart and out.relinked.chosen is None
    assert "too far apart" in out.relinked.describe()
    plan = evaluate(eng, out.rows, np.arange(eng.n_cars))
    assert plan.cost <= min(out.relinked.current, out.relinked.partner) + 1e-9 and within_capacity(eng, plan)
    assert _schedule_problems(p, eng, out.rows) == []


def test_a_target_met_while_the_second_plan_is_searched_ends_the_search_without_a_choice() -> None:
    """The stop rule becomes true for the plan searched so far once the second plan is taken (as when
    the bound rises meanwhile): the second search stops at once and no MIP chooses between the two
    (it had run whatever the gap: warm solves at 1000 Irish cars went on to 3.7-4.4 s of 5)."""
    p = congested_sioux_falls()
    eng, rows, walk = _two_plans(p)
    start = evaluate(eng, rows, np.arange(eng.n_cars))
    handed, taken = [walk], []

    def second() -> list[np.ndarray]:
        taken.append(time.perf_counter())
        out = handed[:]
        handed.clear()
        return out

    judged: list[float] = []  # costs judged since the second plan was taken

    def enough(plan) -> bool:  # type: ignore[no-untyped-def]
        """Met for a plan no dearer than the start's from the third judgment after the second plan is
        taken on (the bound risen while the second plan is searched)."""
        if taken:
            judged.append(plan.cost)
        return len(judged) > 2 and plan.cost <= start.cost

    t = time.perf_counter()
    out = scalable.local_search(eng, start, t + 20.0, enough, last=True, second=second, second_ready=lambda: True)
    assert len(taken) == 1 and out.relinked is None  # no choice between the two plans
    assert len(judged) > 2  # the stop rule was met after the second plan was taken, not when it was
    assert time.perf_counter() - t < 10.0  # not the search's 20 s
    plan = evaluate(eng, out.rows, np.arange(eng.n_cars))
    assert plan.cost <= start.cost and enough(plan) and within_capacity(eng, plan)


@pytest.mark.skipif(not can_fork(), reason="relinking runs with the search in a forked child")
def test_a_warm_solve_relinks(data_dir, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """On a warm start the solve hands the search child the capacity walk at the previous prices
    and says what relinking did; the schedule is valid (the late rounded plan, which both would
    relink with, is off here: the cold solve does not relink)."""
    import dataclasses

    from solver_core.rhc import advance
    from solver_core.scenarios import irish

    # the walk comes from the stronger iterations' slices: on a loaded machine 8 of them did not fit
    # the window (about 0.75 s each with both cores busy elsewhere) and nothing was walked
    monkeypatch.setattr(scalable, "STRONG_MIN_ITERATIONS", 1)
    monkeypatch.setattr(scalable, "LATE_SHARES", ())  # the cold solve's own second plan (tests/test_primal.py)

    p0 = irish(300, seed=3)
    s0, ws = scalable.solve_scalable_state(p0, time_limit=4, target_gap=1e-4)
    assert not any("relinking" in n for n in s0.notes)
    p1 = advance(p0, s0, 1)
    p1 = dataclasses.replace(p1, cars=tuple(p1.cars) + tuple(
        dataclasses.replace(c, id=f"new-{c.id}") for c in irish(6, seed=77).cars))
    s1 = scalable.solve_scalable(p1, time_limit=4, warm_start=ws.shifted(1), target_gap=1e-4)
    assert check_schedule(p1, s1) == []
    assert any(n.startswith("relinking with a second plan") for n in s1.notes), s1.notes
