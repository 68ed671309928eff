"""Solves run in a separate, spawned worker process: requests never wait on the CPU-bound solve,
and a solve that overruns its budget is killed (with its whole process group) and the worker
re-spawned at once, in the background (its start-up never counts against a solve's deadline).
One persistent worker avoids re-importing cvxpy on every tick."""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import os
import signal
import threading
import time
from typing import Any

from solver_core.problem import Problem
from solver_core.schedule import Schedule

log = logging.getLogger("service.worker")
STARTUP_TIMEOUT_S = 120.0  # spawn + import of the solver stack


class SolveTimeout(RuntimeError):
    """The worker did not answer in time and was killed."""


class SolveFailed(RuntimeError):
    """The solver raised inside the worker."""


def _die_with_parent() -> None:
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except Exception:
        pass


def _worker_main(conn: Any, warm_ticks: bool = False) -> None:
    os.setpgrp()  # own process group: a kill takes the solver's own forked children too
    _die_with_parent()
    import traceback

    from solver_core.lagrange.kernels import warm_up
    from solver_core.solvers.registry import solve
    from solver_core.solvers.ticks import TickSolver

    ticks = TickSolver()  # `auto` solves of the loop remember the last tick (prices and plans)
    warm_up()  # the compiled kernels are loaded (or compiled) now, not inside the first solve's budget

    conn.send(("ready", None))  # imports done: the parent starts deadlines only from here
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        problem, solver, time_limit = msg
        try:
            if warm_ticks and solver == "auto":
                conn.send(("ok", ticks(problem, time_limit)))
            else:
                conn.send(("ok", solve(problem, solver, time_limit=time_limit)))
        except BaseException as exc:  # report, keep serving
            with contextlib.suppress(Exception):
                conn.send(("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=5)}"))


class SolverWorker:
    """A spawn-context worker process; `solve` blocks the calling thread (never the event loop)."""

    def __init__(self, name: str = "solver", *, warm_ticks: bool = False) -> None:
        """`warm_ticks`: successive `auto` solves are ticks of one loop, each warm-started from the
        last (a re-spawned worker starts cold)."""
        self.name = name
        self.warm_ticks = warm_ticks
        self._proc: Any = None
        self._conn: Any = None
        self._lock = threading.Lock()
        self._closed = False
        self.kills = 0

    def start(self) -> None:
        """Spawn the worker (if not running) and wait until it has imported the solvers."""
        with self._lock:
            if not self._closed:
                self._ensure()

    def start_background(self) -> None:
        """`start` in a daemon thread: solves wait for it on the lock, their deadline starts after."""
        threading.Thread(target=self._start_and_watch, name=f"evsched-{self.name}-spawn", daemon=True).start()

    def _start_and_watch(self) -> None:
        try:
            self.start()
        except Exception:
            log.exception("could not start the %s worker", self.name)
            return
        # PR_SET_PDEATHSIG fires when the *thread* that spawned the worker ends: stay until it is replaced
        proc = self._proc
        while proc is not None and self._proc is proc and not self._closed:
            time.sleep(0.5)

    def _ensure(self) -> None:
        if self._proc is not None and self._proc.is_alive():
            return
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe(duplex=True)
        proc = ctx.Process(target=_worker_main, args=(child, self.warm_ticks), name=f"evsched-{self.name}",
                           daemon=False)
        # not daemonic: the exact solver forks its own deadline child; close() and PDEATHSIG end it
        proc.start()
        child.close()
        self._proc, self._conn = proc, parent
        t0 = time.monotonic()
        while not parent.poll(0.5):  # the import time never counts against a solve's deadline
            if not proc.is_alive() or time.monotonic() - t0 > STARTUP_TIMEOUT_S:
                self._kill()
                raise SolveFailed("solver worker did not start")
        try:
            tag, _ = parent.recv()
        except (EOFError, OSError) as exc:
            self._kill()
            raise SolveFailed(f"solver worker did not start: {exc}") from exc
        if tag != "ready":
            self._kill()
            raise SolveFailed(f"solver worker sent {tag!r} instead of 'ready'")

    def _kill(self) -> None:
        proc = self._proc
        self._proc = None
        if proc is None:
            return
        with contextlib.suppress(Exception):
            os.killpg(proc.pid, signal.SIGKILL)
        with contextlib.suppress(Exception):
            proc.kill()
        proc.join(5)
        with contextlib.suppress(Exception):
            self._conn.close()

    def solve(self, problem: Problem, solver: str, time_limit: float, deadline: float) -> Schedule:
        """The schedule, or SolveTimeout after `deadline` seconds (the worker is killed)."""
        try:
            with self._lock:
                self._ensure()
                t0 = time.monotonic()  # after _ensure: a fresh worker's start-up is not part of the deadline
                try:
                    self._conn.send((problem, solver, time_limit))
                    while True:
                        left = deadline - (time.monotonic() - t0)
                        if left <= 0:
                            self.kills += 1
                            self._kill()
                            raise SolveTimeout(f"no answer within {deadline:.1f} s; worker killed")
                        if self._conn.poll(min(left, 0.5)):
                            tag, payload = self._conn.recv()
                            break
                        if not self._proc.is_alive():
                            self._kill()
                            raise SolveFailed("solver worker died")
                except (EOFError, OSError, BrokenPipeError) as exc:
                    self._kill()
                    raise SolveFailed(f"solver worker lost: {exc}") from exc
        finally:
            if self._proc is None and not self._closed:  # killed or lost: re-spawn now, not in the next deadline
                self.start_background()
        if tag == "error":
            raise SolveFailed(payload)
        return payload

    def close(self) -> None:
        """Ask the worker to exit, kill it (and its process group) if it does not; no re-spawn after this."""
        self._closed = True
        with self._lock:
            if self._proc is not None and self._proc.is_alive():
                with contextlib.suppress(Exception):
                    self._conn.send(None)
                self._proc.join(2)
            self._kill()
