"""The value tensors' memory (`solver_core.lagrange.memory`): small pages, and wiped in a forked child
where asked, so the parent's next fill copies no shared page."""

from __future__ import annotations

import mmap
import os
import sys

import numpy as np
import pytest

from solver_core.lagrange import memory
from solver_core.lagrange.memory import fresh_memory


def _owner(a: np.ndarray) -> object:
    """What finally holds `a`'s memory: an mmap for a mapping of its own, else numpy's own array."""
    while isinstance(a.base, np.ndarray):
        a = a.base
    return a.base.obj if isinstance(a.base, memoryview) else a


def _child_reads(a: np.ndarray) -> float:
    """The sum of `a` as a forked child sees it (sent back through a pipe)."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        os.close(r)
        os.write(w, repr(float(a.sum())).encode())
        os._exit(0)
    os.close(w)
    got = os.read(r, 100)
    os.close(r)
    os.waitpid(pid, 0)
    return float(got)


#: float32 elements of the smallest array mapped on its own (`memory.OWN_MAP_BYTES`)
BIG = memory.OWN_MAP_BYTES // 4


def test_fresh_memory_holds_what_is_written_and_is_shared_with_a_child_unless_wiped() -> None:
    a = fresh_memory(BIG, np.float32)
    assert a.shape == (BIG,) and a.dtype == np.float32 and a.flags.writeable
    assert isinstance(_owner(a), mmap.mmap)  # its own mapping
    a.fill(2.0)
    v = a.reshape(-1, 1024)  # views keep the mapping alive
    del a
    assert float(v.sum()) == 2.0 * BIG
    if not hasattr(os, "fork"):
        pytest.skip("no fork on this platform")
    assert _child_reads(v) == 2.0 * BIG  # an ordinary mapping: the child shares the pages
    w = fresh_memory(1000, np.float64, wipe_on_fork=True)  # mapped on its own however small
    assert isinstance(_owner(w), mmap.mmap)
    w.fill(3.0)
    assert float(w.sum()) == 3000.0
    if sys.platform.startswith("linux"):
        assert _child_reads(w) == 0.0  # MADV_WIPEONFORK (Linux 4.14+): the child sees zeros
    assert float(w.sum()) == 3000.0  # and this process keeps its values


def test_small_fresh_memory_is_numpys_own() -> None:
    """Below OWN_MAP_BYTES numpy's allocator, which hands back memory already touched."""
    a = fresh_memory(BIG - 1, np.float32, fill=1.0)
    assert isinstance(_owner(a), np.ndarray) and a.size == BIG - 1 and (a == 1.0).all()


