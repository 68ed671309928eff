"""The bundle method's primal (`lagrange.primal`): the cut weights over the iterations' plans, each
car's heaviest plan, and its rounding within capacity; the solver's late start from it."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from solver_core.check import check_schedule
from solver_core.deadline import can_fork
from solver_core.lagrange import bundle as bundle_module
from solver_core.lagrange.bundle import ProximalBundle
from solver_core.lagrange.core import K_ARRIVE, K_CHARGE, K_DRIVE, K_END, K_WAIT, Engine, SimResult
from solver_core.lagrange.improve import evaluate, plan_rows
from solver_core.lagrange.primal import (
    CutPlans,
    heaviest_moves,
    heaviest_plans,
    over_capacity_cars,
    rounded_within_capacity,
    rounded_within_capacity_at,
)
from solver_core.lagrange.relink import within_capacity
from solver_core.lagrange.strong import slice_stacks, strong_prices
from solver_core.lagrange.waited import capacity_walk_at
from solver_core.problem import Problem
from solver_core.solvers import scalable
from solver_core.solvers.selfish import play_fcfs
from tests.relaxation_cases import congested_sioux_falls, selfish_engine
from tests.test_bundle import _pwl
from tests.test_relink import _schedule_problems


def test_the_cut_weights_combine_the_subgradients_to_nearly_zero(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The bundle's cut numbers follow its cuts through pruning (at most 12 held here): weighted by
    the last step's weights, the subgradients recorded at those evaluations (by number) add up to
    nearly zero once the bundle has converged on a piecewise-linear concave function, where a single
    subgradient is large: the weights are an approximate primal solution."""
    monkeypatch.setattr(bundle_module, "MAX_CUTS", 12)
    rng = np.random.default_rng(4)
    d, m = 6, 30
    A = np.r_[rng.normal(size=(m, d)) * 10.0, 50 * np.eye(d), -50 * np.eye(d)]
    b = np.r_[rng.normal(size=m) * 5.0, np.full(2 * d, 100.0)]
    x = np.zeros(d)
    f, g = _pwl(A, b, x)
    grads = {0: g}
    bundle = ProximalBundle.start([x[:4], x[4:]], f, [g[:4], g[4:]], 10.0)
    for i in range(1, 80):
        x = np.concatenate(bundle.trial())
        f, g = _pwl(A, b, x)
        grads[i] = g
        bundle.observe(f, [g[:4], g[4:]])
        assert bundle.ids == sorted(bundle.ids) and len(bundle.ids) == len(bundle.grads) <= 12
        assert bundle.ids[-1] == i  # the newest cut is always held
        for cut, number in zip(bundle.grads, bundle.ids, strict=True):
            assert np.allclose(np.concatenate(cut), grads[number])
    bundle.trial()
    weighted = bundle.weighted()
    assert weighted and sum(w for _, w in weighted) == pytest.approx(1.0)
    aggregate = sum(w * grads[i] for i, w in weighted)
    typical = np.mean([np.linalg.norm(grads[i]) for i, _ in weighted])
    assert np.linalg.norm(aggregate) < 0.01 * typical


def _rows(car: int, *steps: tuple[int, int, int, int, int]) -> np.ndarray:
    return np.array([(car, *s) for s in steps], dtype=np.int64)


def test_each_car_takes_the_plan_with_the_most_weight_identical_plans_adding_up() -> None:
    """Car 0's plan A (iterations 0 and 2, 0.3 each) outweighs B (iteration 1, 0.4); car 1 keeps X
    (0.7) over Y; car 2, in no weighted plan, gets no rows and weight 0; an unweighted iteration's
    plans count for nothing."""
    a = _rows(0, (0, K_DRIVE, 3, 1, 5), (2, K_CHARGE, 1, 2, 4))
    b = _rows(0, (0, K_DRIVE, 4, 1, 5))
    x, y = _rows(1, (1, K_DRIVE, 7, 3, 9)), _rows(1, (1, K_DRIVE, 8, 3, 9))
    plans = CutPlans()
    for i, parts in enumerate([(a, x), (b, x), (a, y), (b, y)]):
        plans.record(i, np.concatenate(parts[::-1]))  # recorded unsorted: sorted by car
    plans.weigh([(0, 0.3), (1, 0.4), (2, 0.3)], held=[0, 1, 2, 3])
    rows, share = heaviest_plans(3, plans)
    assert np.array_equal(rows, np.concatenate([a, x]))
    assert share == pytest.approx([0.6, 0.7, 0.0])
    plans.weigh([(1, 1.0)], held=[1, 3])  # the bundle dropped cuts 0 and 2: so are their plans
    assert sorted(plans.rows) == [1, 3]
    rows, share = heaviest_plans(3, plans)
    assert np.array_equal(rows, np.concatenate([b, x])) and share == pytest.approx([1.0, 1.0, 0.0])


