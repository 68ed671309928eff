"""`LatestValue`: what a forked child posted survives its kill; a post cut short spoils nothing.
`Feed`: what the parent posts after the fork reaches the child, in order, each value once."""

from __future__ import annotations

import multiprocessing as mp
import time

import numpy as np
import pytest

from solver_core.deadline import DeadlineExceeded, Feed, Forked, LatestValue, can_fork


def test_latest_post_wins_and_an_oversized_one_is_refused() -> None:
    latest = LatestValue(1000)
    assert latest.value() is None
    assert latest.post(np.arange(5))
    assert latest.post({"plan": [1, 2, 3]})
    assert latest.value() == {"plan": [1, 2, 3]}
    assert not latest.post(np.zeros(1000))  # 8 kB pickled: beyond the capacity, nothing kept
    assert latest.value() == {"plan": [1, 2, 3]}


def test_a_post_cut_short_leaves_the_one_before() -> None:
    """A child killed while it writes a post: that slot is marked incomplete until its last store, so
    the previous post is what the parent reads (simulated by marking the slot being written)."""
    latest = LatestValue(1000)
    latest.post("first")
    latest.post("second")
    slot = (latest._posts + 1) % 2  # the slot the next post writes: it holds "first"
    latest._head[2 * slot] = -1  # the kill came after the post's first store
    assert latest.value() == "second"
    latest._head[2 * (latest._posts % 2)] = -1  # and a torn "second" leaves nothing complete
    assert latest.value() is None


@pytest.mark.skipif(not can_fork(), reason="needs fork (Linux/macOS, EVSCHED_NO_FORK unset)")
def test_what_a_killed_child_posted_reaches_the_parent() -> None:
    latest = LatestValue(1 << 16)

    def work() -> None:
        for i in range(3):
            latest.post(np.full(100, i))
        time.sleep(60)  # overruns: killed by `result`

    child = Forked(work)
    with pytest.raises(DeadlineExceeded):
        child.result(1.0)
    assert mp.active_children() == []
    got = latest.value()
    assert isinstance(got, np.ndarray) and (got == 2).all()


def test_a_feed_returns_each_post_once_in_order_and_refuses_what_does_not_fit() -> None:
    feed = Feed(1 << 12)
    assert not feed.ready() and feed.take() == []
    assert feed.post(np.arange(3)) and feed.post("two")
    assert feed.ready()
    first, second = feed.take()
    assert np.array_equal(first, np.arange(3)) and second == "two"
    assert not feed.ready() and feed.take() == []
    assert not feed.post(np.zeros(1000))  # 8 kB pickled: beyond the capacity, nothing appended
    assert feed.post({"three": 3})
    assert feed.take() == [{"three": 3}]


@pytest.mark.skipif(not can_fork(), reason="needs fork (Linux/macOS, EVSCHED_NO_FORK unset)")
def test_what_the_parent_posts_after_the_fork_reaches_the_child() -> None:
    """The child takes the posts as they come: one made before it started, three while it waits."""
    feed = Feed(1 << 16)
    feed.post(np.full(10, -1))

    def work() -> list[int]:
        got: list[int] = []
        deadline = time.perf_counter() + 20
        while len(got) < 4 and time.perf_counter() < deadline:
            got += [int(x[0]) for x in feed.take()]
            time.sleep(0.01)
        return got

    child = Forked(work)
    for i in range(3):
        time.sleep(0.05)
        feed.post(np.full(10, i))
    assert child.result(30) == [-1, 0, 1, 2]


@pytest.mark.skipif(not can_fork(), reason="needs fork (Linux/macOS, EVSCHED_NO_FORK unset)")
def test_large_posts_reach_a_child_reading_meanwhile_whole() -> None:
    """Plans of 0.5 MB posted back to back while the child takes them as fast as it can: each arrives
    whole (its contents checked there), in order."""
    feed = Feed(40 << 20)

    def work() -> list[int]:
        got: list[int] = []
        deadline = time.perf_counter() + 30
        while len(got) < 20 and time.perf_counter() < deadline:
            for x in feed.take():
                assert x.shape == (20_000, 6) and (x == x[0, 0]).all()
                got.append(int(x[0, 0]))
        return got

    child = Forked(work)
    for i in range(20):
        assert feed.post(np.full((20_000, 6), i, dtype=np.int32))
    assert child.result(60) == list(range(20))
    feed.close()
    feed.close()  # again: nothing happens


@pytest.mark.skipif(not can_fork(), reason="needs fork (Linux/macOS, EVSCHED_NO_FORK unset)")
def test_a_lock_left_by_a_killed_reader_drops_the_post_not_the_writer(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setattr(Feed, "LOCK_SECONDS", 0.2)
    feed = Feed(1 << 12)

    def hold() -> None:
        feed._lock.acquire()
        time.sleep(60)  # killed holding the lock

    child = Forked(hold)
    time.sleep(0.5)
    child.close()
    started = time.perf_counter()
    assert not feed.post("late")
    assert feed.take() == []
    assert time.perf_counter() - started < 5
