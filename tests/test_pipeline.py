"""The waited-steps slices on two threads (`lagrange.pipeline`): the values of one thread, bit for bit."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from solver_core.lagrange import pipeline
from solver_core.lagrange.pipeline import pipelined_slices
from solver_core.lagrange.strong import best_responses
from tests.relaxation_cases import congested_sioux_falls, selfish_engine


@pytest.mark.parametrize("cap", [0, 1, 6, 11])
@pytest.mark.parametrize("span", [1, 4, 50])
def test_two_threads_give_the_values_and_slices_of_one(data_dir, monkeypatch, cap, span) -> None:  # type: ignore[no-untyped-def]
    """Every slice, each car's value and the best responses along them equal the one-thread DP's,
    with tail prices, over slices written over and fresh, at spans of 1 step to the whole horizon."""
    monkeypatch.setattr(pipeline, "SPAN", span)
    eng, _ = selfish_engine(congested_sioux_falls())
    rng = np.random.default_rng(cap)
    eng.lam = rng.uniform(-5.0, 40.0, eng.lam.shape)
    eng.mu = eng.mu * (1.0 + rng.random(eng.mu.shape))
    tails = [np.full(blk.G, eng.w_wait * (2 * cap + 1) * 1.5) for blk in eng.blocks]
    one = eng.waited_values(cap, tail=tails)
    fresh = eng.waited_values(cap, tail=tails, threads=2)
    assert one is not None and fresh is not None
    slices = [stack.copy() for stack in fresh[1]]
    eng.mu = eng.mu + 0.7  # other values in the slices, written over below
    other = eng.waited_values(cap, into=fresh[1], threads=2)
    assert other is not None and not np.array_equal(other[0], one[0])
    eng.mu = eng.mu - 0.7
    over = eng.waited_values(cap, tail=tails, into=fresh[1], threads=2)
    assert over is not None
    assert all(np.array_equal(a, b) for a, b in zip(slices, over[1], strict=True))
    for got in (fresh, over):
        assert np.array_equal(got[0], one[0])
        assert all(np.array_equal(a, b) for a, b in zip(got[1], one[1], strict=True))
    for got, want in zip(best_responses(eng, over[1], tail=tails), best_responses(eng, one[1], tail=tails),
                         strict=True):
        assert np.array_equal(got, want)


def test_each_span_follows_the_slice_above_it() -> None:
    """Slice s's span from step k is computed only after slice s + 1 has done it, and on two threads."""
    cap, horizon = 5, 13
    done: dict[tuple[int, int], int] = {}
    order: list[tuple[int, int, int]] = []
    threads: set[int] = set()
    lock = threading.Lock()

    def compute(s: int, k_top: int, k_low: int) -> None:
        with lock:
            if s < cap:
                assert (s + 1, k_low) in done, f"slice {s} at {k_low} before slice {s + 1}"
            if k_top < horizon:
                assert (s, k_top) in done  # its own later steps first
            done[(s, k_low)] = len(order)
            order.append((s, k_top, k_low))
            threads.add(threading.get_ident())

    assert pipelined_slices(cap, horizon, compute)
    assert {(s, lo) for s, _, lo in order} == {(s, lo) for s in range(cap + 1) for lo in range(9, -1, -4)} | {
        (s, 0) for s in range(cap + 1)}
    assert len(threads) == 2


def test_a_stop_or_a_failure_ends_both_threads() -> None:
    """`slice_done` returning True stops the slices (False returned); an exception in the helper
    thread is raised in the caller, and neither thread is left waiting."""
    seen: list[int] = []
    assert not pipelined_slices(8, 10, lambda s, k_top, k_low: seen.append(s), slice_done=lambda s: s <= 6)
    assert 0 not in seen

    def fails(s: int, k_top: int, k_low: int) -> None:
        if s == 3:
            raise ValueError("slice 3")

    with pytest.raises(ValueError, match="slice 3"):
        pipelined_slices(8, 10, fails)


def test_a_deadline_passed_abandons_the_dp_on_two_threads(data_dir) -> None:  # type: ignore[no-untyped-def]
    """`waited_values(threads=2)` returns None where the slices left would end past `deadline`, as on
    one thread, and the values where they fit."""
    eng, _ = selfish_engine(congested_sioux_falls())
    assert eng.waited_values(8, threads=2, deadline=time.perf_counter()) is None
    assert eng.waited_values(8, threads=2, deadline=time.perf_counter() + 60.0) is not None
