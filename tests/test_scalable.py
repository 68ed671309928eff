"""Scalable solver: matches exact on small cases, certified bound, valid plans, warm start."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from solver_core.check import check_schedule
from solver_core.scenarios import irish, sioux_falls
from solver_core.solvers.registry import solve
from solver_core.solvers.scalable import solve_scalable, solve_scalable_state
from solver_core.solvers.select import choose_solver
from tests.builders import at_node, line_network, problem


def _valid(p, s):  # type: ignore[no-untyped-def]
    assert check_schedule(p, s) == []
    assert s.objective is not None and s.bound is not None
    assert s.bound <= s.objective + 1e-6 * max(1.0, abs(s.objective))


def test_example_matches_exact(example_problem) -> None:  # type: ignore[no-untyped-def]
    ex = solve(example_problem, "exact", time_limit=60)
    _valid(example_problem, ex)
    s = solve_scalable(example_problem, target_gap=1e-6, time_limit=10)
    _valid(example_problem, s)
    assert s.bound <= ex.objective + 1e-6 <= s.objective + 2e-6
    assert s.objective <= ex.objective * 1.005


def test_capacity_is_respected_on_a_tight_station() -> None:
    # one charger, three cars that all need it: the plan must queue them
    net = line_network((1, 0, 0), length_km=60.0)
    cars = [at_node(f"c{i}", "n0", "n2", 12.0) for i in range(3)]
    p = problem(net, cars, horizon=30)
    ex = solve(p, "exact", time_limit=60)
    _valid(p, ex)
    s = solve_scalable(p, target_gap=1e-6, time_limit=10)
    _valid(p, s)
    assert max(max(o.charging) for o in s.stations) <= 1
    assert s.bound <= ex.objective + 1e-6
    assert s.objective <= ex.objective * 1.005 + 1e-9


@pytest.mark.parametrize("make", [lambda: sioux_falls(5, seed=3, horizon=24), lambda: irish(8, seed=2)])
def test_within_half_percent_of_exact(data_dir, make) -> None:  # type: ignore[no-untyped-def]
    p = make()
    ex = solve(p, "exact", time_limit=120)
    assert ex.status.termination.value == "optimal"
    _valid(p, ex)
    s = solve_scalable(p, target_gap=1e-3, time_limit=30)
    _valid(p, s)
    assert s.bound <= ex.objective + 1e-6 * abs(ex.objective)
    assert ex.objective <= s.objective + 1e-6 * abs(ex.objective)
    assert s.objective <= ex.objective * 1.005


def test_larger_instance_states_its_gap_and_is_valid(data_dir) -> None:  # type: ignore[no-untyped-def]
    p = irish(200, seed=5)
    s = solve_scalable(p, time_limit=20)
    _valid(p, s)
    assert s.gap is not None and s.gap < 0.1
    assert any("gap" in n for n in s.notes)


def test_warm_start_is_valid(data_dir) -> None:  # type: ignore[no-untyped-def]
    from solver_core.rhc import advance

    p0 = irish(60, seed=4)
    s0, ws = solve_scalable_state(p0, time_limit=10)
    p1 = advance(p0, s0, 1)
    extra = tuple(dataclasses.replace(c, id=f"new-{c.id}") for c in irish(3, seed=99).cars)
    p1 = dataclasses.replace(p1, cars=tuple(p1.cars) + extra)
    s1 = solve_scalable(p1, time_limit=10, warm_start=ws.shifted(1))
    _valid(p1, s1)


def test_warm_plan_replays_the_previous_plan(data_dir) -> None:  # type: ignore[no-untyped-def]
    """Advanced one step along its own plan with no new car, every served car keeps its remaining
    moves (the next tick starts where the last one ended, not from selfish); moves that no longer
    fit the car's state are refused."""
    from solver_core.discretise import Discretisation
    from solver_core.lagrange.core import K_DRIVE, Engine
    from solver_core.rhc import advance
    from solver_core.solvers.common import split_cars
    from solver_core.solvers.selfish import plans_on, replayable

    p0 = irish(120, seed=4)
    s0, ws = solve_scalable_state(p0, time_limit=6)
    p1 = advance(p0, s0, 1)
    disc = Discretisation(p1)
    setups, _ = split_cars(disc)
    w1 = ws.shifted(1)
    keep = {c: m for c, s in enumerate(setups) if (m := w1.remaining_moves(s.car.id)) is not None}
    assert len(keep) == len(setups)
    eng = Engine(disc, setups, dtype=np.float64)
    _, replay, kept = plans_on(eng, keep)
    assert replay is not None and kept == len(setups)
    s1 = solve_scalable(p1, time_limit=6, warm_start=w1)
    _valid(p1, s1)
    assert any(f"warm start: {len(setups)} of {len(setups)} cars replay" in n for n in s1.notes)
    # a car whose first remaining drive does not leave its node (telemetry moved it) is refused
    c, moves = next((c, m) for c, m in keep.items() if m and m[0][0] == K_DRIVE)
    wrong = next(e for e in range(eng.E) if int(eng.tail[e]) != int(eng.start_node[c]))
    assert not replayable(eng, c, [(K_DRIVE, wrong), *moves[1:]])
    assert replayable(eng, c, moves)


