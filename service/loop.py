"""The background receding-horizon loop: one per deployment (see service.election).

Every period (or on POST /v1/rhc/tick with the manual clock) a tick takes a snapshot of the store,
solves it with the time budget in the worker process, checks the schedule, publishes it as a new
plan version, commits the first step and advances every car (they follow their plan unless
telemetry says otherwise). When the solve fails, times out without a plan, or the checker finds a
violation, the previous plan shifted to the current step is used instead, marked stale; the tick
is logged and counted and the loop carries on.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from dataclasses import replace
from datetime import datetime, timedelta
from typing import Any

from service.db import utcnow
from service.election import LoopLock
from service.errors import ApiError
from service.metrics import Metrics
from service.settings import Settings
from service.store import Snapshot, Store
from service.worker import SolveFailed, SolverWorker, SolveTimeout
from solver_core.problem import Car, Position, Problem
from solver_core.rhc import advance_detailed, check, default_solver_name, reprice_stale, shift_schedule
from solver_core.schedule import CarPlan, Mode, Schedule, Status, TerminationCondition

log = logging.getLogger("service.loop")


def _consistent(plan: CarPlan, car: Car) -> bool:
    """Does the (shifted) plan start where the car is now?"""
    if not plan.timeline:
        return False
    st0, cs = plan.timeline[0], car.state
    if cs.position is Position.ON_EDGE:
        return st0.mode is Mode.DRIVING and st0.edge is not None and tuple(st0.edge) == tuple(cs.edge or ()) \
            and abs(st0.progress_km - cs.progress_km) < 1e-6
    if st0.mode is Mode.DRIVING:
        return st0.edge is not None and st0.edge[0] == cs.node and st0.progress_km <= 1e-9
    return st0.node == cs.node


def fallback_schedule(problem: Problem, previous: tuple[int, int, Schedule] | None, step: int,
                      reason: str) -> Schedule:
    """The previous plan shifted to `step`, keeping only cars it still describes; else an empty plan."""
    if previous is not None:
        _, base, prev = previous
        shift = step - base
        if 0 <= shift < prev.horizon:
            sched = shift_schedule(prev, shift, reason=reason) if shift else replace(
                prev, status=Status(TerminationCondition.TIME_LIMIT, f"{reason}: previous plan reused"),
                notes=[*prev.notes, f"stale: {reason}"])
            cars = {c.id: c for c in problem.cars}
            kept = {p.car_id for p in sched.cars if p.car_id in cars and _consistent(p, cars[p.car_id])}
            # occupancy, costs and objective for the kept cars only (the summary must not count dropped ones)
            sched = reprice_stale(sched, kept, problem.weights)
            return replace(sched, unserved=[u for u in sched.unserved if u.car_id in cars])
    return Schedule(solver="none", status=Status(TerminationCondition.NO_SOLUTION, reason), objective=None, bound=None,
                    gap=None, wall_seconds=0.0, horizon=problem.horizon, step_minutes=problem.step_minutes,
                    energy_step_kwh=problem.energy_step_kwh, notes=[f"stale: {reason}; no previous plan"])


class RhcLoop:
    def __init__(self, settings: Settings, store: Store, metrics: Metrics) -> None:
        self.settings = settings
        self.store = store
        self.metrics = metrics
        self.lock = LoopLock(settings.database_url, settings.lock_file)
        self.worker = SolverWorker("loop", warm_ticks=True)
        self.leader = False
        self._task: asyncio.Task[None] | None = None
        self._tick_lock = asyncio.Lock()
        self._subscribers: set[asyncio.Queue[dict[str, Any]]] = set()
        self._next_due: float | None = None
        self._running: asyncio.Future[dict[str, Any]] | None = None  # the tick thread, awaited by stop()
        self.started_at = time.monotonic()
        self.last_error: str | None = None

    # --- life cycle -----------------------------------------------------------------------------------
    @property
    def solver_name(self) -> str:
        return default_solver_name() if self.settings.solver == "default" else self.settings.solver

    @property
    def period_s(self) -> float:
        real = self.settings.step_minutes * 60.0
        return real / self.settings.accel_factor if self.settings.clock == "accelerated" else real

    def start(self) -> None:
        """Start the background task (election, then ticks) when the loop is enabled."""
        if self.settings.loop_enabled:
            self._task = asyncio.create_task(self._run(), name="evsched-rhc-loop")  # reference kept

    @property
    def alive(self) -> bool:
        return self._task is not None and not self._task.done()

    async def stop(self) -> None:
        """Stop the task, wait (bounded) for a running tick's thread, then close the worker and the lock."""
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._task
        running = self._running
        if running is not None and not running.done():
            limit = self.settings.time_budget_s + self.settings.kill_grace_s + 10.0
            try:
                await asyncio.wait_for(asyncio.shield(running), limit)
            except TimeoutError:
                log.error("a tick still runs %.0f s after stop(); closing the worker under it", limit)
            except Exception:  # the tick failed: already logged by whoever awaited it
                pass
        await asyncio.to_thread(self.worker.close)
        self.lock.release()
        self.leader = False
        self.metrics.leader.set(0)

    async def _run(self) -> None:
        retry = self.settings.election_retry_s
        while True:
            try:
                if not self.leader:
                    if await asyncio.to_thread(self.lock.try_acquire):
                        log.info("elected: this process runs the RHC loop")
                        await asyncio.to_thread(self.worker.start)
                        self.leader = True
                        self.metrics.leader.set(1)
                        self._next_due = time.monotonic()
                    else:
                        await asyncio.sleep(retry)
                        continue
                if not await asyncio.to_thread(self.lock.check):
                    self.leader = False
                    self.metrics.leader.set(0)
                    continue
                if self.settings.clock == "manual":
                    await asyncio.sleep(retry)
                    continue
                if self.settings.clock == "realtime":  # due when the wall clock reaches the store's step
                    step, clock = await asyncio.to_thread(self.store.clock_state)
                    wait = (clock.at(step) - utcnow()).total_seconds()
                    self._next_due = time.monotonic() + max(0.0, wait)
                    if wait > 0:
                        await asyncio.sleep(min(wait, retry))
                        continue
                    self.metrics.lag.set(-wait)
                    async with self._tick_lock:
                        await self._tick_locked()
                    continue
                now = time.monotonic()
                due = self._next_due if self._next_due is not None else now
                if now < due:
                    await asyncio.sleep(min(due - now, retry))
                    continue
                self.metrics.lag.set(now - due)
                async with self._tick_lock:
                    await self._tick_locked()
                self._next_due = due + self.period_s
                if self._next_due < time.monotonic():
                    self._next_due = time.monotonic()
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # the loop must carry on
                self.last_error = f"{type(exc).__name__}: {exc}"
                log.exception("loop iteration failed")
                await asyncio.sleep(retry)

    def next_solve_at(self) -> datetime | None:
        if self.settings.clock == "manual" or self._next_due is None:
            return None
        return utcnow() + timedelta(seconds=max(0.0, self._next_due - time.monotonic()))

    # --- ticks ----------------------------------------------------------------------------------------
    async def manual_tick(self) -> dict[str, Any]:
        """Run one tick now (POST /v1/rhc/tick); 409 when not the leader or a tick is running."""
        if not self.leader:
            raise ApiError(409, "not_leader", "this process does not run the loop (another one holds the loop lock, "
                           "or the election is pending); retry", field=None)
        if self._tick_lock.locked():
            raise ApiError(409, "tick_in_progress", "a tick is running; retry when it is done")
        async with self._tick_lock:
            return await self._tick_locked()

    async def _tick_locked(self) -> dict[str, Any]:
        # the thread cannot be cancelled: keep its future so that stop() can wait for the publish
        self._running = asyncio.ensure_future(asyncio.to_thread(self._tick_sync))
        result = await asyncio.shield(self._running)
        if result.get("plan_version") is not None:
            event = {k: result[k] for k in ("plan_version", "step", "stale", "status")}
            for q in list(self._subscribers):
                with contextlib.suppress(asyncio.QueueFull):
                    q.put_nowait(event)
        return result

    def subscribe(self) -> asyncio.Queue[dict[str, Any]]:
        q: asyncio.Queue[dict[str, Any]] = asyncio.Queue(maxsize=100)
        self._subscribers.add(q)
        return q

    def unsubscribe(self, q: asyncio.Queue[dict[str, Any]]) -> None:
        self._subscribers.discard(q)

    def _solve(self, snap: Snapshot) -> tuple[Schedule | None, str, float]:
        budget = self.settings.time_budget_s
        t0 = time.perf_counter()
        try:
            sched = self.worker.solve(snap.problem, self.solver_name, budget, budget + self.settings.kill_grace_s)
        except (SolveTimeout, SolveFailed) as exc:
            return None, f"{type(exc).__name__}: {str(exc).splitlines()[0][:500]}", time.perf_counter() - t0
        dt = time.perf_counter() - t0
        self.metrics.solver_status.labels(sched.status.termination.value).inc()
        if not sched.status.is_ok and snap.problem.cars and len(sched.cars) == 0 \
                and len(sched.unserved) < len(snap.problem.cars):
            return None, f"no solution: {sched.status.termination.value}: {sched.status.message[:300]}", dt
        violations = check(snap.problem, sched)
        if violations:
            return None, f"checker: {len(violations)} violation(s); first: {violations[0][:300]}", dt
        return sched, "", dt

    def _tick_sync(self) -> dict[str, Any]:
        started = utcnow()
        s = self.settings
        snap = self.store.snapshot(s.horizon, s.energy_step_kwh)
        steps = self._due_steps(snap.step)
        for car, why in snap.invalid:  # planned as unserved until telemetry or a network fixes them
            log.warning("tick at step %d leaves out car %s: %s", snap.step, car.id, why)
        if snap.invalid:
            self.metrics.invalid_cars.inc(len(snap.invalid))
        if not snap.problem.cars:
            pub = self.store.publish(snap, None, stale=False, reason="no active cars", new_states={}, waited={},
                                     arrivals=[], started_at=started, solve_s=0.0, status="idle", steps=steps)
            self.metrics.ticks.labels("idle").inc()
            self.metrics.step.set(snap.step + steps)
            return self._result(pub.tick_id, snap, None, "idle", False, "no active cars", 0, 0.0, started)
        sched, reason, solve_s = self._solve(snap)
        self.metrics.solve_seconds.observe(solve_s)
        stale = sched is None
        if sched is None:
            log.warning("tick at step %d falls back to the previous plan: %s", snap.step, reason)
            self.metrics.stale.inc()
            sched = fallback_schedule(snap.problem, snap.previous, snap.step, reason)
        n = min(steps, sched.horizon)
        adv = advance_detailed(snap.problem, sched, n) if n >= 1 else None
        pub = self.store.publish(snap, sched, stale=stale, reason=reason,
                                 new_states=adv.states if adv else {}, waited=adv.waited if adv else {},
                                 arrivals=adv.arrived if adv else [], started_at=started, solve_s=solve_s,
                                 status="stale" if stale else "ok", steps=max(n, 1))
        status = "stale" if stale else "ok"
        if pub.superseded:
            log.warning("tick at step %d superseded: the network changed during the solve", snap.step)
            self.metrics.ticks.labels("superseded").inc()
            return self._result(pub.tick_id, snap, None, "superseded", stale, "network replaced during the tick",
                                0, solve_s, started, sched)
        self.metrics.ticks.labels(status).inc()
        self.metrics.step.set(snap.step + max(n, 1))
        if pub.version is not None:
            self.metrics.plan_version.set(pub.version)
        return self._result(pub.tick_id, snap, pub.version, status, stale, reason,
                            len(adv.arrived) if adv else 0, solve_s, started, sched)

    def _due_steps(self, step: int) -> int:
        """Steps this tick commits: 1, or with the realtime clock the steps up to the wall clock's (bounded)."""
        if self.settings.clock != "realtime":
            return 1
        _, clock = self.store.clock_state()
        elapsed = (utcnow() - clock.epoch).total_seconds() / (clock.step_minutes * 60.0)
        due = math.floor(elapsed + 1e-9)  # the step the wall clock is in: ticks for step..due are due now
        return max(1, min(due - step + 1, self.settings.max_catchup_steps))

    def _result(self, tick_id: int, snap: Snapshot, version: int | None, status: str, stale: bool, reason: str,
                n_arrived: int, solve_s: float, started: datetime, sched: Schedule | None = None) -> dict[str, Any]:
        return {"tick_id": tick_id, "step": snap.step, "plan_version": version, "status": status, "stale": stale,
                "reason": reason, "n_cars": len(snap.problem.cars), "n_arrived": n_arrived,
                "solve_seconds": solve_s, "duration_seconds": (utcnow() - started).total_seconds(),
                "gap": None if sched is None else sched.gap,
                "termination": None if sched is None else sched.status.termination.value}
