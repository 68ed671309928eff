"""FastAPI dependencies (Annotated), reading the app's state."""

from __future__ import annotations

import secrets
from typing import Annotated

from fastapi import Depends, Header, Request

from service.errors import ApiError
from service.loop import RhcLoop
from service.metrics import Metrics
from service.settings import Settings
from service.store import Store


def get_store(request: Request) -> Store:
    return request.app.state.store


def get_loop(request: Request) -> RhcLoop:
    return request.app.state.loop


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_metrics(request: Request) -> Metrics:
    return request.app.state.metrics


def require_admin(request: Request, x_api_key: Annotated[str | None, Header(description="admin key")] = None) -> None:
    key = request.app.state.settings.api_key
    if key and not (x_api_key and secrets.compare_digest(x_api_key, key)):
        raise ApiError(401, "unauthorized", "admin endpoint: a valid X-API-Key header is required",
                       field="X-API-Key")


StoreDep = Annotated[Store, Depends(get_store)]
LoopDep = Annotated[RhcLoop, Depends(get_loop)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
MetricsDep = Annotated[Metrics, Depends(get_metrics)]
Admin = Depends(require_admin)
