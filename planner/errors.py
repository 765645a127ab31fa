"""One typed exception tree for the planner layer.

Every error carries a :class:`ErrorCode` in ``.code``; the service maps codes to HTTP
status codes in one place, the CLI prints ``str(exc)`` as one line.
"""

from __future__ import annotations

from enum import StrEnum


class ErrorCode(StrEnum):
    """Machine-readable reason of a planning failure."""

    START_IN_COLLISION = "START_IN_COLLISION"
    GOAL_IN_COLLISION = "GOAL_IN_COLLISION"
    OUT_OF_BOUNDS = "OUT_OF_BOUNDS"
    NO_PATH_FOUND = "NO_PATH_FOUND"
    INVALID_INPUT = "INVALID_INPUT"
    REFERENCE_TOO_LONG = "REFERENCE_TOO_LONG"


class PlannerError(Exception):
    """Base of every planner error; ``.code`` is an :class:`ErrorCode` (a ``str``)."""

    code: ErrorCode = ErrorCode.INVALID_INPUT

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.field = field  # name of the offending input, when there is one

    def to_dict(self) -> dict:
        """JSON-ready ``{"code", "message", "field"}``."""
        return {"code": self.code.value, "message": self.message, "field": self.field}


class StartInCollision(PlannerError):
    """The start pose's footprint touches an obstacle (or leaves the map)."""

    code = ErrorCode.START_IN_COLLISION


class GoalInCollision(PlannerError):
    """The goal pose's footprint touches an obstacle (or leaves the map)."""

    code = ErrorCode.GOAL_IN_COLLISION


class OutOfBounds(PlannerError):
    """The start or goal point lies outside the map bounds."""

    code = ErrorCode.OUT_OF_BOUNDS


class NoPathFound(PlannerError):
    """No collision-free path was found within the time budget."""

    code = ErrorCode.NO_PATH_FOUND


class InvalidInput(PlannerError, ValueError):
    """Malformed input: a bad pose, limits, map file or option."""

    code = ErrorCode.INVALID_INPUT


class ReferenceTooLong(PlannerError):
    """The reference would last longer than the caller's cap (found before it is sampled)."""

    code = ErrorCode.REFERENCE_TOO_LONG
