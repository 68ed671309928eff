"""Run a solve in a forked child with a hard wall-clock limit (HiGHS presolve ignores its own
time limit; a process can be killed, a thread cannot)."""

from __future__ import annotations

import mmap
import multiprocessing as mp
import os
import pickle
import signal
import sys
import time
import traceback
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")


class DeadlineExceeded(RuntimeError):
    """The child did not answer within its wall-clock limit and was killed."""


def _fresh_highs_threads() -> None:
    """HiGHS keeps a global thread pool; a fork copies its state but not its threads, so a parent that
    has run HiGHS (the scalable solver's MIP over generated plans) leaves the child a pool that fails every
    solve. The child starts a pool of its own."""
    highspy = sys.modules.get("highspy")
    if highspy is not None:
        highspy.Highs.resetGlobalScheduler(True)


def _child(conn: Any, fn: Callable[[], Any]) -> None:
    # Solver libraries print banners on stdout (HiGHS does in its constructor); the child's
    # answer goes through the pipe, so its stdout is silenced to keep the parent's output clean.
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    try:
        _fresh_highs_threads()
        conn.send(("ok", fn()))
    except BaseException as exc:
        conn.send(("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))
    finally:
        conn.close()


def can_fork() -> bool:
    """Whether work can go to a forked child here (Linux/macOS, and not switched off by EVSCHED_NO_FORK)."""
    return "fork" in mp.get_all_start_methods() and not os.environ.get("EVSCHED_NO_FORK")


class Forked:
    """fn() started in a forked child at once; its answer is collected by `result` (the child is
    killed then, answered or not). The child inherits the parent's memory (fork), so fn may close over
    large unpicklable objects; only its result is pickled back."""

    def __init__(self, fn: Callable[[], Any]) -> None:
        ctx = mp.get_context("fork")
        self._conn, child = ctx.Pipe(duplex=False)
        # not daemonic: a daemonic process may not have children, and the solve may itself run in a
        # forked child (a benchmark's, the exact solver's); `result` kills it in any case
        self._proc = ctx.Process(target=_child, args=(child, fn), daemon=False)
        self._proc.start()
        child.close()

    def result(self, seconds: float) -> Any:
        """fn()'s value, waiting at most `seconds` (DeadlineExceeded after that; RuntimeError if fn
        raised or the child died)."""
        try:
            if not self._conn.poll(max(0.0, seconds)):
                raise DeadlineExceeded(f"no answer within {seconds:.1f} s")
            tag, payload = self._conn.recv()
        except EOFError as exc:
            raise RuntimeError("solver process died without an answer") from exc
        finally:
            self.close()
        if tag == "error":
            raise RuntimeError(payload)
        return payload

    def close(self) -> None:
        """Kill the child if it still runs (its answer, if any, is dropped); safe to call again."""
        if self._proc.is_alive():
            os.kill(self._proc.pid, signal.SIGKILL)
        self._proc.join(5)
        self._conn.close()


class LatestValue:
    """The last value a forked child posted, in shared memory made before the fork, so that the parent
    still has it when the child overran and was killed. Two slots, written in turn: a post cut short
    by the kill leaves the one before it readable. Read it only once the child has ended."""

    def __init__(self, max_bytes: int) -> None:
        ctx = mp.get_context("fork")
        self._max = int(max_bytes)
        self._head = ctx.RawArray("q", 4)  # per slot: payload length (-1 while written), post number
        self._head[0] = self._head[2] = -1
        self._data = ctx.RawArray("B", 2 * self._max)
        self._posts = 0  # the posting process's own count

    def post(self, value: Any) -> bool:
        """Keep `value` (pickled) as the latest; False (and nothing kept) if it exceeds the capacity."""
        payload = pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
        if len(payload) > self._max:
            return False
        self._posts += 1
        slot = self._posts % 2
        self._head[2 * slot] = -1
        start = slot * self._max
        memoryview(self._data).cast("B")[start: start + len(payload)] = payload
        self._head[2 * slot + 1] = self._posts
        self._head[2 * slot] = len(payload)
        return True

    def value(self) -> Any:
        """The latest complete post, or None if there was none."""
        done = [s for s in (0, 1) if self._head[2 * s] >= 0]
        if not done:
            return None
        slot = max(done, key=lambda s: self._head[2 * s + 1])
        start = slot * self._max
        return pickle.loads(bytes(memoryview(self._data).cast("B")[start: start + self._head[2 * slot]]))


class Feed:
    """Values one process posts, in order, for a process forked after the feed was made to take as
    they come (the price iterations' plans for the searching child). Anonymous shared memory, touched
    only as it is written; a post past its capacity is dropped. The count of posts is published and
    read under a lock (a memory barrier on every architecture), each post's bytes before it; a lock
    held by a killed reader only makes a post wait LOCK_SECONDS and be dropped."""

    _HEAD = 16  # posts complete, bytes used (int64 each)
    LOCK_SECONDS = 1.0

    def __init__(self, max_bytes: int) -> None:
        self._max = int(max_bytes)
        self._mem = mmap.mmap(-1, self._HEAD + self._max)  # MAP_SHARED: the child sees the writes
        self._head = memoryview(self._mem).cast("B")[: self._HEAD].cast("q")
        self._lock = mp.get_context("fork").Lock()
        self._taken = 0  # the reader's cursor (its own copy after the fork)
        self._offset = self._HEAD

    def post(self, value: Any) -> bool:
        """Append `value` (pickled); False (and nothing appended) if it does not fit."""
        payload = pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
        if not self._lock.acquire(timeout=self.LOCK_SECONDS):
            return False
        try:
            used = self._head[1]
            if used + 8 + len(payload) > self._max:
                return False
            start = self._HEAD + used
            self._mem[start: start + 8] = len(payload).to_bytes(8, "little")
            self._mem[start + 8: start + 8 + len(payload)] = payload
            self._head[1] = used + 8 + len(payload)
            self._head[0] = self._head[0] + 1
        finally:
            self._lock.release()
        return True

    def ready(self) -> bool:
        """Whether a post has come that `take` has not returned yet (a hint: read without the lock)."""
        return self._head[0] > self._taken

    def take(self) -> list[Any]:
        """The values posted since the last `take`, oldest first."""
        if not self._lock.acquire(timeout=self.LOCK_SECONDS):
            return []
        try:
            posted = self._head[0]
        finally:
            self._lock.release()
        out = []
        while self._taken < posted:  # bytes written before the count, never written again
            n = int.from_bytes(self._mem[self._offset: self._offset + 8], "little")
            out.append(pickle.loads(self._mem[self._offset + 8: self._offset + 8 + n]))
            self._offset += 8 + n
            self._taken += 1
        return out

    def close(self) -> None:
        """Unmap the memory (in this process); the feed is unusable afterwards. Safe to call again."""
        if not self._mem.closed:
            self._head.release()
            self._mem.close()


def call_with_deadline(fn: Callable[[], Any], seconds: float) -> Any:
    """Return fn() computed in a forked child (`Forked`), or raise DeadlineExceeded after `seconds`.
    Without fork fn runs inline."""
    if not can_fork():
        return fn()
    return Forked(fn).result(seconds)


def solve_within(run: Callable[[float], T], time_limit: float, started: float, *, hard: bool = True) -> T:
    """run(solver_seconds) so that the call ends near `time_limit` seconds after `started`.

    The solver gets 85 % of what is left as its own limit (it may overrun it: HiGHS does while
    presolving or cutting); with `hard` the child is killed 2 s after the budget.
    """
    remaining = max(0.5, time_limit - (time.perf_counter() - started))
    solver_seconds = max(0.3, 0.85 * remaining)
    if not hard:
        return run(solver_seconds)
    return call_with_deadline(lambda: run(solver_seconds), remaining + 2.0)
