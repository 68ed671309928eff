"""Price iterations on the relaxation with waiting priced per path (`lagrange.strong`): their bound is
below the exact optimum and below the Dantzig-Wolfe bound of the same relaxation (column generation,
converged), above the price iterations' bound at the same start, and the solver states it."""

from __future__ import annotations

import time

import numpy as np
import pytest

from solver_core.check import check_schedule
from solver_core.lagrange import strong
from solver_core.lagrange.colgen import refine_bound, waited_bound
from solver_core.lagrange.core import K_CHARGE, K_WAIT, VALUE_RTOL, Engine
from solver_core.lagrange.improve import evaluate
from solver_core.lagrange.strong import best_responses, strong_prices
from solver_core.problem import Car, CarState, Position
from solver_core.solvers import scalable
from tests.builders import at_node, line_network, problem
from tests.relaxation_cases import SMALL_EXACT, congested_sioux_falls, exact_optimum, selfish_engine


def test_slices_written_over_give_the_values_of_fresh_ones(data_dir) -> None:  # type: ignore[no-untyped-def]
    """`waited_values(into=...)` over slices that hold another price's values: the same car values and
    the same best responses as fresh slices (the states a pass skips are never read)."""
    eng, _ = selfish_engine(congested_sioux_falls())
    eng.lam = np.where(np.arange(eng.H)[None, :] % 3 == 0, 40.0, -5.0) * np.ones((eng.st_all.size, 1))
    old = eng.waited_values(6)
    assert old is not None
    eng.lam = eng.lam[:, ::-1].copy()
    eng.mu = eng.mu + 0.3
    fresh = eng.waited_values(6)
    reused = eng.waited_values(6, into=old[1])
    assert fresh is not None and reused is not None
    assert all(a is b for a, b in zip(reused[1], old[1], strict=True))  # written over, not allocated
    assert np.array_equal(fresh[0], reused[0])
    assert not np.array_equal(fresh[0], old[0])  # the prices did change the values
    for got, want in zip(best_responses(eng, reused[1]), best_responses(eng, fresh[1]), strict=True):
        assert np.array_equal(got, want)


def test_spare_slice_memory_gives_the_iterations_of_fresh_memory(data_dir) -> None:  # type: ignore[no-untyped-def]
    """The slices carved out of the last solve's memory, here larger than needed and full of garbage
    (-1, where the level padding must be INF), give the same bound trajectory as fresh memory; the
    memory is kept for the next solve and used again, not reallocated; a solve that finds it in use
    gets memory of its own."""
    eng, rows = selfish_engine(congested_sioux_falls())
    plan = evaluate(eng, rows, np.arange(eng.n_cars))
    scalable.init_prices_from(eng, plan)
    center = (eng.mu.copy(), eng.lam.copy())

    def run() -> list[float]:
        out = strong_prices(eng, center, time.perf_counter() + 60, lambda: plan.cost, cap=5, max_iterations=6)
        assert out.iterations == 6
        return out.history

    strong.release_slices()
    assert not strong.spare_fits(eng, 5)
    fresh = run()
    kept = strong._spare[0]
    assert kept is not None and strong.spare_fits(eng, 5)
    garbage = np.full(kept.size + 1000, -1.0, dtype=kept.dtype)
    strong._spare[0] = garbage
    assert run() == fresh
    assert strong._spare[0] is garbage  # large enough: used again
    with strong._spare_lock:  # another thread's solve holds it
        assert not strong.spare_fits(eng, 5)
        assert run() == fresh
    assert strong._spare[0] is garbage
    assert strong.spare_fits(eng, 5) and not strong.spare_fits(eng, 40)
    small = np.full(10, -1.0, dtype=kept.dtype)  # too small: dropped, every slice fresh
    strong._spare[0] = small
    assert not strong.spare_fits(eng, 5)
    assert run() == fresh
    assert strong._spare[0] is not small and strong._spare[0].size >= kept.size
    other = np.full(kept.size, -1.0, dtype=np.float64)  # another dtype: dropped as well
    strong._spare[0] = other
    assert not strong.spare_fits(eng, 5)
    assert run() == fresh
    assert strong._spare[0].dtype == kept.dtype
    strong.release_slices()
    assert strong._spare[0] is None