def test_selection_and_auto(example_problem, data_dir) -> None:  # type: ignore[no-untyped-def]
    assert choose_solver(example_problem, 30)[0] == "exact"
    big = irish(300, seed=1)
    name, reason = choose_solver(big, 30)
    assert name == "scalable" and reason
    assert choose_solver(example_problem, 0.5)[0] == "scalable"
    s = solve(example_problem, "auto", time_limit=20)
    assert s.notes[0].startswith("auto: ran exact")
    assert check_schedule(example_problem, s) == []


def test_never_worse_than_selfish_and_search_helps(data_dir) -> None:  # type: ignore[no-untyped-def]
    from solver_core.solvers.selfish import solve_selfish_cheapest

    p = irish(400, seed=3)
    s = solve_scalable(p, time_limit=4)
    _valid(p, s)
    base = solve_selfish_cheapest(p)  # its start: never worse by construction
    assert check_schedule(p, base) == []
    assert s.objective <= base.objective + 1e-6 * abs(base.objective)
    assert any("vs the selfish plan" in n for n in s.notes)


def _two_plugs_four_cars():  # type: ignore[no-untyped-def]
    """Two one-plug stations on a line, four cars that all need a plug: the problem, its engine and
    the first-come-first-served (selfish) plan evaluated on it."""
    from solver_core.discretise import Discretisation
    from solver_core.lagrange.core import Engine
    from solver_core.lagrange.improve import evaluate, plan_rows
    from solver_core.solvers.common import split_cars
    from solver_core.solvers.selfish import selfish_plan

    net = line_network((1, 1, 0, 0), length_km=50.0)
    p = problem(net, [at_node(f"c{i}", "n0", "n3", 12.0 + (i % 3)) for i in range(4)], horizon=40)
    disc = Discretisation(p)
    setups, _ = split_cars(disc)
    eng = Engine(disc, setups)
    return p, eng, evaluate(eng, plan_rows(selfish_plan(disc, setups)[1]), np.arange(eng.n_cars))


def test_ruin_and_recreate_leaves_the_group_search_local_optimum() -> None:
    """Two one-plug stations, four cars that all need a plug: the group search cannot improve the
    first-come-first-served plan (each group alone finds the plugs taken), taking two or three cars
    out and putting them back one by one with their waiting priced per path does; never worse,
    always within capacity."""
    import time

    import numpy as np

    from solver_core.lagrange.improve import evaluate, improve, plan_rows
    from solver_core.lagrange.waited import ruin_recreate

    p, eng, start = _two_plugs_four_cars()
    local, _ = improve(eng, start, time.perf_counter() + 30, batch=8)
    assert local.cost == pytest.approx(start.cost)  # the group search is stuck here
    out, moves = ruin_recreate(eng, local, time.perf_counter() + 5, seed=0)
    assert moves >= 1 and out.cost < local.cost - 1.0
    assert (out.U - eng.S_all[:, None]).max() <= 0  # capacity
    again = evaluate(eng, plan_rows(out), np.arange(eng.n_cars))  # the rows price to the same cost
    assert again.cost == pytest.approx(out.cost)
    s = solve_scalable(p, time_limit=8, target_gap=1e-4)  # and through the solver: a valid schedule
    _valid(p, s)
    assert s.objective < local.cost - 1.0


