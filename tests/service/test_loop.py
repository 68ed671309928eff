"""RhcLoop without HTTP: the realtime clock catches up with the wall clock; stop() waits for a tick."""

from __future__ import annotations

import asyncio
import threading
import time
from datetime import timedelta
from typing import Any

import pytest

from service.db import Meta
from service.loop import RhcLoop
from service.metrics import Metrics
from service.store import Store
from solver_core.problem import Car, CarState, Position
from solver_core.vehicle import Vehicle
from tests.service.conftest import settings_for


def _loop(tmp_path: Any, **kw: Any) -> tuple[Store, RhcLoop]:
    settings = settings_for(f"sqlite:///{tmp_path}/l.sqlite3", **kw)
    store = Store(settings)
    store.init()
    return store, RhcLoop(settings, store, Metrics())


def _age_clock(store: Store, steps: float) -> None:
    """Move the clock's epoch `steps` periods into the past (a restart after downtime)."""
    with store.session.begin() as s:
        row = s.get(Meta, "clock")
        _, clock = store.clock_state(s)
        epoch = clock.epoch - timedelta(minutes=steps * clock.step_minutes)
        row.value = {**row.value, "epoch": epoch.isoformat()}


def test_realtime_tick_commits_the_elapsed_steps(tmp_path: Any) -> None:
    store, loop = _loop(tmp_path, clock="realtime", loop_enabled=False)
    try:
        car = Car("rt", "4", CarState(Position.AT_NODE, 22.0, node="1"), Vehicle(), "1")
        store.create_car(car, idem=None, build_body=lambda *a: {})
        _age_clock(store, 3.5)  # the wall clock is in step 3: steps 0..3 are due
        r = loop._tick_sync()
        assert r["status"] == "ok" and r["step"] == 0, r
        assert store.clock_state()[0] == 4
        assert store.car("rt")["state"]["step"] == 4 and store.car("rt")["state"]["source"] == "plan"
        _age_clock(store, 100)  # far behind: one tick catches up by at most max_catchup_steps
        store.delete_car("rt")
        assert loop._tick_sync()["status"] == "idle" and store.clock_state()[0] == 4 + 12
    finally:
        loop.worker.close()
        store.dispose()


def test_stop_waits_for_the_running_tick(tmp_path: Any) -> None:
    store, loop = _loop(tmp_path, loop_enabled=False)
    done = threading.Event()

    def slow_tick() -> dict[str, Any]:
        time.sleep(1.0)
        done.set()
        return {"plan_version": None}

    loop._tick_sync = slow_tick  # type: ignore[method-assign]
    loop.leader = True

    async def main() -> None:
        tick = asyncio.create_task(loop.manual_tick())
        await asyncio.sleep(0.2)
        tick.cancel()  # the request went away: the thread runs on
        await loop.stop()
        assert done.is_set(), "stop() returned while the tick thread was still running"

    try:
        asyncio.run(main())
    finally:
        store.dispose()


def test_worker_respawns_after_a_kill_outside_the_deadline() -> None:
    """A killed worker is replaced at once; the next solve's deadline does not pay for its imports."""
    import json
    from pathlib import Path

    from service.worker import SolverWorker, SolveTimeout
    from solver_core.loaders.json_format import ProblemDoc

    doc = json.loads((Path(__file__).resolve().parents[2] / "solver_core/data/example.json").read_text())
    doc["horizon"] = 12
    problem = ProblemDoc.model_validate(doc).to_problem()
    w = SolverWorker("test")
    try:
        w.start()
        first = w._proc
        with pytest.raises(SolveTimeout):
            w.solve(problem, "exact", 5.0, 0.001)  # far too short: killed
        assert w.kills == 1
        t0 = time.monotonic()
        while (w._proc is None or w._proc is first) and time.monotonic() - t0 < 60:
            time.sleep(0.05)
        assert w._proc is not None and w._proc is not first and w._proc.is_alive()  # re-spawned without a call
        w.start()  # wait until it has imported the solvers
        sched = w.solve(problem, "exact", 5.0, 5.0)  # a solve this small fits well in 5 s once imported
        assert sched.cars
    finally:
        w.close()


def test_loop_worker_warm_starts_consecutive_ticks(data_dir: Any) -> None:
    """The loop's worker process keeps the last tick's prices and plans: the second `auto` solve of
    an advanced snapshot starts from them; a one-shot worker never does."""
    from service.worker import SolverWorker
    from solver_core.rhc import advance
    from solver_core.scenarios import irish

    p0 = irish(30, seed=8)
    loop_w, oneshot = SolverWorker("loop-test", warm_ticks=True), SolverWorker("oneshot-test")
    try:
        s0 = loop_w.solve(p0, "auto", 3.0, 60.0)
        p1 = advance(p0, s0, 1)
        s1 = loop_w.solve(p1, "auto", 3.0, 60.0)
        assert any("warm start:" in n for n in s1.notes) and not any("warm start:" in n for n in s0.notes)
        assert not any("gave no plan" in n for n in s0.notes + s1.notes)  # the search child forked from the worker
        oneshot.solve(p0, "auto", 3.0, 60.0)
        s1_cold = oneshot.solve(p1, "auto", 3.0, 60.0)
        assert not any("warm start:" in n for n in s1_cold.notes)
    finally:
        loop_w.close()
        oneshot.close()