def _iterated(eng: Engine, plan_cost: float, iterations: int) -> CutPlans:
    """The cut plans after `iterations` stronger iterations from the engine's prices (6 waited steps);
    each held under its iteration's number is that iteration's best responses (`on_plans`)."""
    plans = CutPlans()
    seen: list[np.ndarray] = []
    out = strong_prices(eng, (eng.mu.copy(), eng.lam.copy()), time.perf_counter() + 60, lambda: plan_cost, cap=6,
                        max_iterations=iterations, cut_plans=plans, on_plans=lambda rows: seen.append(rows.copy()))
    assert out.iterations == iterations == len(seen) and plans.weights
    assert {i for i, _ in plans.weights} <= set(plans.rows) <= set(range(iterations))
    for i, rows in plans.rows.items():
        assert np.array_equal(rows, seen[i][np.argsort(seen[i][:, 0], kind="stable")])
    return plans


def _congested_after_iterations(iterations: int = 8) -> tuple[Problem, Engine, SimResult, CutPlans]:
    """The congested Sioux Falls case (22 cars queueing at single-plug stations), its engine and
    selfish plan, and the cut plans after `iterations` stronger iterations from its start prices."""
    p = congested_sioux_falls()
    eng, rows0 = selfish_engine(p)
    selfish = evaluate(eng, rows0, np.arange(eng.n_cars))
    scalable.init_prices_from(eng, selfish)
    return p, eng, selfish, _iterated(eng, selfish.cost, iterations)


def test_the_rounding_takes_out_the_lightest_plans_at_full_plugs_and_walks_them_within_capacity() -> None:
    """On 22 Sioux Falls cars queueing at single-plug stations, after 8 stronger iterations: the
    heaviest plans exceed capacity; the cars taken out are enough to end that, each charged at a
    plug-step over capacity, none lighter than a car kept at its plug-step; the rounding keeps every
    other car's heaviest plan, is within capacity and passes the plan checker."""
    p, eng, _, plans = _congested_after_iterations()
    rows, share = heaviest_plans(eng.n_cars, plans)
    over = evaluate(eng, rows, np.arange(eng.n_cars), cost=False).U - eng.S_all[:, None]
    assert over.max() > 0  # else this instance tests nothing
    out = over_capacity_cars(eng, rows, share)
    stay = np.setdiff1d(np.arange(eng.n_cars), out)
    assert 0 < out.size <= over[over > 0].sum()
    kept_counts = evaluate(eng, rows[np.isin(rows[:, 0], stay)], stay, cost=False).U
    assert (kept_counts - eng.S_all[:, None]).max() <= 0
    charging = rows[rows[:, 2] == K_CHARGE]
    cell = eng.st_row[charging[:, 4]] * eng.H + charging[:, 1]
    full = np.flatnonzero(over.ravel() > 0)
    for c in out.tolist():
        mine = np.intersect1d(cell[charging[:, 0] == c], full)
        assert mine.size  # taken out where it charged over capacity
        kept_there = np.unique(charging[np.isin(cell, mine) & np.isin(charging[:, 0], stay), 0])
        assert (share[kept_there] >= share[c]).all() or mine.size > 1
    with slice_stacks(eng, 6) as stacks:
        eng.waited_values(6, into=stacks)
        rounded = rounded_within_capacity(eng, plans, stacks)
    assert rounded is not None
    assert within_capacity(eng, evaluate(eng, rounded, np.arange(eng.n_cars)))
    for c in stay.tolist():
        assert np.array_equal(rounded[rounded[:, 0] == c], rows[rows[:, 0] == c])
    assert _schedule_problems(p, eng, rounded) == []