def test_long_wait_ruin_takes_a_waiting_car_and_those_holding_its_plugs() -> None:
    """The targeted ruin draws a car that waits (never one that does not), and with it only cars that
    charge at the station where it waits most during its waits there; the long waiter comes first.
    From the first-come-first-served plan, ruin and recreate with these ruins improves it too."""
    import time

    from solver_core.lagrange.core import K_CHARGE, K_WAIT
    from solver_core.lagrange.improve import plan_rows
    from solver_core.lagrange.waited import long_wait_ruin, ruin_recreate

    _, eng, start = _two_plugs_four_cars()
    rows = plan_rows(start)
    waits = eng.w0 + start.W
    assert (waits == 0).any() and (waits > 0).any()
    drawn = 0
    for seed in range(40):
        order = long_wait_ruin(eng, rows, start.W, np.random.default_rng(seed), max_cars=4)
        if order is None:
            continue
        drawn += 1
        a, others = int(order[0]), order[1:]
        assert waits[a] > 0 and 1 <= others.size <= 3 and a not in others and np.unique(order).size == order.size
        mine = rows[(rows[:, 0] == a) & (rows[:, 2] == K_WAIT)]
        nodes, counts = np.unique(mine[:, 4], return_counts=True)
        station = nodes[np.argmax(counts)]
        steps = mine[mine[:, 4] == station, 1]
        charging = rows[(rows[:, 2] == K_CHARGE) & (rows[:, 4] == station) & np.isin(rows[:, 1], steps)]
        assert set(others.tolist()) <= set(charging[:, 0].tolist())
    assert drawn > 0
    assert long_wait_ruin(eng, rows, start.W, np.random.default_rng(0), max_cars=1) is None  # no room for a holder
    assert not (eng.w0 > 0).any()  # so with no waits in the horizon no one waits at all
    assert long_wait_ruin(eng, rows, np.zeros_like(start.W), np.random.default_rng(0), max_cars=4) is None
    out, moves = ruin_recreate(eng, start, time.perf_counter() + 5, seed=0, targeted=True)
    assert moves >= 1 and out.cost < start.cost - 1.0 and (out.U - eng.S_all[:, None]).max() <= 0


