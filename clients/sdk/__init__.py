"""Python SDK of the refcart REST API.

>>> from clients.sdk import Refcart                       # doctest: +SKIP
>>> api = Refcart("http://127.0.0.1:8000", token="...")
>>> goal = api.park("cart1", (1.0, 0.5, 0.0))
>>> api.wait(goal.id, timeout=90).state
<GoalState.SUCCEEDED: 'succeeded'>

:class:`Refcart` (sync) and :class:`AsyncRefcart` (async) cover every route; errors are
:class:`RefcartError` subclasses carrying ``status`` and ``reason``.  Live telemetry comes from
``api.telemetry(robot)`` (Server-Sent Events) or :class:`ZenohTelemetry` (straight from Zenoh;
imported lazily so that the REST client never loads Zenoh).
"""

from __future__ import annotations

from typing import Any

from clients.sdk.client import DEFAULT_URL, AsyncRefcart, Refcart
from clients.sdk.errors import (
    ApiError,
    AuthError,
    Conflict,
    ConnectionFailed,
    GoalTimeout,
    InvalidRequest,
    NotFound,
    PlanningFailed,
    RefcartError,
    RobotUnavailable,
    ServiceUnavailable,
)
from clients.sdk.models import (
    Goal,
    GoalMode,
    GoalPage,
    GoalState,
    LiveEvent,
    MapInfo,
    PoseEvent,
    Progress,
    Reversing,
    Robot,
    Status,
    Telemetry,
    Timing,
    TrajectorySamples,
    cusp_indices,
)

__all__ = [
    "DEFAULT_URL", "AsyncRefcart", "Refcart", "ZenohTelemetry",
    "ApiError", "AuthError", "Conflict", "ConnectionFailed", "GoalTimeout", "InvalidRequest", "NotFound",
    "PlanningFailed", "RefcartError", "RobotUnavailable", "ServiceUnavailable",
    "Goal", "GoalMode", "GoalPage", "GoalState", "LiveEvent", "MapInfo", "PoseEvent", "Progress",
    "Reversing", "Robot", "Status", "Telemetry", "Timing",
    "TrajectorySamples", "cusp_indices",
]


def __getattr__(name: str) -> Any:
    if name == "ZenohTelemetry":
        from clients.sdk.zenoh_telemetry import ZenohTelemetry

        return ZenohTelemetry
    raise AttributeError(name)