@pytest.mark.parametrize("case", ["congested", "edges_and_waits"])
def test_compiled_walks_match_the_python_reference(data_dir, case) -> None:  # type: ignore[no-untyped-def]
    """The kernel's walks along the slices give the same decision rows as `walk_waited`, car by car:
    at prices that make cars wait and charge, for cars that have waited (their first slice is not 0),
    cars part-way along an edge, and one whose first edge outlasts the horizon (no rows)."""
    if case == "congested":
        eng, rows = selfish_engine(congested_sioux_falls())
    else:
        net = line_network((1, 0, 1, 0), length_km=60.0)
        cars = [at_node(f"c{i}", "n0", "n3", 12.0, waited_steps=2 * i) for i in range(4)]
        cars += [Car("e1", "n3", CarState(Position.ON_EDGE, 30.0, edge=("n0", "n1"), progress_km=20.0)),
                 Car("e2", "n2", CarState(Position.ON_EDGE, 20.0, edge=("n1", "n2"), progress_km=5.0), waited_steps=4)]
        eng, rows = selfish_engine(problem(net, cars, horizon=30))
        far = problem(line_network((0, 0), length_km=300.0),
                      [Car("far", "n1", CarState(Position.ON_EDGE, 75.0, edge=("n0", "n1"), progress_km=10.0))],
                      horizon=12)
        far_eng, _ = selfish_engine(far)
        stacks = far_eng.waited_values(3)[1]
        got = best_responses(far_eng, stacks)
        assert got[2].shape[0] == 0
        assert all(np.array_equal(a, b) for a, b in zip(got, best_responses(far_eng, stacks, reference=True),
                                                         strict=True))
    plan = evaluate(eng, rows, np.arange(eng.n_cars))
    scalable.init_prices_from(eng, plan)
    rng = np.random.default_rng(3)
    waits = 0
    for trial in range(4):
        eng.lam = eng.lam + rng.normal(0.0, 3.0, eng.lam.shape) * (trial > 0)
        waited = eng.waited_values(5)
        assert waited is not None
        stacks = waited[1]
        got, want = best_responses(eng, stacks), best_responses(eng, stacks, reference=True)
        for a, b in zip(got, want, strict=True):
            assert np.array_equal(a, b)
        waits += int((got[2][:, 2] == K_WAIT).sum())
        assert (got[2][:, 2] == K_CHARGE).any()
    assert waits > 0  # some walks wait, so slices beyond the first are read


def _price_bound(eng: Engine) -> float:
    """The price iterations' bound (waiting by a shared price per group) at the engine's prices."""
    eng.backward()
    return eng.lower_bound(eng.car_values(), eng.sub_values()[0])


@pytest.mark.parametrize("make", SMALL_EXACT)
def test_both_methods_bound_the_same_relaxation_below_the_optimum(data_dir, make) -> None:  # type: ignore[no-untyped-def]
    """Column generation converged and the stronger price iterations, with waiting exact (cap = H),
    from the same start: the first is the relaxation's best bound (its master LP's value), the second
    stays below it; both below the exact optimum."""
    p = make()
    optimum = exact_optimum(p)
    eng, rows = selfish_engine(p)
    start = evaluate(eng, rows, np.arange(eng.n_cars))
    center = (eng.mu.copy(), eng.lam.copy())
    price_bound = _price_bound(eng)
    # waiting exact on every plan, so the bound at the start prices is at least the price iterations'
    at_center = waited_bound(eng, eng.H)[0]
    assert at_center >= price_bound - 1e-6 * abs(price_bound)
    cg = refine_bound(eng, [rows], center, time.perf_counter() + 60, cap=eng.H)
    assert cg.converged
    assert cg.lower >= at_center - 1e-9
    assert cg.lower <= optimum + 1e-6 * abs(optimum)
    assert cg.lp_value <= start.cost + 1e-6  # the master holds the start plan
    # LP duality: no cheaper plan left, so the bound at the master's duals is its value (or above it:
    # the bound's station counts are integers, the master's are not)
    assert cg.lower >= cg.lp_value - 5 * VALUE_RTOL * abs(cg.lp_value)
    assert cg.lp_value <= optimum + 1e-6 * abs(optimum)  # a relaxation of the exact model
    polyak = strong_prices(eng, center, time.perf_counter() + 30, lambda: start.cost, cap=eng.H, max_iterations=60,
                           method="polyak")
    assert polyak.iterations == 60
    st = strong_prices(eng, center, time.perf_counter() + 30, lambda: start.cost, cap=eng.H, max_iterations=60)
    assert 1 <= st.iterations <= 60 and st.prices is not None  # the bundle stops once its model sees no rise
    for run in (polyak, st):
        assert run.lower >= at_center  # the first iteration is at the centre
        assert run.lower <= cg.lp_value + 5 * VALUE_RTOL * abs(cg.lp_value)
    # the bundle's cutting-plane model climbs to the relaxation's best bound, Polyak steps not as far
    assert st.lower >= polyak.lower - 1e-6 * abs(polyak.lower)  # equal where both reach the best
    assert st.lower >= cg.lp_value - 3e-3 * abs(cg.lp_value)  # measured: 0.21 % below on tight_line
    # the engine is left at the best prices: the bound there is the one returned
    assert waited_bound(eng, eng.H)[0] == pytest.approx(st.lower, rel=1e-9)


