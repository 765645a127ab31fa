"""The SDK's exception tree, and the one place an HTTP answer becomes an exception.

Every error raised by :class:`clients.sdk.Refcart` and :class:`clients.sdk.AsyncRefcart`
is a :class:`RefcartError`.  Errors that come from the service carry the HTTP ``status``
and the service's ``reason`` code (``GOAL_IN_COLLISION``, ``ROBOT_OFFLINE``, ...); a
422 also carries the offending ``field``.
"""

from __future__ import annotations

from typing import Any

#: Reason codes that mean "the planner refused this goal".
PLANNING_REASONS = frozenset(
    {"START_IN_COLLISION", "GOAL_IN_COLLISION", "OUT_OF_BOUNDS", "NO_PATH_FOUND", "INVALID_INPUT",
     "PLAN_TIMEOUT", "PLANNER_ERROR"}
)


class RefcartError(Exception):
    """Base of every SDK error.

    Attributes
    ----------
    status : int or None
        HTTP status of the answer (None when no answer was received).
    reason : str or None
        Machine-readable reason code from the service, e.g. ``"ROBOT_UNKNOWN"``.
    detail : str
        Human-readable explanation.
    field : str or None
        For validation errors, the dotted path of the offending field (``"pose.2"``).
    body : Any
        The decoded answer body, for anything not covered above.
    """

    def __init__(
        self,
        detail: str,
        *,
        status: int | None = None,
        reason: str | None = None,
        field: str | None = None,
        body: Any = None,
    ) -> None:
        self.detail = detail
        self.status = status
        self.reason = reason
        self.field = field
        self.body = body
        super().__init__(self._one_line())

    def _one_line(self) -> str:
        parts = []
        if self.status is not None:
            parts.append(f"HTTP {self.status}")
        if self.reason:
            parts.append(self.reason)
        head = " ".join(parts)
        text = self.detail
        if self.field and self.field not in text:
            text = f"{self.field}: {text}"
        return f"{head}: {text}" if head else text


class ConnectionFailed(RefcartError):
    """The service could not be reached (refused, DNS, timeout before an answer)."""


class ApiError(RefcartError):
    """The service answered with an error status."""


class AuthError(ApiError):
    """401/403: missing or wrong bearer token."""


class NotFound(ApiError):
    """404: no such goal or robot."""


class InvalidRequest(ApiError):
    """422 (or 400): the request was rejected by validation; ``field`` names the culprit."""


class PlanningFailed(ApiError):
    """The planner could not produce a trajectory (reason in :data:`PLANNING_REASONS`)."""


class RobotUnavailable(ApiError):
    """The robot is unknown or offline (``ROBOT_UNKNOWN``, ``ROBOT_OFFLINE``)."""


class Conflict(ApiError):
    """409: the request conflicts with the goal's state (e.g. cancelling a finished goal)."""


class ServiceUnavailable(ApiError):
    """503: the service is not ready (Zenoh down, planner pool starting)."""


class GoalTimeout(RefcartError):
    """``wait()`` gave up before the goal reached a terminal state; ``goal`` is the last state seen."""

    def __init__(self, detail: str, goal: Any = None) -> None:
        super().__init__(detail, reason="WAIT_TIMEOUT")
        self.goal = goal


def _field_from_loc(loc: Any) -> str | None:
    if not isinstance(loc, list | tuple):
        return None
    parts = [str(p) for p in loc]
    if parts and parts[0] in ("body", "query", "path", "header"):
        parts = parts[1:]
    return ".".join(parts) or None


def _parse_body(body: Any) -> tuple[str | None, str, str | None]:
    """Extract (reason, detail, field) from any of the error shapes the service may send."""
    reason: str | None = None
    field: str | None = None
    detail = ""
    if isinstance(body, dict):
        inner = body.get("error") if isinstance(body.get("error"), dict) else body
        reason = inner.get("reason") or inner.get("code")
        field = inner.get("field")
        d = inner.get("detail", inner.get("message", ""))
        if isinstance(d, list):  # FastAPI's default validation list
            first = d[0] if d else {}
            if isinstance(first, dict):
                field = field or _field_from_loc(first.get("loc"))
                detail = str(first.get("msg", ""))
            else:
                detail = str(first)
        elif isinstance(d, dict):
            reason = reason or d.get("reason") or d.get("code")
            field = field or d.get("field")
            detail = str(d.get("detail", d.get("message", "")))
        else:
            detail = str(d) if d is not None else ""
        errors = inner.get("errors")
        if not field and isinstance(errors, list) and errors and isinstance(errors[0], dict):
            field = errors[0].get("field") or _field_from_loc(errors[0].get("loc"))
            detail = detail or str(errors[0].get("msg", errors[0].get("message", "")))
    elif isinstance(body, str):
        detail = body.strip()
    if not isinstance(reason, str):
        reason = None
    if field is not None and not isinstance(field, str):
        field = _field_from_loc(field) or str(field)
    return reason, detail, field


def error_from_response(status: int, body: Any) -> ApiError:
    """Map an HTTP error answer to the matching :class:`ApiError` subclass (the one mapping)."""
    reason, detail, field = _parse_body(body)
    detail = detail or f"request failed with HTTP {status}"
    cls: type[ApiError]
    if status in (401, 403):
        cls = AuthError
    elif reason in PLANNING_REASONS:
        cls = PlanningFailed
    elif reason in ("ROBOT_UNKNOWN", "ROBOT_OFFLINE"):
        cls = RobotUnavailable
    elif status == 404:
        cls = NotFound
    elif status in (400, 422):
        cls = InvalidRequest
    elif status == 409:
        cls = Conflict
    elif status == 503:
        cls = ServiceUnavailable
    else:
        cls = ApiError
    return cls(detail, status=status, reason=reason, field=field, body=body)
