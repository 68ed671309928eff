from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query

from service.deps import Admin, LoopDep, StoreDep
from service.schemas import ERRORS, RunList, RunOut, TickOut

router = APIRouter(prefix="/v1/rhc", tags=["rhc"], responses={422: ERRORS[422]})


@router.post("/tick", response_model=TickOut, dependencies=[Admin], responses={409: ERRORS[409]},
             summary="Run one tick now (manual clock; admin). 409 when this process is not the loop leader")
async def tick(loop: LoopDep) -> Any:
    """POST /v1/rhc/tick: run one tick now."""
    return await loop.manual_tick()


@router.get("/runs", response_model=RunList, summary="Recent ticks with status, duration and gap")
def runs(store: StoreDep, limit: Annotated[int, Query(ge=1, le=1000)] = 50) -> Any:
    """GET /v1/rhc/runs: recent ticks."""
    return RunList(items=[RunOut.model_validate(r, from_attributes=True) for r in store.ticks(limit)])