def test_fresh_memory_without_small_pages_is_numpys(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setattr(memory, "SMALL_PAGES", False)
    a = fresh_memory(10, np.float32)
    assert isinstance(_owner(a), np.ndarray) and a.size == 10  # numpy's own allocation
    assert fresh_memory(0, np.float32).size == 0


def test_fresh_memory_has_the_shape_asked_and_the_fill() -> None:
    a = fresh_memory((2, 3, BIG), np.float32, fill=np.inf)
    assert a.shape == (2, 3, BIG) and a.dtype == np.float32 and np.isinf(a).all()
    assert isinstance(_owner(a), mmap.mmap)


def _resident_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * mmap.PAGESIZE


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="MADV_POPULATE_WRITE and /proc are Linux's")
def test_populated_memory_is_resident_before_its_first_touch_and_zero() -> None:
    size = 64 * 2**20
    try:  # a kernel before 5.14 has no MADV_POPULATE_WRITE: fresh_memory then leaves the pages to the touch
        probe = mmap.mmap(-1, mmap.PAGESIZE, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
        probe.madvise(getattr(mmap, "MADV_POPULATE_WRITE", 23))
    except OSError:
        pytest.skip("this kernel has no MADV_POPULATE_WRITE")
    before = _resident_bytes()
    untouched = fresh_memory(size // 4, np.float32)
    assert _resident_bytes() - before < size // 4  # made at the first touch only
    before = _resident_bytes()
    made = fresh_memory(size // 4, np.float32, populate=True)
    assert _resident_bytes() - before >= 0.9 * size
    assert not made.any() and made.size == untouched.size


def test_a_filled_arrays_mapping_is_reused_once_it_is_dropped_and_never_while_in_use() -> None:
    import gc

    memory._recycled.clear()
    a = fresh_memory((4, BIG // 4), np.float32, fill=1.0)
    first = _owner(a)
    assert isinstance(first, mmap.mmap)
    b = fresh_memory((4, BIG // 4), np.float32, fill=2.0)  # `a` still holds its mapping
    assert _owner(b) is not first and (a == 1.0).all()
    view = a[1:]
    del a
    gc.collect()
    assert not memory._recycled.get(len(first))  # a view still uses it
    del view
    gc.collect()
    c = fresh_memory((2, BIG // 2), np.float32, fill=3.0)
    assert _owner(c) is first and c.shape == (2, BIG // 2) and (c == 3.0).all()  # the fill overwrote it
    assert (b == 2.0).all()
    del c
    gc.collect()
    assert any(m is first for m in memory._recycled[len(first)])  # kept again, 3.0 in it
    untouched = fresh_memory(BIG, np.float32)  # not filled: never a kept mapping (its zeros are fresh)
    wiped = fresh_memory(BIG, np.float32, wipe_on_fork=True, fill=5.0)  # nor one wiped on fork
    assert _owner(untouched) is not first and not untouched.any()
    assert _owner(wiped) is not first and (wiped == 5.0).all()
    assert any(m is first for m in memory._recycled[len(first)])
    del b
    gc.collect()
    assert sum(len(m) for ms in memory._recycled.values() for m in ms) <= memory.RECYCLE_BYTES


def _no_pooled_tensors() -> None:
    """An empty tensor pool: engines of earlier tests awaiting collection are collected first (else
    their tensors would enter the pool after it was emptied, and the next engine of their shape take
    one of them: these tests failed now and then after tests/test_primal.py)."""
    import gc

    gc.collect()
    memory.release_tensors()


def test_an_engine_made_to_wipe_its_value_tensors_on_fork_keeps_them_here_and_a_child_sees_zeros() -> None:
    """The scalable solver's engine (`Engine(..., wipe_on_fork=True)`): its search child never reads the
    value tensors, so they are not shared with it, and this process's next backward pass copies no page."""
    if not hasattr(os, "fork") or not sys.platform.startswith("linux"):
        pytest.skip("MADV_WIPEONFORK is Linux's (4.14+) and needs fork")
    from solver_core.discretise import Discretisation
    from solver_core.lagrange.core import Engine
    from solver_core.scenarios import sioux_falls
    from solver_core.solvers.common import split_cars

    disc = Discretisation(sioux_falls(30, seed=1))
    setups, _ = split_cars(disc)
    _no_pooled_tensors()  # `plain` gets a fresh tensor: a pooled one keeps old values where no car can be
    plain, wiped = Engine(disc, setups), Engine(disc, setups, wipe_on_fork=True)
    for eng in (plain, wiped):
        eng.backward()
    V, kept = wiped.blocks[0].V, plain.blocks[0].V
    finite = np.isfinite(V)
    assert finite.any() and np.array_equal(V, kept)  # the same values here
    assert _child_reads(V) == 0.0  # a child sees zeros
    shared = fresh_memory(kept.shape, np.float32)  # mapped as an engine's own tensors are
    shared[...] = np.where(np.isfinite(kept), kept, 0.0)
    assert float(shared.sum()) > 0 and _child_reads(shared) == float(shared.sum())  # shared: not wiped
    assert np.array_equal(V, kept)  # and this process keeps its values


def test_the_scalable_solver_holds_neither_its_start_plans_engine_nor_shares_its_own_with_the_child(
        monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The start plans' float64 engine is freed before the price iterations (held, its tensors had made
    the slices take pages never used before: 1.5 s for 392 MB at 1000 Chicago-Sketch cars), and the
    engine the prices move on is made with its tensors wiped in the search child."""
    import weakref

    from solver_core.scenarios import sioux_falls
    from solver_core.solvers import scalable, selfish

    started: list[weakref.ref] = []  # type: ignore[type-arg]
    seen: dict[str, object] = {}
    real_engine, real_refine = selfish.Engine, scalable._bound_refinement

    def engine(*args, **kwargs):  # type: ignore[no-untyped-def]
        """The start plans' engine, watched."""
        made = real_engine(*args, **kwargs)
        started.append(weakref.ref(made))
        return made

    def refine(eng, *args, **kwargs):  # type: ignore[no-untyped-def]
        seen["start engine alive"] = any(r() is not None for r in started)
        seen["wiped"] = eng.wipe_on_fork
        return real_refine(eng, *args, **kwargs)

    monkeypatch.setattr(selfish, "Engine", engine)
    monkeypatch.setattr(scalable, "_bound_refinement", refine)
    if not scalable.can_fork():
        pytest.skip("the search child needs fork")
    sched, _ = scalable.solve_scalable_state(sioux_falls(300, seed=2), time_limit=2.0, target_gap=0.0, parallel=True)
    assert sched.objective is not None and started
    assert seen == {"start engine alive": False, "wiped": True}


def test_an_engine_given_a_pooled_value_tensor_computes_what_a_fresh_one_does() -> None:
    """`memory.reused_tensor`: the value tensor of an engine no longer used goes to the next engine of
    its shape unfilled, holding the first one's values at other prices; that engine's values and
    plan are those of an engine whose tensor is filled anew."""
    import gc

    from solver_core.discretise import Discretisation
    from solver_core.lagrange.core import Engine
    from solver_core.scenarios import sioux_falls
    from solver_core.solvers.common import split_cars

    disc = Discretisation(sioux_falls(30, seed=1))
    setups, _ = split_cars(disc)
    _no_pooled_tensors()
    first = Engine(disc, setups[:12])
    first.mu = first.mu + np.random.default_rng(2).random(first.mu.shape)  # other prices, other values
    first.backward()
    address = first.blocks[0].V.ctypes.data
    del first
    gc.collect()
    second = Engine(disc, setups[:12])
    assert second.blocks[0].V.ctypes.data == address  # the first one's tensor, as it was left
    fresh = Engine(disc, setups[:12], wipe_on_fork=True)  # never pooled: filled with INF
    for eng in (second, fresh):
        eng.backward()
    np.testing.assert_array_equal(second.car_values(), fresh.car_values())
    a, b = second.simulate(capacity=True, record=True), fresh.simulate(capacity=True, record=True)
    assert a.cost == b.cost and np.isfinite(a.cost)
    np.testing.assert_array_equal(a.v, b.v)
    np.testing.assert_array_equal(a.U, b.U)
