from __future__ import annotations

import asyncio
import json
import time
from typing import Annotated, Any

from fastapi import APIRouter, Header, Path, Query, Request, Response
from fastapi.responses import StreamingResponse

from service.deps import LoopDep, SettingsDep, StoreDep
from service.errors import ApiError
from service.schemas import ERRORS, PlanVersionOut, ScheduleOut
from solver_core.loaders.json_format import schedule_from_json

router = APIRouter(prefix="/v1/schedule", tags=["schedule"], responses={404: ERRORS[404], 422: ERRORS[422]})


def _etag(version: int) -> str:
    return f'"plan-{version}"'


@router.get("", response_model=ScheduleOut, responses={304: {"description": "not modified (If-None-Match)"}},
            summary="The whole latest plan: version, status, objective, bound, gap, cost breakdown")
def get_schedule(store: StoreDep, response: Response,
                 if_none_match: Annotated[str | None, Header(max_length=1024)] = None,
                 include_schedule: Annotated[bool, Query(description="include the full solver schedule")] = True,
                 ) -> Any:
    """GET /v1/schedule: the latest plan's summary (ETag / If-None-Match)."""
    row = store.latest_plan()
    if row is None:
        raise ApiError(404, "no_plan_yet", "no plan has been published yet (the loop has not ticked with cars)")
    etag = _etag(row.version)
    if if_none_match is not None:
        tags = {t.strip().removeprefix("W/") for t in if_none_match.split(",")}
        if etag in tags or "*" in tags:
            return Response(status_code=304, headers={"ETag": etag})
    response.headers["ETag"] = etag
    response.headers["Cache-Control"] = "no-cache"
    return ScheduleOut.model_validate({
        **row.summary, "version": row.version, "base_step": row.base_step, "solved_at": row.created_at,
        "stale": row.stale, "reason": row.reason,
        "schedule": store.schedule_of(row) if include_schedule else None})


@router.get("/versions/{version}", response_model=PlanVersionOut,
            summary="A published plan version with the Problem it answers (for audit and replay)")
def get_version(version: Annotated[int, Path(ge=1, le=2**31 - 1)], store: StoreDep) -> Any:
    """GET /v1/schedule/versions/{v}: one plan version with its problem and schedule."""
    row = store.plan(version)
    return PlanVersionOut.model_validate({"version": row.version, "base_step": row.base_step, "stale": row.stale,
                                          "problem": json.loads(row.problem),
                                          "schedule": schedule_from_json(row.schedule)})


@router.get("/events", response_class=StreamingResponse,
            responses={200: {"content": {"text/event-stream": {}}, "description": "server-sent events"}},
            summary="Server-sent events: one `plan` event per new plan version")
async def events(request: Request, loop: LoopDep, store: StoreDep, settings: SettingsDep,
                 max_events: Annotated[int | None, Query(ge=1, le=100_000, description="close after N events")] = None,
                 ) -> StreamingResponse:
    """GET /v1/schedule/events: server-sent events for new plan versions."""
    queue = loop.subscribe()

    async def stream() -> Any:
        """The event stream, with keep-alive comments."""
        sent, last_version = 0, 0
        poll_s = min(settings.sse_heartbeat_s, 2.0)  # a worker not running the loop learns of plans by polling
        quiet_since = time.monotonic()

        async def from_store() -> dict[str, Any] | None:
            latest = await asyncio.to_thread(store.latest_plan)
            if latest is None or latest.version <= last_version:
                return None
            return {"plan_version": latest.version, "step": latest.base_step, "stale": latest.stale,
                    "status": "stale" if latest.stale else "ok"}

        try:
            yield "retry: 3000\n\n"
            while max_events is None or sent < max_events:
                if await request.is_disconnected():
                    break
                ev = await from_store() if sent == 0 and last_version == 0 else None
                if ev is None:
                    try:
                        ev = await asyncio.wait_for(queue.get(), timeout=poll_s)
                    except TimeoutError:
                        ev = await from_store()
                if ev is None or ev["plan_version"] <= last_version:
                    if time.monotonic() - quiet_since >= settings.sse_heartbeat_s:
                        yield ": keep-alive\n\n"
                        quiet_since = time.monotonic()
                    continue
                last_version = ev["plan_version"]
                yield f"event: plan\nid: {ev['plan_version']}\ndata: {json.dumps(ev)}\n\n"
                sent += 1
                quiet_since = time.monotonic()
        finally:
            loop.unsubscribe(queue)

    return StreamingResponse(stream(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})