def test_ruin_and_recreate_is_not_starved_by_plans_that_keep_coming(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Once the sweeps have converged, a feed with a plan always waiting (as the price iterations post
    one every few tenths of a second at 1000 cars) still leaves ruin and recreate its stretches: it
    had yielded to every plan that came and made no move in 20 s solves."""
    import time

    from solver_core.lagrange.improve import evaluate, improve, plan_rows
    from solver_core.solvers import scalable

    monkeypatch.setattr(scalable, "LNS_STRETCH", 0.3)
    _, eng, start = _two_plugs_four_cars()
    local, _ = improve(eng, start, time.perf_counter() + 30, batch=8)  # the group search is stuck here
    rows = plan_rows(local)
    out = scalable.local_search(eng, local, time.perf_counter() + 3.0, lambda plan: False, last=True,
                           plans=lambda: [rows.copy()], ready=lambda: True)
    assert out.lns_moves >= 1
    found = evaluate(eng, out.rows, np.arange(eng.n_cars))
    assert found.cost < local.cost - 1.0 and (found.U - eng.S_all[:, None]).max() <= 0


def test_search_steps_are_judged_by_the_last_steps_time_across_calls() -> None:
    """A search call given a clock whose last step took longer than the time left starts no step (a
    call's first step had started whatever the time left, and the search child overran its deadline);
    with time enough, the steps run and the clock holds the last one's time."""
    import time

    from solver_core.lagrange.improve import StepClock, improve
    from solver_core.lagrange.waited import ruin_recreate

    _, eng, start = _two_plugs_four_cars()
    slow = StepClock(last=60.0)  # the last step took a minute; 30 s are left
    assert not slow.fits(time.perf_counter() + 30)
    calls = {"enough": 0}

    def counted(plan) -> bool:  # type: ignore[no-untyped-def]
        calls["enough"] += 1
        return False

    same, accepted = improve(eng, start, time.perf_counter() + 30, batch=8, clock=slow, enough=counted)
    assert accepted == 0 and same.cost == pytest.approx(start.cost) and slow.last == 60.0
    same, moves = ruin_recreate(eng, start, time.perf_counter() + 30, seed=0, clock=slow, enough=counted)
    assert moves == 0 and same.cost == pytest.approx(start.cost) and slow.last == 60.0
    assert calls["enough"] == 0  # no step was even considered
    clock = StepClock()
    improve(eng, start, time.perf_counter() + 30, batch=8, clock=clock)
    assert 0.0 < clock.last < 30.0
    timed = StepClock()
    out, moves = ruin_recreate(eng, start, time.perf_counter() + 2, seed=0, clock=timed)
    assert 0.0 < timed.last < 2.0 and moves >= 1 and out.cost < start.cost
    assert (out.U - eng.S_all[:, None]).max() <= 0


def test_a_plan_that_runs_out_goes_on_by_the_lone_best_response() -> None:
    """A replayed plan with no moves left (or none at all) is continued by the car's lone best
    response, not by waiting: with empty plans every car drives and charges as its lone plan does
    (one plug, three cars: the queue delays two of them, the last past the horizon), and no plug is
    over-used."""
    import numpy as np

    from solver_core.discretise import Discretisation
    from solver_core.lagrange.core import K_ARRIVE, K_WAIT, Engine
    from solver_core.lagrange.improve import evaluate, plan_rows
    from solver_core.solvers.common import split_cars
    from solver_core.solvers.selfish import lone_moves, play_fcfs

    net = line_network((1, 0, 0), length_km=60.0)
    p = problem(net, [at_node(f"c{i}", "n0", "n2", 12.0) for i in range(3)], horizon=30)
    disc = Discretisation(p)
    setups, _ = split_cars(disc)
    eng = Engine(disc, setups, dtype=np.float64)
    moves = lone_moves(eng, congestion=eng.w_cong, waiting=eng.w_wait)
    planned = evaluate(eng, plan_rows(play_fcfs(eng, moves)), np.arange(3))
    went_on = evaluate(eng, plan_rows(play_fcfs(eng, [[] for _ in moves], lone=eng)), np.arange(3))
    waited_out = evaluate(eng, plan_rows(play_fcfs(eng, [[] for _ in moves])), np.arange(3))
    assert went_on.cost == pytest.approx(planned.cost)  # same decisions as the lone plans
    assert (went_on.U - eng.S_all[:, None]).max() <= 0
    rows = plan_rows(play_fcfs(eng, [[] for _ in moves], lone=eng))
    lone_rows = plan_rows(play_fcfs(eng, moves))
    arrived = set(rows[rows[:, 2] == K_ARRIVE, 0].tolist())
    assert arrived == set(lone_rows[lone_rows[:, 2] == K_ARRIVE, 0].tolist()) and len(arrived) >= 2
    # without the lone engine the cars only wait: every step a wait, nobody arrives
    assert waited_out.W.tolist() == [30, 30, 30] and waited_out.cost > went_on.cost
    assert not (rows[:, 2] == K_WAIT).all()


def test_status_says_why_it_stopped(data_dir) -> None:  # type: ignore[no-untyped-def]
    from solver_core.schedule import TerminationCondition
    from solver_core.solvers.scalable import solve_scalable_state

    p = irish(10, seed=1)
    s = solve_scalable(p, time_limit=10)  # the default 2 % is reached at once
    assert s.status.termination is TerminationCondition.TARGET_GAP and s.gap is not None and s.gap <= 0.02
    # two cars on one road, no station: two price iterations cannot close the congestion gap; the
    # search has nothing left to do long before the 20 s budget
    two = problem(line_network((0, 0, 0), length_km=50.0), [at_node(f"c{i}", "n0", "n2", 60.0) for i in range(2)],
                  horizon=12)
    s2, _ = solve_scalable_state(two, time_limit=20, target_gap=0.0, max_iterations=2)
    _valid(two, s2)
    assert s2.gap is not None and s2.gap > 0
    assert s2.status.termination is TerminationCondition.ITERATION_LIMIT and s2.wall_seconds < 10


def test_search_in_a_child_process_and_in_one(data_dir, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The local search in a forked child (the default where fork exists) and in this process give
    valid schedules that beat their selfish start; a child that fails leaves the price iterations'
    plan, still valid and never worse than selfish, with a note saying so."""
    from solver_core.solvers import scalable as _scalable

    # the search child from the start (as on one core), not launched late with the DP on two threads
    monkeypatch.setattr(_scalable, "PIPELINED_LAUNCH_SHARE", 0.0)
    from solver_core.solvers import scalable
    from solver_core.solvers.selfish import solve_selfish_cheapest

    p = irish(300, seed=2)
    base = solve_selfish_cheapest(p).objective
    assert base is not None
    for parallel in (True, False):
        # no gap target: the price iterations alone can meet 2 % here before the search has moved a car
        s, _ = solve_scalable_state(p, time_limit=4, parallel=parallel, target_gap=0.0)
        _valid(p, s)
        moved = next(n for n in s.notes if "local search accepted" in n)
        assert not moved.startswith("plan +") and " 0 group re-plans" not in moved
        assert s.objective < base - 1.0

    def broken(*args, **kw):  # type: ignore[no-untyped-def]
        raise ValueError("search broke")

    monkeypatch.setattr(scalable, "local_search", broken)
    s, _ = solve_scalable_state(p, time_limit=3, parallel=True)
    _valid(p, s)
    assert s.objective <= base + 1e-6 * abs(base)
    assert any("the local search's process gave no plan (ValueError: search broke)" in n for n in s.notes)


def test_an_overrunning_search_child_leaves_its_last_posted_plan(data_dir, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """A search child that overruns is killed just after the deadline (not waited for), and the last
    plan it posted to shared memory is taken: valid, better than selfish, with a note saying so."""
    import multiprocessing as mp
    import re
    import time

    from solver_core.solvers import scalable
    from solver_core.solvers.selfish import solve_selfish_cheapest

    p = irish(300, seed=2)
    base = solve_selfish_cheapest(p).objective
    assert base is not None
    real = scalable.local_search

    def overrunning(*args, **kw):  # type: ignore[no-untyped-def]
        real(*args, **kw)  # posts each better plan (POST_EVERY 0 below) ...
        time.sleep(60)  # ... and never answers

    monkeypatch.setattr(scalable, "local_search", overrunning)
    monkeypatch.setattr(scalable, "POST_EVERY", 0.0)
    started = time.perf_counter()
    s, _ = solve_scalable_state(p, time_limit=3, parallel=True)
    wall = time.perf_counter() - started
    _valid(p, s)
    note = next(n for n in s.notes if "its last posted plan" in n)
    posted = float(re.findall(r"last posted plan \(([\d.]+)\)", note)[0])
    assert s.objective is not None and s.objective <= posted + 1e-6 * posted
    assert posted < base - 1.0  # the search had improved on its start before it overran
    # its counts went with it: not stated as zero
    assert any("local search counts unknown (its process gave no final answer)" in n for n in s.notes)
    assert not any("local search accepted" in n for n in s.notes)
    assert wall < 3.0 + 1.0  # the grace is a few per cent of the budget, not the child's 60 s
    assert mp.active_children() == []


def test_parallel_search_inside_a_forked_child(data_dir, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """A solve that itself runs in a forked child (a benchmark's, the exact solver's deadline child)
    still forks its search child (it failed with 'daemonic processes are not allowed to have
    children' when the deadline children were daemonic)."""
    from solver_core.solvers import scalable as _scalable

    # the search child from the start (as on one core), not launched late with the DP on two threads
    monkeypatch.setattr(_scalable, "PIPELINED_LAUNCH_SHARE", 0.0)
    from solver_core.deadline import call_with_deadline

    p = irish(200, seed=3)
    s = call_with_deadline(lambda: solve_scalable_state(p, time_limit=3)[0], 30)
    _valid(p, s)
    assert not any("gave no plan" in n for n in s.notes)
    assert any("local search accepted" in n and " 0 group re-plans" not in n for n in s.notes)


def test_warm_start_prices_waiting_per_path_at_once(data_dir) -> None:  # type: ignore[no-untyped-def]
    """A warm solve takes the bound with waiting priced per path at the previous tick's prices before
    it searches, with the waited steps the stronger iterations would track: the bound it states is
    the waited-steps DP's at those prices and that cap (computed here again), above the one 4 waited
    steps give; the stated bound is at least that one, and the schedule is valid."""
    import re

    from solver_core.lagrange.colgen import waited_lower
    from solver_core.rhc import advance
    from solver_core.solvers.scalable import WAITED_BOUND_CAP, engine_from_state

    p0 = irish(400, seed=3)
    s0, ws = solve_scalable_state(p0, time_limit=4)
    p1 = advance(p0, s0, 1)
    s1 = solve_scalable(p1, time_limit=4, warm_start=ws.shifted(1), target_gap=1e-4)
    _valid(p1, s1)
    note = next(n for n in s1.notes if n.startswith("warm start: waiting priced per path"))
    cap, early, plain = re.findall(r"exact to (\d+) waited steps\): bound ([\d.]+) \(price iterations ([\d.]+)\)",
                                   note)[0]
    cap, early, plain = int(cap), float(early), float(plain)
    # it lifts the bound of the first price iteration at the same prices (measured 13663 against
    # 13284-13494 at 4 waited steps; not implied: beyond the waited steps priced exactly, waiting is
    # underpriced)
    assert early > plain
    assert s1.bound is not None and s1.bound >= early - 1e-6 * abs(early)
    eng, _ = engine_from_state(p1, ws.shifted(1))  # the same prices, the same cars
    again = waited_lower(eng, cap)
    four = waited_lower(eng, WAITED_BOUND_CAP)
    assert again is not None and four is not None
    assert abs(again - early) <= 0.01  # the note prints two decimals
    assert cap > WAITED_BOUND_CAP and early > four


def test_failed_price_iterations_leave_no_search_child(data_dir, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The search child is not daemonic: when the price iterations raise, it is killed, not left
    running (a process's exit would wait for it)."""
    import multiprocessing as mp

    from solver_core.solvers import scalable

    def broken(*args, **kw):  # type: ignore[no-untyped-def]
        raise ValueError("prices broke")

    monkeypatch.setattr(scalable, "_bound_refinement", broken)
    with pytest.raises(ValueError, match="prices broke"):
        solve_scalable_state(irish(300, seed=2), time_limit=3, parallel=True)
    assert mp.active_children() == []


def test_station_batches_improve_where_destination_batches_have_converged(data_dir) -> None:  # type: ignore[no-untyped-def]
    """The local search's station batches (the cars at one station, across destinations) find better
    plans where the destination batches have converged, within capacity and never worse."""
    from solver_core.discretise import Discretisation
    from solver_core.lagrange.core import K_CHARGE, K_WAIT, Engine
    from solver_core.lagrange.improve import _station_groups, evaluate, improve, plan_rows
    from solver_core.solvers.common import split_cars
    from solver_core.solvers.selfish import start_plans

    p = irish(400, seed=1)
    disc = Discretisation(p)
    setups, _ = split_cars(disc)
    selfish, _, _ = start_plans(disc, setups, {})
    eng = Engine(disc, setups)
    far = float("inf")
    conv = evaluate(eng, plan_rows(selfish), np.arange(eng.n_cars))
    for _ in range(20):  # until a whole call gains nothing (its batches follow the plan's waiting)
        conv, gained = improve(eng, conv, far, batch=8, max_sweeps=100)
        if gained == 0:
            break
    assert gained == 0
    rows = plan_rows(conv)
    for grp in _station_groups(eng, rows, 8):  # each batch: cars that charge or wait at one station
        mine = rows[np.isin(rows[:, 0], grp.cars) & np.isin(rows[:, 2], (K_CHARGE, K_WAIT))]
        assert 1 <= grp.cars.size <= 8
        shared = set.intersection(*(set(mine[mine[:, 0] == c, 4].tolist()) for c in grp.cars.tolist()))
        assert any(eng.st_row[n] >= 0 for n in shared)
    better, accepted = improve(eng, conv, far, batch=8, max_sweeps=1, by_station=True)
    assert accepted > 0 and better.cost < conv.cost - 1e-6
    assert (eng.S_all[:, None] >= better.U).all()
    assert better.cost == pytest.approx(evaluate(eng, plan_rows(better), np.arange(eng.n_cars)).cost)


def test_group_engines_kept_across_search_calls_give_the_same_plans(data_dir, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """`improve(engines=...)`: the groups' own engines kept from one call are used again by the next
    (the same objects, not rebuilt) and the plans are those of calls that build every engine anew."""
    from solver_core.discretise import Discretisation
    from solver_core.lagrange.core import Engine
    from solver_core.lagrange.improve import evaluate, improve, plan_rows
    from solver_core.solvers.common import split_cars
    from solver_core.solvers.selfish import start_plans

    p = irish(150, seed=3)
    disc = Discretisation(p)
    setups, _ = split_cars(disc)
    selfish, _, _ = start_plans(disc, setups, {})
    eng = Engine(disc, setups)
    start = evaluate(eng, plan_rows(selfish), np.arange(eng.n_cars))
    far = float("inf")
    engines: dict[tuple[int, ...], Engine] = {}
    kept, _ = improve(eng, start, far, batch=8, max_sweeps=1, engines=engines)
    first = dict(engines)
    assert first  # the first call kept its groups' engines
    kept, _ = improve(eng, kept, far, batch=8, max_sweeps=1, by_station=True, engines=engines)
    import solver_core.lagrange.improve as improve_module

    built: list[int] = []

    class Counting(Engine):  # counts the engines the third call builds
        def __init__(self, *args, **kwargs) -> None:  # type: ignore[no-untyped-def]
            built.append(1)
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(improve_module, "Engine", Counting)
    groups = len(improve_module._groups(eng, 8, kept.W))
    kept, _ = improve(eng, kept, far, batch=8, max_sweeps=1, engines=engines)
    monkeypatch.undo()
    assert any(engines.get(key) is sub for key, sub in first.items())  # the kept ones are still there
    assert len(built) < groups  # and used again: fewer engines built than the call has groups
    fresh, _ = improve(eng, start, far, batch=8, max_sweeps=1)
    fresh, _ = improve(eng, fresh, far, batch=8, max_sweeps=1, by_station=True)
    fresh, _ = improve(eng, fresh, far, batch=8, max_sweeps=1)
    assert kept.cost == fresh.cost
    assert np.array_equal(plan_rows(kept), plan_rows(fresh))
    assert kept.cost < start.cost


def test_search_prices_a_wait_at_the_mean_increment_of_the_waits_ahead() -> None:
    """The local search's batch waiting price: the true quadratic increment w((W+m)^2 - W^2) of the
    next m = 2 * WAIT_AHEAD + 1 waits, spread over them, averaged over the batch's cars; at least
    the next wait's own increment, so long waits are not proposed at the first one's price."""
    from solver_core.discretise import Discretisation
    from solver_core.lagrange.core import Engine
    from solver_core.lagrange.improve import WAIT_AHEAD, _wait_price
    from solver_core.solvers.common import split_cars

    p = irish(20, seed=1)
    disc = Discretisation(p)
    setups, _ = split_cars(disc)
    eng = Engine(disc, setups)
    assert eng.w_wait > 0 and WAIT_AHEAD >= 1
    m = 2 * WAIT_AHEAD + 1
    for waited in (0, 3, 17):
        price = _wait_price(eng, np.array([waited]))
        assert price * m == pytest.approx(eng.w_wait * ((waited + m) ** 2 - waited**2))
        assert price > eng.w_wait * (2 * waited + 1)  # above the next wait's increment
    mixed = _wait_price(eng, np.array([0, 4, 11]))
    assert mixed == pytest.approx(np.mean([_wait_price(eng, np.array([w])) for w in (0, 4, 11)]))


def test_a_slow_finish_is_timed_and_kept_time_for(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """On a machine slow now (here: the schedule's assembly made slower per car) the solve still ends
    within its budget: the finish's per-car work is timed on the start plan (`_finish_probe`, which
    sees the slowdown on its sample) and FINISH_PROBE_RATIO times that is kept after the search's
    deadline, up to FINISH_PROBE_SHARE of the budget. With only the fixed part kept (the ratio set to
    0) this solve ended at 4.40 s, past the allowance (measured 2026-12-17). The bound allows 0.2 s
    more than the budget for the work outside the solver's own clock (its BLAS thread limit) on a
    loaded machine."""
    import time

    import solver_core.solvers.scalable as scalable

    per_car = 0.004
    slow_assembly = scalable.assemble_schedule
    probes: list[float] = []
    slow_probe = scalable._finish_probe

    def assemble_schedule(disc, paths, *args, **kwargs):  # type: ignore[no-untyped-def]
        time.sleep(per_car * len(paths))
        return slow_assembly(disc, paths, *args, **kwargs)

    def finish_probe(*args, **kwargs):  # type: ignore[no-untyped-def]
        probes.append(slow_probe(*args, **kwargs))
        return probes[-1]

    monkeypatch.setattr(scalable, "assemble_schedule", assemble_schedule)
    monkeypatch.setattr(scalable, "_finish_probe", finish_probe)
    p = irish(150, seed=1)
    budget = 4.0
    started = time.perf_counter()
    s = solve_scalable(p, time_limit=budget, target_gap=0.0)  # the whole budget: no target to stop at
    assert time.perf_counter() - started <= budget + 0.2
    _valid(p, s)
    n = len(s.cars)
    assert n > scalable.FINISH_PROBE_CARS  # the probe timed a sample and scaled it
    assert probes and probes[0] >= per_car * n  # it saw the whole slowdown
    assert per_car * n > scalable.FINISH_S_FIXED + 0.2  # the fixed part and the allowance alone fall short
    reserve = scalable._finish_reserve(probes[0], budget)
    assert reserve == pytest.approx(scalable.FINISH_PROBE_SHARE * budget)  # here the share binds
    assert scalable._finish_reserve(0.01, budget) == pytest.approx(scalable.FINISH_S_FIXED
                                                                   + scalable.FINISH_PROBE_RATIO * 0.01)


def test_no_time_left_after_the_start_plans_gives_the_start_plan(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Start plans that use up the budget leave no search and no price iterations (no child forked
    with a deadline behind the parent's): the schedule is the start plan, valid, and says why."""
    import time

    import solver_core.solvers.scalable as scalable

    slow_start = scalable.start_plans

    def start_plans(*args, **kwargs):  # type: ignore[no-untyped-def]
        time.sleep(1.2)
        return slow_start(*args, **kwargs)

    forked: list[int] = []

    class NoFork(scalable.Forked):
        def __init__(self, fn):  # type: ignore[no-untyped-def]
            forked.append(1)
            super().__init__(fn)

    monkeypatch.setattr(scalable, "start_plans", start_plans)
    monkeypatch.setattr(scalable, "Forked", NoFork)
    p = irish(60, seed=2)
    s = solve_scalable(p, time_limit=1.0, target_gap=0.0)
    _valid(p, s)
    assert not forked
    assert any("no time left" in n for n in s.notes)


def test_mip_rounds_are_tried_once_the_sweeps_slow_down() -> None:
    """The search tries a round of MIPs over the generated plans only with plans in the pool, a pool
    MIP_RETRY_GROWTH times the last round's, and sweeps saving at most MIP_TRIAL_SLOWDOWN of what the
    first ones saved per second (an early round from a small pool had cost more than it saved)."""
    from solver_core.solvers.scalable import MIP_RETRY_GROWTH, MIP_TRIAL_SLOWDOWN, _mip_trial_due

    slow = MIP_TRIAL_SLOWDOWN * 580.0
    assert not _mip_trial_due(0, 0, 1.0, 580.0)  # no plans
    assert not _mip_trial_due(1371, 0, 580.0, 580.0)  # the sweeps save as much as at first
    assert not _mip_trial_due(1371, 0, 1.01 * slow, 580.0)
    assert _mip_trial_due(1371, 0, slow, 580.0)
    assert not _mip_trial_due(int(MIP_RETRY_GROWTH * 1000) - 1, 1000, 0.0, 580.0)  # too few new plans
    assert _mip_trial_due(int(MIP_RETRY_GROWTH * 1000), 1000, 0.0, 580.0)


def test_cold_start_launches_the_search_from_a_walk_where_the_iterations_fit(data_dir, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """On a cold start where LAUNCH_AFTER stronger iterations fit early in the budget and leave the
    search LAUNCH_MIN_SEARCH seconds after, the search child is launched after them from their
    capacity walk (a plan within capacity, which the final plan is no dearer than); otherwise it
    starts at once from the selfish plan, and either way the schedule is valid and beats it."""
    from solver_core.solvers import scalable as _scalable

    # the search child from the start (as on one core), not launched late with the DP on two threads
    monkeypatch.setattr(_scalable, "PIPELINED_LAUNCH_SHARE", 0.0)
    import re

    from solver_core.solvers import scalable
    from solver_core.solvers.selfish import solve_selfish_cheapest

    p = irish(300, seed=2)
    base = solve_selfish_cheapest(p).objective
    assert base is not None
    monkeypatch.setattr(scalable, "LAUNCH_AFTER", 3)
    # a 5 s budget leaves the search less than LAUNCH_MIN_SEARCH after the launch's latest time
    s, _ = solve_scalable_state(p, time_limit=5, parallel=True, target_gap=0.0)
    _valid(p, s)
    assert not any("the local search launched" in n for n in s.notes)
    monkeypatch.setattr(scalable, "LAUNCH_MIN_SEARCH", 1.0)
    s, _ = solve_scalable_state(p, time_limit=5, parallel=True, target_gap=0.0)
    _valid(p, s)
    note = next(n for n in s.notes if "the local search launched" in n)
    assert "after 3 stronger iterations, from their capacity walk" in note
    walked = float(re.findall(r"capacity walk \(([\d.]+)\)", note)[0])
    assert s.objective is not None and s.objective <= walked + 1e-6 * walked
    assert s.objective < base - 1.0
    assert any("local search accepted" in n and " 0 group re-plans" not in n for n in s.notes)
    monkeypatch.setattr(scalable, "LAUNCH_AFTER", 10_000)  # never fits: the search starts at once
    s, _ = solve_scalable_state(p, time_limit=3, parallel=True, target_gap=0.0)
    _valid(p, s)
    assert not any("the local search launched" in n for n in s.notes)
    assert any("local search accepted" in n and " 0 group re-plans" not in n for n in s.notes)
    assert s.objective is not None and s.objective < base - 1.0


def test_cold_start_on_two_cores_launches_the_search_late_from_the_bundles_plan(data_dir, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """On a cold start with two cores the stronger iterations run alone, their DP on two threads, until
    PIPELINED_LAUNCH_SHARE of the time; the search child then starts from the bundle's primal plan and
    moves cars; the schedule is valid and cheaper than selfish. On one core the child starts at once."""
    from solver_core.solvers import scalable
    from solver_core.solvers.selfish import solve_selfish_cheapest

    p = irish(400, seed=2)  # above MIP_MAX_CARS: no MIP over the iterations' plans in this process
    assert len(p.cars) > scalable.MIP_MAX_CARS
    base = solve_selfish_cheapest(p).objective
    assert base is not None
    s, _ = solve_scalable_state(p, time_limit=4, parallel=True, target_gap=0.0)
    _valid(p, s)
    assert s.wall_seconds < 5.0  # within its budget (a launch after the MIP had ended at 5.2 s)
    launched = [n for n in s.notes if n.startswith("the local search launched") and "two threads, from the bundle" in n]
    assert len(launched) == 1, s.notes
    assert float(launched[0].split(" s into")[0].rsplit(" ", 1)[1]) >= 0.5 * scalable.PIPELINED_LAUNCH_SHARE * 4
    moved = next(n for n in s.notes if "local search accepted" in n)
    assert " 0 group re-plans" not in moved
    assert s.objective < base - 1.0
    monkeypatch.setattr(scalable, "_cores", lambda: 1)
    one, _ = solve_scalable_state(p, time_limit=3, parallel=True, target_gap=0.0)
    _valid(p, one)
    assert not any("on two threads" in n for n in one.notes)
