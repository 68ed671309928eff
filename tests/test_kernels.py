"""The compiled backward pass against the numpy reference: the same value tensors, bit for bit."""

from __future__ import annotations

import dataclasses
import time
from collections import Counter

import numpy as np
import pytest

from solver_core.discretise import Discretisation
from solver_core.lagrange import core
from solver_core.lagrange.core import Engine
from solver_core.problem import Problem
from solver_core.rhc import advance
from solver_core.scenarios import VEHICLE_MIX, irish, sioux_falls
from solver_core.solvers.common import split_cars
from solver_core.solvers.scalable import solve_scalable


def _engine(p: Problem, dtype: type, seed: int) -> Engine:
    disc = Discretisation(p)
    setups, _ = split_cars(disc)
    eng = Engine(disc, setups, dtype=dtype)
    rng = np.random.default_rng(seed)  # prices away from their start, some station-steps closed
    eng.mu = eng.mu + rng.random(eng.mu.shape)
    eng.lam = 3.0 * rng.random(eng.lam.shape)
    eng.lam[rng.random(eng.lam.shape) < 0.05] = np.inf
    eng.pi = [p_ + rng.random(p_.shape) for p_ in eng.pi]
    return eng


def _tensors(eng: Engine) -> list[np.ndarray]:
    return [blk.V.copy() for blk in eng.blocks]


def _computed(eng: Engine, blk, first_step: np.ndarray) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Where a pass over `blk` writes, by (k, n, padded level): its live states from each node's
    `first_step` on, and the horizon's layer (set by the caller)."""
    m = np.zeros(blk.V.shape[:3], dtype=bool)
    after = (np.arange(eng.H)[:, None] >= first_step[None, :])[:, :, None]
    m[: eng.H, :, blk.P: blk.P + blk.L1] = blk.live & after
    m[eng.H, :, blk.P: blk.P + blk.L1] = True
    return m


def _mid_run(data_dir) -> Problem:  # type: ignore[no-untyped-def]
    """Cars part-way through: on edges, having waited, some already charged (after 6 committed steps)."""
    p = sioux_falls(40, seed=2, chargers=1, departure_window_min=10)
    return advance(p, solve_scalable(p, time_limit=3), steps=6)


def _one_group(data_dir) -> Problem:  # type: ignore[no-untyped-def]
    """The cars of the most common destination of an Irish scenario: one block of one group, the
    local search's batches, which `kernels.backward_one_group` computes."""
    p = irish(300, seed=4)
    dests = Counter(c.destination for c in p.cars)
    return dataclasses.replace(p, cars=tuple(c for c in p.cars if c.destination == dests.most_common(1)[0][0]))


def _irish_mix(data_dir) -> Problem:  # type: ignore[no-untyped-def]
    """Cars of three vehicle types: three blocks of a few groups each."""
    return irish(60, seed=4, vehicles=VEHICLE_MIX)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize(("make", "slabs"), [(_irish_mix, True), (_irish_mix, False), (_mid_run, True),
                                             (_mid_run, False), (_one_group, True)],
                         ids=["irish-mix-slabs", "irish-mix-levels", "sioux-mid-run-slabs", "sioux-mid-run-levels",
                              "irish-one-group"])
