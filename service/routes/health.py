from __future__ import annotations

import time
from datetime import timedelta
from typing import Any

from fastapi import APIRouter, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from service.db import utcnow
from service.deps import LoopDep, MetricsDep, SettingsDep, StoreDep
from service.schemas import Health, Ready

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health, summary="Alive")
def healthz() -> Health:
    """Liveness: the process answers."""
    return Health()


@router.get("/readyz", response_model=Ready, responses={503: {"model": Ready, "description": "not ready"}},
            summary="Ready: network loaded, loop alive, last good solve recent")
def readyz(store: StoreDep, loop: LoopDep, settings: SettingsDep, response: Response) -> Any:
    """Readiness: store reachable, loop alive and recent enough."""
    checks: dict[str, bool] = {}
    detail = []
    try:
        store.network()
        checks["network"] = True
    except Exception as exc:
        checks["network"] = False
        detail.append(f"network: {exc}")
    checks["loop"] = (loop.alive or not settings.loop_enabled)
    step, _ = store.clock_state()
    last = store.last_good_tick()
    if settings.clock == "manual" or not loop.leader:
        checks["recent_solve"] = True  # manual: ticks come on demand; followers: the leader solves
    else:
        max_age = settings.ready_max_age_periods * loop.period_s + settings.time_budget_s + settings.kill_grace_s
        started_recently = time.monotonic() - loop.started_at < max_age
        fin = last.finished_at if last is not None else None
        if fin is not None and fin.tzinfo is None:
            from datetime import UTC

            fin = fin.replace(tzinfo=UTC)
        checks["recent_solve"] = started_recently or (fin is not None and utcnow() - fin < timedelta(seconds=max_age))
    ready = all(checks.values())
    if not ready:
        response.status_code = 503
    return Ready(ready=ready, leader=loop.leader, clock=settings.clock, step=step, checks=checks,
                 plan_version=store.latest_version(), detail="; ".join(detail))


@router.get("/metrics", response_class=Response, responses={200: {"content": {"text/plain": {}}}},
            summary="Prometheus metrics")
def metrics(metrics: MetricsDep, store: StoreDep) -> Response:
    """Prometheus metrics."""
    counts = store.car_counts()
    for state in ("active", "arrived", "deleted"):
        metrics.cars.labels(state).set(counts.get(state, 0))
    return Response(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)
