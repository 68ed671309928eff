"""RFC 9457 `application/problem+json` errors with a stable `code` and the offending `field`."""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from solver_core.errors import ModelError

log = logging.getLogger("service.errors")
PROBLEM_JSON = "application/problem+json"


class ApiError(Exception):
    """An error the API reports as problem+json."""

    def __init__(self, status: int, code: str, detail: str, *, field: str | None = None, title: str | None = None,
                 errors: list[dict[str, str]] | None = None, headers: dict[str, str] | None = None) -> None:
        super().__init__(detail)
        self.status, self.code, self.detail, self.field = status, code, detail, field
        self.title = title or _TITLES.get(status, "Error")
        self.errors = errors or ([{"field": field, "reason": detail}] if field else [])
        self.headers = headers


_TITLES = {400: "Bad request", 401: "Unauthorized", 404: "Not found", 405: "Method not allowed",
           406: "Not acceptable", 409: "Conflict", 413: "Content too large", 415: "Unsupported media type",
           422: "Unprocessable content", 500: "Internal error", 503: "Service unavailable"}


def problem_body(status: int, code: str, detail: str, field: str | None = None, title: str | None = None,
                 errors: list[dict[str, str]] | None = None, instance: str | None = None) -> dict[str, Any]:
    return {"type": f"https://evsched.dev/problems/{code}", "title": title or _TITLES.get(status, "Error"),
            "status": status, "code": code, "detail": detail, "field": field, "errors": errors or [],
            "instance": instance}


def problem_response(status: int, code: str, detail: str, field: str | None = None, *,
                     errors: list[dict[str, str]] | None = None, headers: dict[str, str] | None = None,
                     instance: str | None = None) -> JSONResponse:
    return JSONResponse(problem_body(status, code, detail, field, errors=errors, instance=instance),
                        status_code=status, media_type=PROBLEM_JSON, headers=headers)


def model_error(exc: ModelError, prefix: str = "") -> ApiError:
    field = exc.field
    if prefix and field.startswith(prefix):
        field = field[len(prefix):].lstrip(".")
    return ApiError(422, "invalid_model", exc.reason, field=field or None)


_LOCATIONS = {"body", "query", "path", "header", "cookie"}


def _field(loc: tuple[Any, ...]) -> tuple[str, str]:
    where = str(loc[0]) if loc and loc[0] in _LOCATIONS else "body"
    parts = loc[1:] if loc and loc[0] in _LOCATIONS else loc
    out = ""
    for p in parts:
        if isinstance(p, int):
            out += f"[{p}]"
        else:
            out += f".{p}" if out else str(p)
    return where, out or where


def install_handlers(app: FastAPI) -> None:
    @app.exception_handler(ApiError)
    async def _api(request: Request, exc: ApiError) -> JSONResponse:
        return problem_response(exc.status, exc.code, exc.detail, exc.field, errors=exc.errors, headers=exc.headers,
                                instance=request.url.path)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = []
        for e in exc.errors():
            where, field = _field(tuple(e.get("loc", ())))
            errors.append({"field": field, "in": where, "reason": str(e.get("msg", "invalid"))})
        first = errors[0] if errors else {"field": None, "reason": "invalid request"}
        code = "invalid_json" if any(e.get("type") == "json_invalid" for e in exc.errors()) else "validation_error"
        return problem_response(422, code, f"{first['field']}: {first['reason']}", first["field"],
                                errors=errors, instance=request.url.path)

    @app.exception_handler(ModelError)
    async def _model(request: Request, exc: ModelError) -> JSONResponse:
        return problem_response(422, "invalid_model", exc.reason, exc.field, instance=request.url.path)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        code = {404: "not_found", 405: "method_not_allowed", 401: "unauthorized", 400: "bad_request",
                413: "too_large", 406: "not_acceptable", 415: "unsupported_media_type"}.get(exc.status_code,
                                                                                       "http_error")
        status = exc.status_code if exc.status_code < 500 else 503
        if status == 400:  # an unparseable body (bad encoding...): reported like invalid JSON, with the field
            return problem_response(422, "invalid_body", str(exc.detail), "body", instance=request.url.path)
        return problem_response(status, code, str(exc.detail), headers=getattr(exc, "headers", None),
                                instance=request.url.path)

    @app.exception_handler(Exception)
    async def _any(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return problem_response(500, "internal_error", "internal error (logged)", instance=request.url.path)