def test_without_cut_weights_the_rounding_is_the_capacity_walk() -> None:
    """Polyak steps hold no cut weights: `rounded_within_capacity_at` walks every car within capacity
    instead, at the prices given, and leaves the engine's prices as they were."""
    p = congested_sioux_falls()
    eng, rows0 = selfish_engine(p)
    selfish = evaluate(eng, rows0, np.arange(eng.n_cars))
    scalable.init_prices_from(eng, selfish)
    prices = (eng.mu.copy(), eng.lam.copy())
    plans = CutPlans()
    strong_prices(eng, prices, time.perf_counter() + 60, lambda: selfish.cost, cap=6, max_iterations=4,
                  cut_plans=plans, method="polyak")
    assert not plans.weights and not plans.rows
    held = (eng.mu.copy(), eng.lam.copy())
    with slice_stacks(eng, 6) as stacks:
        assert rounded_within_capacity(eng, plans, stacks) is None
        walked = rounded_within_capacity_at(eng, stacks, prices, plans)
        assert np.array_equal(walked, capacity_walk_at(eng, stacks, prices))
    assert np.array_equal(eng.mu, held[0]) and np.array_equal(eng.lam, held[1])
    assert within_capacity(eng, evaluate(eng, walked, np.arange(eng.n_cars)))
    assert _schedule_problems(p, eng, walked) == []


def test_the_heaviest_plans_played_out_with_queues_keep_their_moves_within_capacity() -> None:
    """The heaviest plans' moves (`heaviest_moves`), played out with first-come-first-served queues:
    within capacity and through the plan checker; every car makes its heaviest plan's drives and
    charges in that order (up to the horizon), and waits only more (the queues); the cars no queue
    held up follow their heaviest plan step for step. `bundle_primal_plan` hands over the cheaper of
    this and the rounding."""
    p, eng, _, plans = _congested_after_iterations()
    rows, _ = heaviest_plans(eng.n_cars, plans)
    assert (evaluate(eng, rows, np.arange(eng.n_cars), cost=False).U - eng.S_all[:, None]).max() > 0
    moves = heaviest_moves(eng.n_cars, plans)
    assert moves is not None and heaviest_moves(eng.n_cars, CutPlans()) is None
    played = plan_rows(play_fcfs(eng, moves))
    cars = np.arange(eng.n_cars)
    queued = evaluate(eng, played, cars)
    assert within_capacity(eng, queued)
    assert _schedule_problems(p, eng, played) == []
    heavy = evaluate(eng, rows, cars)
    held_up = 0
    for c in cars.tolist():
        mine = rows[rows[:, 0] == c]
        mine = mine[np.argsort(mine[:, 1], kind="stable")]
        assert moves[c] == [(k, a) for k, a in mine[:, 2:4].tolist() if k not in (K_ARRIVE, K_END)]
        out = played[played[:, 0] == c]
        out = out[np.argsort(out[:, 1], kind="stable")]
        ends = (K_ARRIVE, K_END, K_WAIT)
        made = [tuple(r) for r in out[:, 2:4].tolist() if r[0] not in ends]
        planned = [tuple(r) for r in mine[:, 2:4].tolist() if r[0] not in ends]
        assert made == planned[: len(made)]  # a car held up long may meet the horizon before its last moves
        assert queued.W[c] >= heavy.W[c]
        if queued.W[c] == heavy.W[c]:
            assert np.array_equal(out[:, 1:], mine[:, 1:])
        else:
            held_up += 1
    assert held_up > 0  # the queues did hold some cars up (capacity was exceeded)
    with slice_stacks(eng, 6) as stacks:
        prices = (eng.mu.copy(), eng.lam.copy())
        chosen, plan, what = scalable.bundle_primal_plan(eng, stacks, prices, plans)
        rounded_rows = rounded_within_capacity_at(eng, stacks, prices, plans)
    rounded = evaluate(eng, rounded_rows, cars)
    queued_cheaper = queued.cost <= rounded.cost
    assert plan.cost == pytest.approx(min(queued.cost, rounded.cost))
    assert np.array_equal(chosen, played if queued_cheaper else rounded_rows)
    assert what.startswith("the bundle's plans played out with queues" if queued_cheaper
                           else "the bundle's plans rounded within capacity")