def test_iterations_lift_the_bound_above_the_price_iterations(data_dir) -> None:  # type: ignore[no-untyped-def]
    """On a congested case, 30 iterations lift the bound well above its value at their start (measured:
    808.3 against 793.3; the price iterations' bound at that start is 785.2)."""
    p = congested_sioux_falls()
    eng, rows = selfish_engine(p)
    plan = evaluate(eng, rows, np.arange(eng.n_cars))
    scalable.init_prices_from(eng, plan)
    center = (eng.mu.copy(), eng.lam.copy())
    at_center = waited_bound(eng, 8)[0]
    st = strong_prices(eng, center, time.perf_counter() + 60, lambda: plan.cost, cap=8, max_iterations=30)
    assert st.iterations == 30
    assert st.lower > at_center + 5.0


def test_on_slices_stops_the_iterations_by_returning_true(data_dir) -> None:  # type: ignore[no-untyped-def]
    """`on_slices` is shown every iteration's slices; returning True (a plan made along them at the
    target) ends the iterations after that one, other values do not."""
    p = congested_sioux_falls()
    eng, rows = selfish_engine(p)
    plan = evaluate(eng, rows, np.arange(eng.n_cars))
    scalable.init_prices_from(eng, plan)
    center = (eng.mu.copy(), eng.lam.copy())
    seen: list[int] = []

    def stop_at_third(stacks: list[np.ndarray]) -> object:
        seen.append(len(stacks))
        return True if len(seen) == 3 else None

    st = strong_prices(eng, center, time.perf_counter() + 60, lambda: plan.cost, cap=4, max_iterations=10,
                       on_slices=stop_at_third)
    assert st.iterations == 3 and len(seen) == 3
    st = strong_prices(eng, center, time.perf_counter() + 60, lambda: plan.cost, cap=4, max_iterations=5,
                       on_slices=lambda stacks: 1)
    assert st.iterations == 5  # only True stops them


def test_solver_states_the_stronger_bound_and_chooses_among_their_plans(data_dir) -> None:  # type: ignore[no-untyped-def]
    p = congested_sioux_falls()
    # a target it cannot meet (the bound's float32 margin keeps the gap above 0), so that the MIP runs:
    # at 1e-4 the bound met it before the MIP in 1 solve of 4 (0.0091 %)
    s = scalable.solve_scalable(p, time_limit=6, target_gap=0.0)
    # up to MIP_MAX_CARS cars, a MIP over the plans the iterations generated
    mip = next(n for n in s.notes if n.startswith("best choice of their"))
    chosen = float(mip.split(" plans: ")[1].split(" ")[0])
    served = int(s.notes[0].split(" over ")[1].split(" ")[0])
    assert int(mip.split("best choice of their ")[1].split(" ")[0]) > 2 * served  # more than the start plans
    assert s.objective is not None and s.objective <= chosen + 0.01  # the note rounds to cents
    # the iterations' plans reached the search (in its child process where fork is available)
    search = next(n for n in s.notes if "choices among" in n)
    assert int(search.split("choices among ")[1].split(" ")[0]) > served
    note = next(n for n in s.notes if n.startswith("price iterations with waiting priced per path"))
    strong = float(note.split(" bound ")[1].split(" ")[0])
    weak = float(note.split("(price iterations ")[1].split(")")[0])
    iterations = int(note.split("waited steps): ")[1].split(",")[0])
    assert iterations >= 3
    assert s.bound is not None and s.objective is not None and s.bound <= s.objective
    assert not check_schedule(p, s)
    final = [float(n.split(" bound ")[1]) for n in s.notes if n.startswith("their best prices with waiting exact")]
    assert s.bound == pytest.approx(max([strong, weak, *final]), abs=0.01)
    assert strong > weak + 2.0  # on this congested case (measured: 811.2-811.4 against 802.4)


