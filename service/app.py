"""The app factory: `create_app(settings)` wires store, loop, workers, routes, errors and limits."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI

from service.errors import install_handlers, problem_body
from service.loop import RhcLoop
from service.metrics import Metrics
from service.routes import cars, health, network, rhc, schedule, solve, stations
from service.settings import Settings
from service.store import Store
from service.worker import SolverWorker

log = logging.getLogger("service")


class BodyLimit:
    """Pure ASGI middleware: request bodies above `limit` bytes get 413 problem+json."""

    def __init__(self, app: Any, limit: int) -> None:
        self.app, self.limit = app, limit

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        length = None
        for k, v in scope.get("headers", []):
            if k == b"content-length":
                try:
                    length = int(v)
                except ValueError:
                    length = None
        if length is not None and length > self.limit:
            return await self._reject(send)
        chunks: list[bytes] = []
        size = 0
        more = True
        while more:
            msg = await receive()
            if msg["type"] == "http.disconnect":
                return None
            body = msg.get("body", b"")
            size += len(body)
            if size > self.limit:
                return await self._reject(send)
            chunks.append(body)
            more = msg.get("more_body", False)
        data = b"".join(chunks)
        sent = False

        async def replay() -> dict[str, Any]:
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": data, "more_body": False}
            return await receive()

        return await self.app(scope, replay, send)

    async def _reject(self, send: Any) -> None:
        import json

        body = json.dumps(problem_body(413, "body_too_large", f"request body larger than {self.limit} bytes",
                                       "body")).encode()
        await send({"type": "http.response.start", "status": 413,
                    "headers": [(b"content-type", b"application/problem+json"),
                                (b"content-length", str(len(body)).encode()), (b"connection", b"close")]})
        await send({"type": "http.response.body", "body": body})


def create_app(settings: Settings | None = None) -> FastAPI:
    """The FastAPI app: store, loop and solver workers started in the lifespan, routes, error handlers."""
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        store = Store(settings)
        store.init()
        metrics = Metrics()
        loop = RhcLoop(settings, store, metrics)
        app.state.store, app.state.metrics, app.state.loop = store, metrics, loop
        app.state.oneshot = SolverWorker("oneshot")
        app.state.oneshot.start_background()  # imported before the first POST /v1/solve, not during it
        loop.start()
        try:
            yield
        finally:
            await loop.stop()
            await asyncio.to_thread(app.state.oneshot.close)
            store.dispose()

    app = FastAPI(
        title="evsched",
        version="0.1.0",
        summary="Aggregate-cost charge scheduling for EVs: submit cars, read plans re-solved every period",
        description=(
            "A background receding-horizon loop re-solves the plan every sampling period (or on "
            "`POST /v1/rhc/tick` with the manual clock). Errors are `application/problem+json` with a "
            "stable `code` and the offending `field`."
        ),
        lifespan=lifespan,
    )
    app.state.settings = settings
    install_handlers(app)
    for r in (network.router, cars.router, stations.router, schedule.router, solve.router, rhc.router, health.router):
        app.include_router(r)
    app.add_middleware(BodyLimit, limit=settings.max_body_bytes)
    return app
