"""The one mapping from the service's errors (:mod:`service.errors`) to HTTP responses.

:data:`HTTP_STATUS` (by class) and :data:`PLANNER_STATUS` (by planner code) are read by
:func:`http_status`, and :func:`install_error_handlers` writes every error as an ``ErrorOut`` body.
"""

from __future__ import annotations

import logging
from http import HTTPStatus

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from service.api.schemas import ErrorOut, FieldError
from service.errors import (
    Conflict,
    InvalidRequest,
    NotFound,
    PlanningFailed,
    PlanTimeout,
    ServiceError,
    StorageFull,
    Unauthorized,
    Unavailable,
)

log = logging.getLogger("refcart.service")


# ------------------------------------------------------------------------------- the one mapping

#: exception class -> HTTP status; the most derived class listed wins (see :func:`http_status`)
HTTP_STATUS: dict[type[ServiceError], int] = {
    ServiceError: 500,
    Unauthorized: 401,
    NotFound: 404,
    Conflict: 409,
    InvalidRequest: 422,
    PlanningFailed: 422,
    Unavailable: 503,
    PlanTimeout: 504,
    StorageFull: 507,  # Insufficient Storage (RFC 4918): the goal log cannot grow
}

#: planner.errors.PlannerError.code -> HTTP status (a planner code not listed: 422)
PLANNER_STATUS: dict[str, int] = {
    "START_IN_COLLISION": 409,  # the robot's current pose is the problem, not the request
    "GOAL_IN_COLLISION": 422,
    "OUT_OF_BOUNDS": 422,
    "NO_PATH_FOUND": 422,
    "INVALID_INPUT": 422,
    "REFERENCE_TOO_LONG": 422,  # over Settings.reference_duration_cap, found before it is sampled
}


def http_status(exc: ServiceError) -> int:
    """The HTTP status answering ``exc``."""
    if isinstance(exc, PlanningFailed):
        return PLANNER_STATUS.get(exc.code, HTTP_STATUS[PlanningFailed])
    return next(HTTP_STATUS[c] for c in type(exc).__mro__ if c in HTTP_STATUS)


def _request_field(planner_field: str | None) -> str | None:
    """The goal body's field a planner error names (its ``goal`` is the body's ``pose``, a ``via.<k>`` the
    body's), or None (the start is the robot's pose, not the request's)."""
    if planner_field == "goal":
        return "pose"
    if planner_field is not None and (planner_field == "via" or planner_field.startswith("via.")):
        return planner_field
    return None


def _field_name(loc: tuple | list) -> str:
    parts = [str(p) for p in loc]
    if parts and parts[0] in ("body", "query", "path", "header"):
        parts = parts[1:] or parts
    return ".".join(parts) or "body"


def _response(status: int, body: ErrorOut, headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse(body.model_dump(exclude_none=True), status_code=status, headers=headers)


def install_error_handlers(app: FastAPI) -> None:
    """Register the handlers that turn every exception into an ``ErrorOut`` JSON body."""

    @app.exception_handler(ServiceError)
    async def _service_error(_: Request, exc: ServiceError) -> JSONResponse:
        errors = None
        if isinstance(exc, InvalidRequest):
            errors = [FieldError(field=exc.field, message=exc.detail, type=exc.code.lower())]
        elif isinstance(exc, PlanningFailed) and _request_field(exc.field):
            errors = [FieldError(field=_request_field(exc.field), message=exc.detail, type=exc.code.lower())]
        status = http_status(exc)
        headers = {"WWW-Authenticate": "Bearer"} if status == 401 else None
        return _response(status, ErrorOut(code=exc.code, detail=exc.detail, errors=errors), headers)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(_: Request, exc: RequestValidationError) -> JSONResponse:
        errors = []
        for e in exc.errors():
            loc, msg, typ = tuple(e.get("loc", ())), str(e.get("msg", "")), str(e.get("type"))
            if typ == "json_invalid":  # loc is ("body", <character offset>)
                err = (e.get("ctx") or {}).get("error")
                msg = f"{msg} at character {loc[-1]}" + (f" ({err})" if err else "")
                loc = ("body",)
            elif typ in ("union_tag_invalid", "union_tag_not_found"):  # name the discriminator field
                loc = (*loc, str((e.get("ctx") or {}).get("discriminator", "")).strip("'"))
            errors.append(FieldError(field=_field_name(loc), message=msg, type=typ))
        detail = "; ".join(f"{e.field}: {e.message}" for e in errors) or "invalid request"
        return _response(422, ErrorOut(code="VALIDATION_ERROR", detail=detail, errors=errors))

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(_: Request, exc: StarletteHTTPException) -> JSONResponse:
        try:
            code = HTTPStatus(exc.status_code).name
        except ValueError:
            code = "HTTP_ERROR"
        body = ErrorOut(code=code, detail=str(exc.detail))
        return _response(exc.status_code, body, getattr(exc, "headers", None))

    @app.exception_handler(Exception)
    async def _unexpected(_: Request, exc: Exception) -> JSONResponse:
        log.exception("unexpected error: %s", exc)
        return _response(500, ErrorOut(code="INTERNAL", detail="internal error (see the service log)"))
