"""The MIPs over generated plans (`lagrange.poolmip`): the MIP's objective is the true aggregate cost
of its choice, its choice is the best combination (against enumerating them all on a small
neighbourhood where capacity binds), and its search never makes a plan worse or infeasible."""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest

from solver_core.check import check_schedule
from solver_core.lagrange import poolmip
from solver_core.lagrange.assemble import car_paths
from solver_core.lagrange.colgen import columns_of
from solver_core.lagrange.core import Engine
from solver_core.lagrange.improve import evaluate
from solver_core.lagrange.poolmip import MipSearch, PlanPool, _neighbourhood, choose_plans, station_order
from solver_core.lagrange.strong import strong_prices
from solver_core.plan import assemble_schedule
from solver_core.problem import Problem
from solver_core.schedule import Status, TerminationCondition
from solver_core.solvers import scalable
from solver_core.solvers.common import split_cars
from tests.relaxation_cases import congested_sioux_falls, selfish_engine


def _generated(p: Problem, iterations: int = 8) -> tuple[Engine, np.ndarray, list[np.ndarray]]:
    """The engine of `p`, its selfish plan's rows and the plans (every car's) of `iterations` stronger
    price iterations (waiting exact per plan) from the selfish plan's prices."""
    eng, rows = selfish_engine(p)
    plan = evaluate(eng, rows, np.arange(eng.n_cars))
    scalable.init_prices_from(eng, plan)
    generated: list[np.ndarray] = []
    strong_prices(eng, (eng.mu.copy(), eng.lam.copy()), time.perf_counter() + 60, lambda: plan.cost, cap=6,
                  max_iterations=iterations, on_plans=lambda r: generated.append(r.copy()))
    return eng, rows, generated


def _pooled(p: Problem) -> tuple[Engine, np.ndarray, PlanPool]:
    """`_generated`'s engine and rows, and its plans in a pool."""
    eng, rows, generated = _generated(p)
    pool = PlanPool(eng)
    for r in generated:
        pool.add(r)
    assert pool.size > eng.n_cars  # the iterations did generate other plans than one per car
    return eng, rows, pool


def test_the_mip_predicts_the_true_cost_of_its_choice() -> None:
    """For every station's neighbourhood: the MIP's objective plus the others' cost is what `evaluate`
    gives for the plan it chose, no dearer than the current plan, and within every station's chargers."""
    eng, rows, pool = _pooled(congested_sioux_falls())
    cur = evaluate(eng, rows, np.arange(eng.n_cars))
    nodes = station_order(eng, rows)
    assert len(nodes) >= 2
    cheaper = 0
    for node in nodes:
        cars = _neighbourhood(rows, pool, node, 80)
        choice = choose_plans(eng, cur, rows, cars, pool, time_limit=30)
        assert choice is not None and choice.optimal
        got = evaluate(eng, choice.rows, np.arange(eng.n_cars))
        assert choice.predicted == pytest.approx(got.cost, rel=1e-9)
        assert got.cost <= cur.cost + 1e-6
        assert (got.U - eng.S_all[:, None]).max() <= 0
        cheaper += got.cost < cur.cost - 1e-6
    assert cheaper  # some neighbourhood has a better choice (else nothing here was tested)


def test_the_mip_choice_is_the_best_combination() -> None:
    """A neighbourhood of 4 cars with up to 3 plans each: enumerating all combinations (the others'
    plans fixed; combinations past a station's chargers are out) gives the MIP's choice and cost."""
    eng, rows, pool = _pooled(congested_sioux_falls())
    cur = evaluate(eng, rows, np.arange(eng.n_cars))
    node = station_order(eng, rows)[0]
    cars = _neighbourhood(rows, pool, node, 4)
    assert cars.size == 4
    # each car's current plan and two of its pooled plans, the only ones the MIP may choose
    small = PlanPool(eng)
    current = columns_of(eng, rows[np.isin(rows[:, 0], cars)], cars)
    options = []
    for i, c in enumerate(cars.tolist()):
        others_plans = [col for col in pool.plans[c].values() if not np.array_equal(col.rows, current[i].rows)]
        mine = [current[i], *others_plans[:2]]
        options.append(mine)
        for col in mine[1:]:
            small.add(col.rows)
    assert all(len(mine) == 3 for mine in options)  # 81 combinations
    others = rows[~np.isin(rows[:, 0], cars)]
    best, infeasible = np.inf, 0
    for combo in itertools.product(*options):
        plan = evaluate(eng, np.concatenate([others] + [col.rows for col in combo]), np.arange(eng.n_cars))
        if (plan.U - eng.S_all[:, None]).max() > 0:
            infeasible += 1
            continue
        best = min(best, plan.cost)
    assert infeasible  # capacity does bind here
    choice = choose_plans(eng, cur, rows, cars, small, time_limit=30)
    assert choice is not None and choice.optimal
    assert choice.predicted == pytest.approx(best, rel=1e-9)
    assert evaluate(eng, choice.rows, np.arange(eng.n_cars)).cost == pytest.approx(best, rel=1e-9)