def test_queue_prices_are_the_waiting_a_plug_step_spares_the_queue(data_dir, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """`tight_line`'s selfish plan: three cars at the one single-plug station, which is full for steps
    0-14; cars 1 and 2 (5 and 10 waited steps in all) wait in steps 0-4, car 2 alone in 5-9, so the
    busy period is steps 0-9. A plug-step more in steps 0-4 lets both start a step sooner, in 5-9 car
    2 alone: each saves its last waiting step, w(2W - 1) at min(W, QUEUE_WAITS) waited steps. At 2:
    0.3 + 0.3 = 0.6, then 0.3; at their own waits (QUEUE_WAITS 100): 0.9 + 1.9 = 2.8, then 1.9; 0
    outside the busy period. The start prices add them to the station deviation's +-C."""
    from tests.relaxation_cases import tight_line

    eng, rows = selfish_engine(tight_line())
    plan = evaluate(eng, rows, np.arange(eng.n_cars))
    assert eng.w_wait == pytest.approx(0.1) and eng.S_all.tolist() == [1]
    assert sorted(plan.W.tolist()) == [0, 5, 10]
    assert plan.U[0, :15].tolist() == [1] * 15 and not plan.U[0, 15:].any()
    for waits, first, then in ((2, 0.6, 0.3), (100, 2.8, 1.9)):
        monkeypatch.setattr(scalable, "QUEUE_WAITS", waits)
        want = np.zeros((1, eng.H))
        want[0, :5], want[0, 5:10] = first, then
        assert np.allclose(scalable.queue_prices(eng, plan), want)
    scalable.init_prices_from(eng, plan)
    target = eng.rho * eng.S_all[:, None]
    deviation = np.where(target < plan.U, eng.C, np.where(target > plan.U, -eng.C, 0.0))
    assert np.allclose(eng.lam, deviation + want)


def test_cold_stronger_iterations_start_from_the_selfish_plans_queue_prices(data_dir, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """On a cold start the stronger iterations start from the selfish plan's start prices, its queue
    prices included (recomputed here), not from the cheaper iterations' best; the schedule is valid."""
    from solver_core.lagrange.improve import plan_rows
    from solver_core.scenarios import irish
    from solver_core.solvers.selfish import start_plans

    seen: list[tuple[Engine, np.ndarray, np.ndarray]] = []
    real = scalable.strong_prices

    def spy(eng, center, *args, **kw):  # type: ignore[no-untyped-def]
        seen.append((eng, center[0].copy(), center[1].copy()))
        return real(eng, center, *args, **kw)

    monkeypatch.setattr(scalable, "strong_prices", spy)
    p = irish(400, seed=3)
    s, _ = scalable.solve_scalable_state(p, time_limit=3, target_gap=1e-4)
    assert not check_schedule(p, s)
    assert len(seen) == 1
    eng, mu, lam = seen[0]
    selfish = evaluate(eng, plan_rows(start_plans(eng.disc, eng.setups, {})[0]), np.arange(eng.n_cars))
    queued = scalable.queue_prices(eng, selfish)
    assert queued.max() > 0  # the selfish plan queues at some full station
    scalable.init_prices_from(eng, selfish)
    assert np.array_equal(mu, eng.mu) and np.array_equal(lam, eng.lam)
    # no cheaper price iterations but the first bound's, before the stronger ones or after them
    strong = [n for n in s.notes if n.startswith("price iterations with waiting priced per path")]
    assert len(strong) == 1
    ran = int(strong[0].split(": ")[1].split(",")[0])
    total = int(s.status.message.split(" after ")[1].split(" price iterations")[0])
    assert ran > 0 and total == ran + 1


def test_waited_passes_count_the_rows_the_slices_compute(data_dir) -> None:  # type: ignore[no-untyped-def]
    """`Engine.waited_passes`, the DP's cost model for the cap, is the (step, node) rows the slices
    really write, over a full pass's: counted from slices filled with a sentinel the passes overwrite
    (on a cold start, slice s skips s steps after each node's first; with cars that have waited W
    steps, the first W + 1 slices are full passes)."""
    eng, _ = selfish_engine(congested_sioux_falls())
    cap = 10

    def computed_passes() -> float:
        stacks = [np.full((cap + 1, *blk.V.shape), -7.0, dtype=eng.dtype) for blk in eng.blocks]
        assert eng.waited_values(cap, into=stacks) is not None
        written = sum(float((stack[:, : eng.H] != -7.0).any(axis=(3, 4)).sum()) for stack in stacks)
        full = sum(float((stack[0, : eng.H] != -7.0).any(axis=(2, 3)).sum()) for stack in stacks)
        return written / full * eng.waited_passes(0)

    assert len(eng.blocks) == 1 and eng.w0.max() == 0
    assert eng.waited_passes(0) == 1.0
    assert eng.waited_passes(cap) == pytest.approx(computed_passes())
    assert eng.waited_passes(cap) < cap  # the slices above the first skip rows
    eng.w0[0] = 3
    assert eng.waited_passes(3) == 4.0
    assert eng.waited_passes(cap) == pytest.approx(computed_passes())


def test_cap_follows_the_longest_wait_the_window_and_the_memory(data_dir, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    eng, rows = selfish_engine(congested_sioux_falls())
    plan = evaluate(eng, rows, np.arange(eng.n_cars))
    longest = int((eng.w0 + plan.W).max())
    assert longest + 4 < scalable.STRONG_MAX_CAP
    dual = scalable._Dual(per_iter=1e-3, per_backward=1e-3)
    eng.fresh_s_per_byte = 0.0
    # time and memory to spare: 4 waited steps above the incumbent's longest wait
    assert scalable._strong_cap(eng, dual, 100.0, plan) == longest + 4
    # no incumbent: up to the largest cap
    assert scalable._strong_cap(eng, dual, 100.0, None) == scalable.STRONG_MAX_CAP
    # a short window: the most with which STRONG_ITERATIONS iterations fit, not below STRONG_MIN_CAP
    window = 0.3
    cap = scalable._strong_cap(eng, dual, window, None)
    assert scalable.STRONG_MIN_CAP < cap < scalable.STRONG_MAX_CAP
    fits = lambda c: (scalable.STRONG_ITERATIONS * scalable._strong_cost(eng, dual, c, fresh=False)  # noqa: E731
                      + scalable._strong_cost(eng, dual, c) <= window)
    assert fits(cap) and not fits(cap + 1)
    # their DP at 0.6 of its one-thread time (two threads): more waited steps fit the same window
    faster = scalable._strong_cap(eng, dual, window, None, 0.6)
    assert cap < faster <= scalable.STRONG_MAX_CAP
    assert (scalable.STRONG_ITERATIONS * 0.6 * scalable._strong_cost(eng, dual, faster, fresh=False)
            + scalable._strong_cost(eng, dual, faster) <= window)
    assert scalable._strong_cap(eng, dual, 1e-6, None) == scalable.STRONG_MIN_CAP
    # the bound after the iterations: FINAL_EXTRA_CAP more waited steps, up to 4 above the longest wait
    extra = scalable.FINAL_EXTRA_CAP
    assert scalable._final_cap(eng, longest - 2, plan) == longest - 2 + min(extra, 6)
    assert scalable._final_cap(eng, longest + 4, plan) == longest + 4
    assert scalable._final_cap(eng, 5, None) == 5 + extra
    # memory for 3 tensors only: 2 waited steps whatever the time
    tensor = eng.tensor_bytes
    monkeypatch.setattr(scalable, "WAITED_MAX_BYTES", 3.5 * tensor)
    assert scalable._strong_cap(eng, dual, 100.0, plan) == 2
    assert scalable._final_cap(eng, 2, plan) == 2


def test_warm_bound_cap_follows_the_longest_wait_and_the_time_left(data_dir) -> None:  # type: ignore[no-untyped-def]
    """The warm start's bound at the previous prices tracks 4 waited steps above the incumbent's
    longest wait (as the stronger iterations would), fewer where its DP would take more than
    WARM_CAP_SHARE of the time left; else WAITED_BOUND_CAP within WARM_BOUND_SHARE of it, else none."""
    eng, rows = selfish_engine(congested_sioux_falls())
    plan = evaluate(eng, rows, np.arange(eng.n_cars))
    longest = int((eng.w0 + plan.W).max())
    assert scalable.WAITED_BOUND_CAP < longest < longest + 4 < scalable.STRONG_MAX_CAP
    dual = scalable._Dual(per_iter=1e-3, per_backward=1e-3)
    eng.fresh_s_per_byte = 0.0
    cost = lambda c: scalable._waited_cost(eng, dual, 0, c)  # noqa: E731
    assert scalable._warm_cap(eng, dual, 0, plan, 100.0) == longest + 4
    assert scalable._warm_cap(eng, dual, 0, None, 100.0) == scalable.STRONG_MAX_CAP
    # room in WARM_CAP_SHARE of the time left for `longest` waited steps, not more
    left = cost(longest) / scalable.WARM_CAP_SHARE * (1 + 1e-9)
    assert scalable._warm_cap(eng, dual, 0, plan, left) == longest
    # none above WAITED_BOUND_CAP fits that share, WAITED_BOUND_CAP fits WARM_BOUND_SHARE
    floor = scalable.WAITED_BOUND_CAP
    left = cost(floor) / scalable.WARM_BOUND_SHARE * (1 + 1e-9)
    assert cost(floor + 1) > scalable.WARM_CAP_SHARE * left
    assert scalable._warm_cap(eng, dual, 0, plan, left) == floor
    assert scalable._warm_cap(eng, dual, 0, plan, 0.99 * left) is None


@pytest.mark.parametrize("make", SMALL_EXACT)
def test_bound_at_their_best_prices_with_more_waited_steps_is_below_the_optimum(data_dir, make, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """With the stronger iterations held at 2 waited steps, the solver takes the bound again at their
    best prices with more waited steps priced exactly: stated in its notes, below the exact optimum,
    and the schedule's bound is the best of all it found."""
    monkeypatch.setattr(scalable, "_strong_cap", lambda eng, dual, window, plan, dp_time=1.0: 2)
    p = make()
    optimum = exact_optimum(p)
    # iterations unbounded in number (tight_line's price iterations would take all 500 first)
    s, _ = scalable.solve_scalable_state(p, time_limit=5, target_gap=1e-9, max_iterations=10**6)
    note = next(n for n in s.notes if n.startswith("their best prices with waiting exact to "))
    final_cap = int(note.split("exact to ")[1].split(" ")[0])
    final = float(note.split(" bound ")[1])
    strong_note = next(n for n in s.notes if n.startswith("price iterations with waiting priced per path"))
    strong_bound = float(strong_note.split(" bound ")[1].split(" ")[0])
    assert 2 < final_cap <= 2 + scalable.FINAL_EXTRA_CAP
    assert final <= optimum + 1e-6 * abs(optimum)
    assert s.bound is not None and s.bound >= max(final, strong_bound) - 0.01  # the best it found
    assert not check_schedule(p, s)


def test_solver_says_why_it_did_not_run_them(data_dir, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setattr(scalable, "STRONG_MIN_ITERATIONS", 10**6)
    p = congested_sioux_falls()
    s = scalable.solve_scalable(p, time_limit=2, target_gap=1e-4)
    assert not any(n.startswith("price iterations with waiting priced per path") for n in s.notes)
    assert any(n.startswith("no price iterations with waiting priced per path") and "would not fit" in n
               for n in s.notes)
    assert s.bound is not None and s.objective is not None and s.bound <= s.objective
    assert not check_schedule(p, s)


def _waiting_engine() -> Engine:
    """The congested Sioux Falls case at station prices that make cars wait (every third step dear)."""
    eng, _ = selfish_engine(congested_sioux_falls())
    eng.lam = np.where(np.arange(eng.H)[None, :] % 3 == 0, 40.0, -5.0) * np.ones((eng.st_all.size, 1))
    return eng


def _tails(eng: Engine, prices: np.ndarray) -> list[np.ndarray]:
    """Flat tail prices (every block's groups in turn) as the engine takes them, per block."""
    return np.split(prices, np.cumsum([blk.G for blk in eng.blocks])[:-1])


def test_tail_deficit_is_the_largest_overcharge_over_every_wait_count(data_dir) -> None:  # type: ignore[no-untyped-def]
    """`Engine.tail_deficits` against brute force: for each car, the most that m waits from the last
    slice at the group's tail price can cost above their true increments, over m = 0..the steps left."""
    eng = _waiting_engine()
    cap, w = 2, eng.w_wait
    rng = np.random.default_rng(5)
    eng.w0 = rng.integers(0, 5, eng.n_cars)  # some cars enter the horizon past the cap already
    for scale in (0.5, 1.0, 3.0, 10.0):
        tail = _tails(eng, scale * w * (2 * cap + 1) * rng.uniform(0.5, 1.5, sum(b.G for b in eng.blocks)))
        k, m = eng.tail_deficits(cap, tail)
        for c in range(eng.n_cars):
            p = float(tail[eng.block_of[c]][eng.group_of[c]])
            s0 = max(int(eng.w0[c]), cap)
            # the waits left once in slice cap: the steps left less the cap - W0 waits that lead there
            left = max(0, eng.H - int(eng.start_step[c]) - max(0, cap - int(eng.w0[c])))
            over = [j * p - w * ((s0 + j) ** 2 - s0**2) for j in range(left + 1)]
            assert k[c] == pytest.approx(max(over), abs=1e-9)
            assert over[int(m[c])] == pytest.approx(k[c], abs=1e-9)


def test_tail_priced_values_stay_below_each_cars_exact_value(data_dir) -> None:  # type: ignore[no-untyped-def]
    """With a price of its own for the last slice's waits, each car's value (less its deficit) is at
    most its value with waiting exact (cap = H), for tail prices below, at and far above the cap's
    increment, cars that start with fewer waited steps than the cap and more; at the cap's increment
    it is the value without tail prices."""
    eng = _waiting_engine()
    cap = 2
    eng.w0 = np.random.default_rng(7).integers(0, 5, eng.n_cars)  # some cars start past the cap
    exact = eng.waited_values(eng.H, keep=False)
    plain = eng.waited_values(cap, keep=False)
    assert exact is not None and plain is not None
    assert (plain[0] < exact[0] - 1e-3).any()  # the cap binds for some car
    G = sum(b.G for b in eng.blocks)
    at_cap = eng.waited_values(cap, keep=False, tail=_tails(eng, np.full(G, eng.w_wait * (2 * cap + 1))))
    assert at_cap is not None and np.array_equal(at_cap[0], plain[0])
    rng = np.random.default_rng(2)
    lifted = 0
    for scale in (0.3, 2.0, 5.0, 40.0):
        tail = _tails(eng, scale * eng.w_wait * (2 * cap + 1) * rng.uniform(0.8, 1.2, G))
        got = eng.waited_values(cap, keep=False, tail=tail)
        assert got is not None
        assert (got[0] <= exact[0] + VALUE_RTOL * np.abs(exact[0]) + 1e-6).all()
        lifted += int((got[0] > plain[0] + 1e-3).sum())
    assert lifted > 0  # some tail price lifts some car's value above the cap's


def test_tail_step_moves_towards_the_price_the_long_waits_call_for(data_dir, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """`tail_step` at full damping: the price at which each group's continuous deficit maximisers wait
    from the last slice as often as its best responses do (so, for one car, 2w(s0 + m)); at the
    cap's increment where no car waits that long, and never below it."""
    eng = _waiting_engine()
    cap, w = 2, eng.w_wait
    floor = w * (2 * cap + 1)
    got = eng.waited_values(cap)
    assert got is not None
    rows = best_responses(eng, got[1])[2]
    W = np.bincount(rows[rows[:, 2] == K_WAIT, 0], minlength=eng.n_cars)
    s0 = np.maximum(eng.w0, cap)
    taken = np.maximum(0, eng.w0 + W - s0)
    assert taken.sum() > 0  # some cars wait past the cap
    for damp in (1.0, 0.5):
        monkeypatch.setattr(strong, "TAIL_DAMP", damp)
        start = [np.full(blk.G, 3 * floor) for blk in eng.blocks]
        moved = strong.tail_step(eng, cap, start, rows)
        assert all((m >= floor - 1e-12).all() for m in moved)
        if damp == 1.0:
            full = moved
        else:
            for m, st, f in zip(moved, start, full, strict=True):
                assert np.allclose(m, np.maximum(floor, 0.5 * (st + f)))
    left = np.maximum(0, eng.H - eng.start_step - np.maximum(0, cap - eng.w0))
    singles = 0
    for b, blk in enumerate(eng.blocks):
        for g in range(blk.G):
            cars = np.flatnonzero((eng.block_of == b) & (eng.group_of == g))
            want = taken[cars].sum()
            if want == 0:
                assert full[b][g] == pytest.approx(floor)
                continue
            reached = np.clip(full[b][g] / (2 * w) - s0[cars], 0, left[cars]).sum()
            assert reached == pytest.approx(want, rel=1e-6)
            if cars.size == 1 and want < left[cars[0]]:
                singles += 1
                assert full[b][g] == pytest.approx(2 * w * (s0[cars[0]] + want), rel=1e-6)
    assert singles > 0  # the one-car closed form was checked


@pytest.mark.parametrize("make", SMALL_EXACT)
def test_tail_priced_iterations_bound_below_the_optimum(data_dir, make, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The stronger iterations with tail prices at a small cap (2 waited steps) still bound the exact
    optimum from below and, on these cases, end no lower than without them (30 iterations: tight_line
    130.15 against 128.56; the other case 248.00 both, its cars not waiting past the cap; congested
    Sioux Falls, not run here, 806.1 against 802.0)."""
    p = make()
    optimum = exact_optimum(p)
    eng, rows = selfish_engine(p)
    start = evaluate(eng, rows, np.arange(eng.n_cars))
    center = (eng.mu.copy(), eng.lam.copy())
    runs = {}
    for tail in (False, True):
        monkeypatch.setattr(strong, "TAIL_PRICES", tail)
        runs[tail] = strong_prices(eng, center, time.perf_counter() + 30, lambda: start.cost, cap=2,
                                   max_iterations=30)
    assert runs[True].lower <= optimum + 1e-6 * abs(optimum)
    assert runs[True].lower >= runs[False].lower - 1e-9 * abs(runs[False].lower)


def test_compiled_walks_with_tail_prices_match_the_python_reference(data_dir) -> None:  # type: ignore[no-untyped-def]
    """With tail prices the kernel's walks and `walk_waited` price a wait from the last slice alike,
    so their decision rows agree; the prices change the walks (fewer long waits at dear tails)."""
    eng = _waiting_engine()
    cap = 2
    G = sum(b.G for b in eng.blocks)
    waits = []
    for scale in (1.0, 6.0):
        tail = _tails(eng, np.full(G, scale * eng.w_wait * (2 * cap + 1)))
        got = eng.waited_values(cap, tail=tail)
        assert got is not None
        rows = best_responses(eng, got[1], tail=tail)
        for a, b in zip(rows, best_responses(eng, got[1], tail=tail, reference=True), strict=True):
            assert np.array_equal(a, b)
        waits.append(int((rows[2][:, 2] == K_WAIT).sum()))
    assert waits[1] < waits[0]


def test_capacity_walk_gives_a_valid_plan_where_the_relaxation_overfills_stations(data_dir) -> None:  # type: ignore[no-untyped-def]
    """`waited.capacity_walk` at prices whose best responses charge more cars at a station than it
    has plugs: the plan keeps every station within capacity, prices to the cost the schedule built
    from it states, and passes the plan checker."""
    from solver_core.lagrange.assemble import car_paths
    from solver_core.lagrange.waited import capacity_walk
    from solver_core.plan import assemble_schedule
    from solver_core.schedule import Status, TerminationCondition
    from solver_core.solvers.common import split_cars

    p = congested_sioux_falls()
    eng, _ = selfish_engine(p)
    eng.lam = np.full_like(eng.lam, -20.0)  # plugs look cheap everywhere: the relaxation crowds them
    cap = 3
    got = eng.waited_values(cap)
    assert got is not None
    over = best_responses(eng, got[1])[1] - eng.S_all[:, None]
    assert over.max() > 0
    rows = capacity_walk(eng, got[1])
    plan = evaluate(eng, rows, np.arange(eng.n_cars))
    assert (plan.U - eng.S_all[:, None]).max() <= 0
    assert set(rows[:, 0].tolist()) == set(range(eng.n_cars))  # every car has a plan
    _, unserved = split_cars(eng.disc)
    s = assemble_schedule(eng.disc, car_paths(eng, plan), unserved, solver="test",
                          status=Status(TerminationCondition.FEASIBLE, "capacity walk"), objective=None, bound=None,
                          wall_seconds=0.0, notes=[])
    assert check_schedule(p, s) == []
    assert s.objective == pytest.approx(plan.cost, rel=1e-9)


def test_touching_the_slices_leaves_them_as_the_spare(data_dir) -> None:  # type: ignore[no-untyped-def]
    """`touch_slices` leaves spare memory that holds those slices (a later `slice_stacks` uses it)."""
    eng, _ = selfish_engine(congested_sioux_falls())
    strong.release_slices()
    assert not strong.spare_fits(eng, 3)
    strong.touch_slices(eng, 3)
    kept = strong._spare[0]
    assert kept is not None and strong.spare_fits(eng, 3) and not strong.spare_fits(eng, 30)
    with strong.slice_stacks(eng, 2) as stacks:
        assert all(np.isinf(s).all() for s in stacks)
    assert strong._spare[0] is kept  # used again, not reallocated
    strong.release_slices()


def test_capacity_walk_at_other_prices_walks_their_slices_and_keeps_the_engines(data_dir) -> None:  # type: ignore[no-untyped-def]
    """`waited.capacity_walk_at` gives the walk along slices computed at the prices it is handed (the
    same rows as `capacity_walk` on slices made at those prices directly), writes them into the
    slices it is given, and leaves the engine's own prices as they were."""
    from solver_core.lagrange.waited import capacity_walk, capacity_walk_at

    p = congested_sioux_falls()
    eng, _ = selfish_engine(p)
    cap = 3
    mine = eng.mu.copy(), eng.lam.copy()
    other = eng.mu.copy(), np.full_like(eng.lam, -20.0)  # plugs cheap everywhere: another walk
    got = eng.waited_values(cap)
    assert got is not None
    at_mine = capacity_walk(eng, got[1])
    stacks = [s.copy() for s in got[1]]
    walked = capacity_walk_at(eng, stacks, other)
    assert np.array_equal(eng.mu, mine[0]) and np.array_equal(eng.lam, mine[1])
    eng.mu, eng.lam = other[0].copy(), other[1].copy()
    there = eng.waited_values(cap)
    assert there is not None
    assert np.array_equal(walked, capacity_walk(eng, there[1]))
    assert not np.array_equal(walked, at_mine)  # the prices handed in were used
    assert all(np.array_equal(a, b) for a, b in zip(stacks, there[1], strict=True))
    plan = evaluate(eng, walked, np.arange(eng.n_cars))
    assert (plan.U - eng.S_all[:, None]).max() <= 0
