"""The service's exception tree and its one mapping to HTTP responses.

Every error a route can raise is a :class:`ServiceError` carrying a stable reason ``code``; planner
errors arrive as their ``code`` (``START_IN_COLLISION`` …) and are mapped by :data:`PLANNER_STATUS`.
:func:`install_error_handlers` is the only place where exceptions become HTTP status codes.
"""

from __future__ import annotations

import logging
from http import HTTPStatus

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

log = logging.getLogger("refcart.service")

# planner.errors.PlannerError.code -> HTTP status
PLANNER_STATUS: dict[str, int] = {
    "START_IN_COLLISION": 409,  # the robot's current pose is the problem, not the request
    "GOAL_IN_COLLISION": 422,
    "OUT_OF_BOUNDS": 422,
    "NO_PATH_FOUND": 422,
    "INVALID_INPUT": 422,
}


class ServiceError(Exception):
    """Base of every error the service answers with; ``code`` is the reason code."""

    status: int = 500
    code: str = "INTERNAL"

    def __init__(self, detail: str, *, code: str | None = None, status: int | None = None) -> None:
        super().__init__(detail)
        self.detail = detail
        if code is not None:
            self.code = code
        if status is not None:
            self.status = status


class Unauthorized(ServiceError):
    status, code = 401, "UNAUTHORIZED"


class RobotUnknown(ServiceError):
    status, code = 404, "ROBOT_UNKNOWN"


class RobotOffline(ServiceError):
    status, code = 409, "ROBOT_OFFLINE"


class PoseStale(ServiceError):
    status, code = 409, "POSE_STALE"


class GoalNotFound(ServiceError):
    status, code = 404, "GOAL_NOT_FOUND"


class GoalNotActive(ServiceError):
    status, code = 409, "GOAL_NOT_ACTIVE"


class InvalidRequest(ServiceError):
    """A body that passed the schema but is refused by a deeper check (law conditions, map)."""

    status, code = 422, "VALIDATION_ERROR"

    def __init__(self, detail: str, *, field: str, code: str | None = None) -> None:
        super().__init__(detail, code=code)
        self.field = field


class PlanningFailed(ServiceError):
    """The planner refused or failed; ``code`` is the planner's."""

    def __init__(self, code: str, detail: str) -> None:
        super().__init__(detail, code=code, status=PLANNER_STATUS.get(code, 422))


class PlanTimeout(ServiceError):
    status, code = 504, "PLAN_TIMEOUT"


class PlannerUnavailable(ServiceError):
    status, code = 503, "PLANNER_UNAVAILABLE"


class TransportUnavailable(ServiceError):
    status, code = 503, "ZENOH_UNAVAILABLE"


def _field_name(loc: tuple | list) -> str:
    parts = [str(p) for p in loc]
    if parts and parts[0] in ("body", "query", "path", "header"):
        parts = parts[1:] or parts
    return ".".join(parts) or "body"


def _body(code: str, detail: str, errors: list[dict] | None = None) -> dict:
    out: dict = {"code": code, "detail": detail}
    if errors is not None:
        out["errors"] = errors
    return out


def install_error_handlers(app: FastAPI) -> None:
    """Register the handlers that turn every exception into an ``ErrorOut`` JSON body."""

    @app.exception_handler(ServiceError)
    async def _service_error(_: Request, exc: ServiceError) -> JSONResponse:
        errors = None
        if isinstance(exc, InvalidRequest):
            errors = [{"field": exc.field, "message": exc.detail, "type": exc.code.lower()}]
        headers = {"WWW-Authenticate": "Bearer"} if exc.status == 401 else None
        return JSONResponse(_body(exc.code, exc.detail, errors), status_code=exc.status, headers=headers)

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
            errors.append({"field": _field_name(loc), "message": msg, "type": typ})
        detail = "; ".join(f"{e['field']}: {e['message']}" for e in errors) or "invalid request"
        return JSONResponse(_body("VALIDATION_ERROR", detail, errors), status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(_: Request, exc: StarletteHTTPException) -> JSONResponse:
        try:
            code = HTTPStatus(exc.status_code).name
        except ValueError:
            code = "HTTP_ERROR"
        return JSONResponse(
            _body(code, str(exc.detail)), status_code=exc.status_code, headers=getattr(exc, "headers", None)
        )

    @app.exception_handler(Exception)
    async def _unexpected(_: Request, exc: Exception) -> JSONResponse:
        log.exception("unexpected error: %s", exc)
        return JSONResponse(_body("INTERNAL", "internal error (see the service log)"), status_code=500)