def test_the_search_lowers_the_cost_and_its_plan_passes_the_checker(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Rounds of the station MIPs from the selfish plan: each round's plan is no dearer than the last,
    the first is cheaper; once a round gains nothing, the next solves no MIP (its neighbourhoods,
    proved and unchanged, are skipped); the final plan, assembled as a schedule, passes the plan
    checker at the evaluated cost."""
    p = congested_sioux_falls()
    eng, rows, pool = _pooled(p)
    plan = evaluate(eng, rows, np.arange(eng.n_cars))
    search = MipSearch(eng, pool)
    costs = [plan.cost]
    accepted = 1
    for _ in range(20):
        plan, accepted = search.round(plan, time.perf_counter() + 60)
        costs.append(plan.cost)
        if accepted == 0:
            break
    assert accepted == 0
    assert costs[1] < costs[0] - 1e-6
    assert all(b <= a + 1e-9 for a, b in itertools.pairwise(costs))
    solved = []
    monkeypatch.setattr(poolmip, "choose_plans", lambda *a, **k: solved.append(1))
    again, _ = search.round(plan, time.perf_counter() + 60)
    assert solved == [] and again.cost == plan.cost
    _, unserved = split_cars(eng.disc)
    sched = assemble_schedule(eng.disc, car_paths(eng, plan), unserved, solver="test",
                              status=Status(TerminationCondition.FEASIBLE, "MIP search"), objective=None,
                              bound=None, wall_seconds=0.0, notes=[])
    assert check_schedule(p, sched) == []
    assert sched.objective == pytest.approx(plan.cost, rel=1e-9)


def test_the_solvers_search_takes_the_generated_plans_as_they_come(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """`scalable.local_search` handed the stronger iterations' plans one at a time (as the price iterations
    post them, `ready` saying one is waiting) runs the MIPs over them: some choices are accepted, the
    plan is no dearer than its start and passes the plan checker; without plans it runs none."""
    monkeypatch.setattr(scalable, "ruin_recreate", lambda eng, plan, *a, **k: (plan, 0))  # not timed here
    p = congested_sioux_falls()
    eng, rows, generated = _generated(p)
    start = evaluate(eng, rows, np.arange(eng.n_cars))
    handed = generated[:]
    taken = []

    def plans() -> list[np.ndarray]:
        out = handed[:1]
        del handed[:1]
        taken.extend(out)
        return out

    out = scalable.local_search(eng, start, time.perf_counter() + 60, lambda plan: False, last=True, plans=plans,
                           ready=lambda: bool(handed))
    found, chosen, pooled = out.rows, out.mip_choices, out.pooled
    assert chosen > 0 and len(taken) >= 2 and pooled > eng.n_cars
    plan = evaluate(eng, found, np.arange(eng.n_cars))
    assert plan.cost <= start.cost
    _, unserved = split_cars(eng.disc)
    sched = assemble_schedule(eng.disc, car_paths(eng, plan), unserved, solver="test",
                              status=Status(TerminationCondition.FEASIBLE, "search"), objective=None,
                              bound=None, wall_seconds=0.0, notes=[])
    assert check_schedule(p, sched) == []
    alone = scalable.local_search(eng, start, time.perf_counter() + 60, lambda plan: False, last=True)
    assert alone.mip_choices == 0 and alone.pooled == 0 and alone.relinked is None


def test_the_search_adds_plans_only_while_its_time_lasts(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Handed far more plans than it can add before its deadline, the search leaves the rest (each
    costs about 0.5 ms here: adding all 20000 took 10 s against a 0.3 s deadline)."""
    monkeypatch.setattr(scalable, "ruin_recreate", lambda eng, plan, *a, **k: (plan, 0))
    eng, rows, generated = _generated(congested_sioux_falls(), iterations=2)
    start = evaluate(eng, rows, np.arange(eng.n_cars))
    handed = [generated[0]] * 20_000
    started = time.perf_counter()
    scalable.local_search(eng, start, started + 0.3, lambda plan: False, last=True,
                     plans=lambda: [handed.pop() for _ in range(len(handed))], ready=lambda: False)
    assert time.perf_counter() - started < 2.0


def test_the_pool_makes_columns_only_of_plans_not_offered_before() -> None:
    """Plans offered again (the same rows for a car) are skipped before any column is made, and the
    pool holds exactly the distinct columns that making every car's column each time gives."""
    eng, _, generated = _generated(congested_sioux_falls())
    pool = PlanPool(eng)
    reference: list[dict[tuple[float, bytes, bytes, bytes], object]] = [{} for _ in range(eng.n_cars)]
    for r in generated + generated[:2]:  # the first two again: nothing new
        pool.add(r)
        for col in columns_of(eng, r, np.unique(r[:, 0])):
            reference[col.car].setdefault(col.key, col)
    assert [set(p) for p in pool.plans] == [set(p) for p in reference]
    assert pool.add(generated[0]) == 0 and pool.add(generated[-1][::-1].copy()) == 0  # row order is no matter
    assert len(pool.seen) >= pool.size


def test_row_fingerprints_tell_plans_apart() -> None:
    """One fingerprint per car; the same rows in another order give the same, a change in any column
    after the car (step, kind, argument, node, level) or one row fewer gives another."""
    _, rows, _ = _generated(congested_sioux_falls(), iterations=1)
    rows = rows[np.argsort(rows[:, 0], kind="stable")]
    cars, prints = poolmip.row_fingerprints(rows)
    assert np.array_equal(cars, np.unique(rows[:, 0])) and prints.dtype == np.uint64
    first = rows[rows[:, 0] == cars[0]]
    _, again = poolmip.row_fingerprints(first[::-1].copy())
    assert again[0] == prints[0]
    for col in range(1, 6):
        changed = first.copy()
        changed[-1, col] += 1
        assert poolmip.row_fingerprints(changed)[1][0] != prints[0]
    if first.shape[0] > 1:
        assert poolmip.row_fingerprints(first[:-1])[1][0] != prints[0]
    assert poolmip.row_fingerprints(rows[:0])[0].size == 0