def test_kernel_matches_numpy_reference(data_dir, make, dtype, slabs, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    p = make(data_dir)
    eng = _engine(p, dtype, seed=1)
    if make is _one_group:  # the kernel for one group runs, with cars at several start levels
        assert [blk.V.shape[3] for blk in eng.blocks] == [1] and np.unique(eng.start_level).size > 1
    elif slabs:  # blocks of a few groups take the pass over slabs of levels x groups (`backward_slabs`)
        assert all(1 < blk.G <= core.SLAB_MAX_GROUPS for blk in eng.blocks)
    else:  # the pass level by level (`backward_layers`), which blocks of more groups take
        monkeypatch.setattr(core, "SLAB_MAX_GROUPS", 0)
    eng.backward(reference=True)
    ref = _tensors(eng)
    ref_values = eng.car_values()
    ref_plan = eng.simulate(capacity=True, record=True)
    for blk in eng.blocks:
        blk.V[:] = -1.0  # the kernel must write every state a car can be in
        blk.V[:, :, : blk.P] = np.inf
        blk.V[:, :, blk.P + blk.L1:] = np.inf
    eng.backward()
    got = _tensors(eng)
    # the states no car can reach (before the node's first step, or not live) are skipped (left at -1),
    # the rest agree
    reachable = [_computed(eng, blk, eng.first_step) for blk in eng.blocks]
    after_first = np.arange(eng.H)[:, None] >= eng.first_step[None, :]
    assert all(0 < m[: eng.H].sum() < after_first.sum() * blk.L1
               for m, blk in zip(reachable, eng.blocks, strict=True))
    assert any(np.isfinite(r[m]).sum() > 0 for r, m in zip(ref, reachable, strict=True))
    for r, g, m, blk in zip(ref, got, reachable, eng.blocks, strict=True):
        np.testing.assert_array_equal(r[m], g[m])
        assert (g[: eng.H][~m[: eng.H]] == -1.0).any()
        # no state a car cannot be in is written, beside live ones either
        assert (g[: eng.H, :, blk.P: blk.P + blk.L1][~blk.live] == -1.0).all()
    if make is _one_group:  # some (step, node) has a level that is not live between two live ones
        span = [np.flatnonzero(row) for row in eng.blocks[0].live.reshape(-1, eng.blocks[0].L1)]
        assert any(lv.size and lv.size < lv[-1] - lv[0] + 1 for lv in span)
    # so the cars' values (the bound) and their walks (the plans) are the same: no pass and no walk
    # read a skipped state
    np.testing.assert_array_equal(eng.car_values(), ref_values)
    plan = eng.simulate(capacity=True, record=True)
    assert plan.cost == ref_plan.cost
    # the waited-steps tensors (waiting priced by slice, into the next slice); a third of the cars
    # have waited 2 steps already and start in that slice
    eng.w0[::3] = 2
    ref_waited = eng.waited_values(3, reference=True)
    got_waited = eng.waited_values(3)
    assert ref_waited is not None and got_waited is not None
    ref_w, got_w = ref_waited[1], got_waited[1]
    for b, (rs, gs) in enumerate(zip(ref_w, got_w, strict=True)):
        waited = int(eng.w0[eng._cars_of_block[b]].max(initial=0))  # the most any car had waited
        for s, (r, g) in enumerate(zip(rs, gs, strict=True)):
            # slice s: s - waited waits at least after the start
            in_slice = _computed(eng, eng.blocks[b], np.minimum(eng.first_step + max(0, s - waited), eng.H))
            if s > waited:
                assert in_slice.sum() < reachable[b].sum()  # these slices skip more
                skipped = reachable[b] & ~in_slice  # not computed: INF in fresh slices
                assert not np.array_equal(r[skipped], g[skipped])
            np.testing.assert_array_equal(r[in_slice], g[in_slice])
        assert not np.array_equal(rs[0], rs[3])  # the slices differ: waiting is priced per slice
    # each car's value is read off the slice of the steps it has waited, and the same from two
    # slice buffers used in turn
    expect = eng.entry_cost(eng.mu)
    for b in range(len(eng.blocks)):
        cs = eng._cars_of_block[b]
        s0 = np.minimum(eng.w0[cs], 3)
        for s in np.unique(s0).tolist():
            expect[cs[s0 == s]] += eng.start_values(b, cs[s0 == s], got_w[b][s])
    np.testing.assert_array_equal(got_waited[0], expect)
    from_zero = eng.entry_cost(eng.mu) + np.concatenate(
        [eng.start_values(b, eng._cars_of_block[b], got_w[b][0]) for b in range(len(eng.blocks))])[
        np.argsort(np.concatenate(eng._cars_of_block))]
    assert not np.array_equal(from_zero, expect)  # the cars that waited read another slice
    two = eng.waited_values(3, keep=False)
    assert two is not None and two[1] == []
    np.testing.assert_array_equal(two[0], expect)
    # the second tensor given (INF-filled, then holding another call's slices): the same values
    scratch = [np.full(blk.V.shape, np.inf, dtype=eng.dtype) for blk in eng.blocks]
    for cap in (5, 3):
        given = eng.waited_values(cap, keep=False, scratch=scratch)
        assert given is not None
    np.testing.assert_array_equal(given[0], expect)
    assert eng.waited_values(3, keep=False, deadline=0.0) is None  # past its deadline after the first pass


def test_waited_values_judge_the_deadline_by_the_passes_mean_time(data_dir, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The waited-steps DP gives up only where the passes left, at the mean time of those so far,
    would end past its deadline: one slow pass among fast ones does not abandon it (by the last pass's
    time alone, one slow pass of 16 had abandoned a bound with time enough left); passes that are slow
    throughout do."""
    import solver_core.lagrange.core as core_module

    eng = _engine(irish(40, seed=2), np.float32, seed=1)
    assert len(eng.blocks) == 1
    cap = 7  # 8 passes

    class Clock:
        """Each pass (two readings: its start, its end) takes the next of `lengths` seconds."""

        def __init__(self, lengths: list[float]) -> None:
            self.readings, t = [], 0.0
            for d in lengths:
                self.readings += [t, t + d]
                t += d

        def perf_counter(self) -> float:
            return self.readings.pop(0)

    monkeypatch.setattr(core_module, "time", Clock([1.0, 1.0, 4.0] + [1.0] * 5))
    # after the third pass: 6 s gone, 5 left at the mean 2 s: 16 <= 16.5 (at the last pass's 4 s: 26)
    assert eng.waited_values(cap, keep=False, deadline=16.5) is not None
    monkeypatch.setattr(core_module, "time", Clock([4.0] * 8))
    assert eng.waited_values(cap, keep=False, deadline=16.5) is None  # 4 + 7 x 4 = 32 > 16.5


def test_first_steps_are_the_fewest_driving_steps(data_dir) -> None:  # type: ignore[no-untyped-def]
    """An engine over one car: its start node from its start step, each other node no earlier than
    the car can drive there (checked against networkx's shortest paths over the step counts)."""
    import networkx as nx

    p = irish(30, seed=5)
    disc = Discretisation(p)
    setups, _ = split_cars(disc)
    s = next(x for x in setups if x.entry_edge is None and x.start_step > 0)
    eng = Engine(disc, [s])
    g = nx.DiGraph()
    for e, (a, b) in enumerate(zip(disc.edge_tail.tolist(), disc.edge_head.tolist(), strict=True)):
        w = int(disc.edge_steps[e])
        if not g.has_edge(a, b) or g[a][b]["w"] > w:
            g.add_edge(a, b, w=w)
    dist = nx.single_source_dijkstra_path_length(g, s.start_node, weight="w")
    for n in range(eng.N):
        want = min(s.start_step + dist[n], eng.H) if n in dist else eng.H
        assert eng.first_step[n] == want


@pytest.mark.parametrize("make", [lambda d: irish(300, seed=4), _mid_run], ids=["irish-300", "sioux-mid-run"])
def test_forward_walk_matches_numpy_reference(data_dir, make) -> None:  # type: ignore[no-untyped-def]
    """The compiled forward walk of a one-vehicle-type engine against the numpy simulation, in every
    mode the solver uses: best responses, capacity-safe walks (ties by priority), waiting at its true
    increment, plugs taken by cars outside the engine; the same decisions in the same order, the same
    counts and the same costs, bit for bit."""
    from solver_core.lagrange.improve import plan_rows

    p = make(data_dir)
    eng = _engine(p, np.float32, seed=2)
    assert len(eng.blocks) == 1  # the kernel's case (several vehicle types walk in numpy)
    eng.backward()
    rng = np.random.default_rng(3)
    used = rng.integers(0, 2, size=eng.lam.shape)
    modes = [dict(capacity=False), dict(capacity=True), dict(capacity=True, true_wait=True),
             dict(capacity=True, true_wait=True, used=used), dict(capacity=True, priority=rng.permutation(eng.n_cars))]
    plans = []
    for kw in modes:
        ref = eng.simulate(record=True, reference=True, **kw)
        got = eng.simulate(record=True, **kw)
        np.testing.assert_array_equal(plan_rows(got), plan_rows(ref))
        for name in ("sep", "v", "U", "W"):
            np.testing.assert_array_equal(getattr(got, name), getattr(ref, name))
        assert got.cost == ref.cost
        plans.append(plan_rows(got))
    # the modes are exercised, not all alike: capacity denies plugs, others' plugs deny more
    assert not np.array_equal(plans[0], plans[1]) and not np.array_equal(plans[2], plans[3])
    assert eng.simulate(capacity=True).decisions == []  # unrecorded unless asked


def test_priced_drive_costs_sum_mu_over_each_arcs_steps(data_dir) -> None:  # type: ignore[no-untyped-def]
    """DC[e, k] = the unpriced cost plus mu[e, j] for every step j of the arc inside the horizon,
    against a loop over arcs; the unpriced part is not changed by pricing."""
    p = irish(40, seed=2)
    eng = _engine(p, np.float32, seed=1)
    mu = np.random.default_rng(3).random(eng.mu.shape)
    base = eng.drive_costs(None).copy()
    priced = eng.drive_costs(mu)
    want = base.copy()
    for e in range(eng.E):
        for k in range(eng.H):
            want[e, k] += mu[e, k: min(k + int(eng.tau[e]), eng.H)].sum()
    np.testing.assert_allclose(priced, want, rtol=1e-12, atol=1e-9)
    # the compiled sums are numpy's cumulative sum, gathered at each arc's end, bit for bit
    ends = np.minimum(np.arange(eng.H)[None, :] + eng.tau[:, None], eng.H)
    cs = np.zeros((eng.E, eng.H + 1))
    np.cumsum(mu, axis=1, out=cs[:, 1:])
    assert np.array_equal(priced, base + np.take_along_axis(cs, ends, axis=1) - cs[:, : eng.H])
    assert np.array_equal(eng.drive_costs(None), base)
    assert (eng.tau > 1).any() and not np.array_equal(priced, base)


def test_padded_groups_change_no_value_and_no_plan(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Blocks padded to whole vector lanes (`core.PAD_FROM`, `core.GROUP_LANES`, copies of the last group with no cars)
    give every car the same value, the same bound and the same plans, shared and waited-steps DP
    alike, as the unpadded engine."""
    from solver_core.lagrange import core
    from solver_core.lagrange.strong import best_responses
    from tests.relaxation_cases import congested_sioux_falls, selfish_engine

    p = congested_sioux_falls()
    padded, _ = selfish_engine(p)
    monkeypatch.setattr(core, "PAD_FROM", 10**6)
    plain, _ = selfish_engine(p)
    assert [b.real for b in padded.blocks] == [b.G for b in plain.blocks]
    assert any(b.real < b.G for b in padded.blocks) and all(b.G % core.GROUP_LANES == 0 for b in padded.blocks)
    for eng in (padded, plain):
        eng.lam = np.where(np.arange(eng.H)[None, :] % 4 == 0, 30.0, -4.0) * np.ones((eng.st_all.size, 1))
        eng.mu = eng.mu + 0.2
        eng.backward()
    assert np.array_equal(padded.car_values(), plain.car_values())
    sub_a, sub_b = padded.sub_values()[0], plain.sub_values()[0]
    assert padded.lower_bound(padded.car_values(), sub_a) == plain.lower_bound(plain.car_values(), sub_b)
    wa, wb = padded.waited_values(5), plain.waited_values(5)
    assert wa is not None and wb is not None and np.array_equal(wa[0], wb[0])
    for got, want in zip(best_responses(padded, wa[1]), best_responses(plain, wb[1]), strict=True):
        assert np.array_equal(got, want)


@pytest.mark.parametrize("make", [lambda d: irish(60, seed=4, vehicles=VEHICLE_MIX), _mid_run],
                         ids=["irish-mix", "sioux-mid-run"])
def test_live_states_by_bits_and_by_level_agree(data_dir, make) -> None:  # type: ignore[no-untyped-def]
    """The bitwise live states (one word per node and step) are those of the state-by-state walk; every
    car's start is live, and no live state comes before its node's first step."""
    from solver_core.lagrange.kernels import live_states_by_bits, live_states_by_level

    eng = _engine(make(data_dir), np.float32, seed=1)
    after_first = np.arange(eng.H)[:, None] >= eng.first_step[None, :]
    for b, blk in enumerate(eng.blocks):
        cs = eng._cars_of_block[b]
        args = (eng.start_step[cs], eng.start_node[cs], eng.start_level[cs], eng.ch_row, blk.gain, blk.Dmax,
                eng.out_pad, eng.tau, eng.head, blk.cons, eng.H, eng.N, blk.L1)
        bits, levels = live_states_by_bits(*args), live_states_by_level(*args)
        np.testing.assert_array_equal(bits, levels)
        assert np.array_equal(blk.live, bits) and 0 < bits.sum() < bits.size
        inside = eng.start_step[cs] < eng.H
        assert bits[eng.start_step[cs][inside], eng.start_node[cs][inside], eng.start_level[cs][inside]].all()
        assert not (bits & ~after_first[:, :, None]).any()


def test_engines_leave_the_shared_network_arrays_as_made(data_dir) -> None:  # type: ignore[no-untyped-def]
    """Every engine on a discretisation shares its network arrays (`Discretisation.engine_network`):
    passes, walks and the local search's batch engines write none of them."""
    from solver_core.lagrange.core import NetworkArrays
    from solver_core.lagrange.improve import evaluate, improve, plan_rows

    p = irish(120, seed=3)
    disc = Discretisation(p)
    setups, _ = split_cars(disc)
    eng = Engine(disc, setups)
    eng.backward()
    plan = eng.simulate(capacity=True, record=True)
    improve(eng, evaluate(eng, plan_rows(plan), np.arange(eng.n_cars)), time.perf_counter() + 1.0, by_station=True)
    shared = disc.engine_network
    assert shared is not None and eng.st_row is shared.st_row
    fresh = NetworkArrays.of(disc)
    for field in dataclasses.fields(NetworkArrays):
        np.testing.assert_array_equal(getattr(shared, field.name), getattr(fresh, field.name), err_msg=field.name)


@pytest.mark.parametrize("make", [lambda d: irish(200, seed=3), _mid_run], ids=["irish", "sioux-mid-run"])
def test_compiled_evaluation_matches_numpy(data_dir, make) -> None:  # type: ignore[no-untyped-def]
    """`improve.evaluate` by the compiled kernel and by numpy: the same costs and counts bit for bit,
    for the whole plan and for batches of its cars (the local search's own and new parts)."""
    from solver_core.lagrange.improve import evaluate, plan_rows

    p = make(data_dir)
    disc = Discretisation(p)
    setups, _ = split_cars(disc)
    eng = Engine(disc, setups)
    assert len(eng.blocks) == 1
    eng.backward()
    plan = plan_rows(eng.simulate(capacity=True, record=True))
    kinds = set(plan[:, 2].tolist())
    assert {0, 1, 2} <= kinds  # drives, charges and waits to price
    rng = np.random.default_rng(0)
    batches = [np.arange(eng.n_cars)] + [np.sort(rng.choice(eng.n_cars, size=8, replace=False)) for _ in range(20)]
    if make is _mid_run:  # cars on an edge at the start (their entry booked)
        assert (eng.entry_edge >= 0).any()
    # and one whose edge outlasts the horizon (its terminal value paid at its start)
    eng.entry_edge[batches[1][0]], eng.entry_steps[batches[1][0]] = 0, eng.H + 2
    if make is not _mid_run:  # drives past the horizon (their terminal value paid), and ends there
        assert (plan[:, 1] + eng.tau[plan[:, 3]] > eng.H)[plan[:, 2] == 0].any() and (plan[:, 2] == 4).any()
    for cars in batches:
        rows = plan[np.isin(plan[:, 0], cars)]
        got, ref = evaluate(eng, rows, cars), evaluate(eng, rows, cars, reference=True)
        for name in ("sep", "v", "U", "W"):
            a, b = getattr(got, name), getattr(ref, name)
            assert a.dtype == b.dtype and np.array_equal(a, b), name
        assert got.cost == ref.cost


def test_warm_up_compiles_every_kernel() -> None:
    """`kernels.warm_up` leaves no compiled kernel to be compiled inside a solve's budget: in a fresh
    process (this one's tests have compiled them all by now), every numba kernel of the module has a
    compiled signature after it (the private helpers, such as `_record`, are compiled into the kernels
    that call them)."""
    import subprocess
    import sys

    script = (
        "from numba.core.registry import CPUDispatcher\n"
        "from solver_core.lagrange import kernels\n"
        "kernels.warm_up()\n"
        "for name, f in vars(kernels).items():\n"
        "    if isinstance(f, CPUDispatcher):\n"
        "        print(name, len(f.signatures))\n"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True, timeout=600)
    counts = dict(line.split() for line in out.stdout.splitlines())
    assert {"backward_layers", "backward_slabs", "evaluate_rows", "priced_drive_costs"} <= counts.keys()
    assert [name for name, n in counts.items() if n == "0" and not name.startswith("_")] == []