def test_played_out_plans_are_offered_as_the_plan_now_and_then() -> None:
    """`_PlayedOut.offer`: the heaviest plans played out with queues become the best plan where
    cheaper (cost and counts as `evaluate` gives them, within capacity), never where dearer; the
    next offer waits PLAYED_OUT_SPACING times the last one's time; the note counts them."""
    _, eng, selfish, plans = _congested_after_iterations()
    played = evaluate(eng, plan_rows(play_fcfs(eng, heaviest_moves(eng.n_cars, plans))), np.arange(eng.n_cars))
    best = scalable._Best()  # an incumbent dearer than the played-out plan (the selfish plan is not, here)
    scalable._offer(best, dataclasses.replace(selfish, cost=played.cost + 1.0))
    offers = scalable._PlayedOut(plans=plans)
    notes: list[str] = []
    offers.note(notes)
    assert notes == []
    offers.offer(eng, best)
    assert offers.played == 1 and offers.cheapest == pytest.approx(played.cost)
    assert best.upper == pytest.approx(played.cost) and offers.taken == 1
    assert best.sim is not None and within_capacity(eng, best.sim) and best.shared[2] == best.upper
    assert offers.due > time.perf_counter()  # spaced: the next one waits
    offers.offer(eng, best)
    assert offers.played == 1
    cheaper = scalable._Best()
    scalable._offer(cheaper, dataclasses.replace(selfish, cost=played.cost - 1.0))
    offers.due = 0.0
    offers.offer(eng, cheaper)
    assert offers.played == 2 and cheaper.upper == played.cost - 1.0  # a dearer plan is not taken
    assert offers.taken == 1
    offers.note(notes)
    assert len(notes) == 1 and "2 times" in notes[0] and "1 times cheaper" in notes[0]


@pytest.mark.parametrize("parallel", [pytest.param(True, marks=pytest.mark.skipif(
    not can_fork(), reason="the search runs in a forked child")), False])
def test_solves_offer_the_played_out_plans_in_either_mode(monkeypatch, parallel) -> None:  # type: ignore[no-untyped-def]
    """With the search in a child or in this process, the solve plays the bundle's plans out with
    queues now and then, says so, and its schedule costs no more than the cheapest of them (each
    was offered as a plan), through the plan checker."""
    from solver_core.solvers import scalable as _scalable

    # the search child from the start (as on one core), not launched late with the DP on two threads
    monkeypatch.setattr(_scalable, "PIPELINED_LAUNCH_SHARE", 0.0)
    import re

    from solver_core.scenarios import sioux_falls

    monkeypatch.setattr(scalable, "STRONG_MIN_ITERATIONS", 1)  # they must run on a loaded machine too
    p = sioux_falls(300, seed=2)
    sched, _ = scalable.solve_scalable_state(p, time_limit=4, target_gap=0.0, parallel=parallel)
    assert check_schedule(p, sched) == []
    note = next(n for n in sched.notes if n.startswith("the bundle's plans played out with queues")
                and " times, the cheapest " in n)
    found = re.search(r"the cheapest (-?[0-9.]+)", note)
    assert found is not None and sched.objective is not None
    assert sched.objective <= float(found.group(1)) + 1e-6


@pytest.mark.skipif(not can_fork(), reason="the late start is handed to the search in a forked child")
def test_cold_and_warm_solves_hand_the_search_the_rounded_plan_late(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """With LATE_SHARES a cold solve and the next tick's warm one round the bundle's primal within
    capacity at that share of their time, the search relinks with it, and the schedules say so and
    are valid."""
    from solver_core.solvers import scalable as _scalable

    # the search child from the start (as on one core), not launched late with the DP on two threads
    monkeypatch.setattr(_scalable, "PIPELINED_LAUNCH_SHARE", 0.0)
    from solver_core.rhc import advance
    from solver_core.scenarios import irish

    # the stronger iterations must run: on a loaded machine 8 of them may not fit the window
    monkeypatch.setattr(scalable, "STRONG_MIN_ITERATIONS", 1)
    monkeypatch.setattr(scalable, "LATE_SHARES", (0.4,))
    p = irish(300, seed=3)
    sched, state = scalable.solve_scalable_state(p, time_limit=4, target_gap=1e-4)
    p1 = advance(p, sched, 1)
    p1 = dataclasses.replace(p1, cars=tuple(p1.cars) + tuple(
        dataclasses.replace(c, id=f"new-{c.id}") for c in irish(6, seed=77).cars))
    warm = scalable.solve_scalable(p1, time_limit=4, warm_start=state.shifted(1), target_gap=1e-4)
    for problem, solved in ((p, sched), (p1, warm)):
        assert check_schedule(problem, solved) == []
        # the first stronger iteration past the share holds no cut weights yet where it is the first
        # of all (a loaded machine): the walk of every car stands in
        handed = ("the bundle's plans played out with queues (", "the bundle's plans rounded within",
                  "every car walked within capacity")
        assert any(n.startswith(handed) and "handed to the search" in n for n in solved.notes), solved.notes
        assert any(n.startswith("relinking with a second plan") for n in solved.notes), solved.notes
