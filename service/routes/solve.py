"""POST /v1/solve: a one-shot solve of a full Problem document in the one-shot worker process."""

from __future__ import annotations

import asyncio
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response

from service.deps import MetricsDep, SettingsDep
from service.errors import ApiError, model_error
from service.schemas import ERRORS, ProblemDetail
from service.worker import SolveFailed, SolveTimeout
from solver_core.errors import ModelError
from solver_core.loaders.json_format import ProblemDoc, schedule_to_json
from solver_core.problem import Problem
from solver_core.rhc import default_solver_name
from solver_core.schedule import Schedule, Status, TerminationCondition

router = APIRouter(prefix="/v1", tags=["solve"], responses={413: ERRORS[413], 422: ERRORS[422], 409: ERRORS[409]})
BUSY_WAIT_S = 1.0  # a request waits this long for the one-shot worker, then gets 503 'busy'
_BUSY = {"model": ProblemDetail, "content": {"application/problem+json": {}},
         "description": "a one-shot solve is already running; retry later"}


def _to_problem(doc: ProblemDoc) -> Problem:
    try:
        return doc.to_problem()
    except ModelError as exc:
        raise model_error(exc) from exc


def _gate(request: Request) -> asyncio.Lock:
    gate = getattr(request.app.state, "oneshot_gate", None)
    if gate is None:
        gate = request.app.state.oneshot_gate = asyncio.Lock()
    return gate


@router.post("/solve", response_model=Schedule, responses={503: _BUSY},
             summary="One-shot solve of a full Problem document (stateless); 503 'busy' when one is running")
async def solve(doc: ProblemDoc, request: Request, settings: SettingsDep, metrics: MetricsDep,
                time_limit: Annotated[float | None, Query(gt=0, le=3600, description="seconds (<= the budget)")] = None,
                ) -> Any:
    if len(doc.cars) > settings.max_solve_cars:
        raise ApiError(413, "problem_too_large", f"{len(doc.cars)} cars > {settings.max_solve_cars}", field="cars")
    if doc.horizon > settings.max_solve_horizon:
        raise ApiError(413, "problem_too_large", f"horizon {doc.horizon} > {settings.max_solve_horizon}",
                       field="horizon")
    if len(doc.network.nodes) > settings.max_solve_nodes:
        raise ApiError(413, "problem_too_large", f"{len(doc.network.nodes)} nodes > {settings.max_solve_nodes}",
                       field="network.nodes")
    """Solve `doc` within the time budget; the model building and serialisation run off the event loop."""
    problem = await asyncio.to_thread(_to_problem, doc)
    limit = min(time_limit or settings.time_budget_s, settings.time_budget_s)
    worker = request.app.state.oneshot
    name = default_solver_name()
    gate = _gate(request)
    try:
        await asyncio.wait_for(gate.acquire(), BUSY_WAIT_S)
    except TimeoutError:
        metrics.oneshot.labels("busy").inc()
        raise ApiError(503, "busy", "a one-shot solve is already running; retry later",
                       headers={"Retry-After": str(max(1, round(limit)))}) from None
    try:
        sched = await asyncio.to_thread(worker.solve, problem, name, limit, limit + settings.kill_grace_s)
        metrics.oneshot.labels("ok").inc()
    except (SolveTimeout, SolveFailed) as exc:
        metrics.oneshot.labels("failed").inc()
        sched = Schedule(solver=name, status=Status(TerminationCondition.ERROR, str(exc).splitlines()[0][:500]),
                         objective=None, bound=None, gap=None, wall_seconds=limit, horizon=problem.horizon,
                         step_minutes=problem.step_minutes, energy_step_kwh=problem.energy_step_kwh)
    finally:
        gate.release()
    body = await asyncio.to_thread(schedule_to_json, sched, indent=None)
    return Response(content=body, media_type="application/json")
