"""The service's exception tree: each error has a stable reason ``code`` and no knowledge of HTTP.

:mod:`service.api.errors` is the one place where an error becomes an HTTP status (the right column).

::

    ServiceError                      INTERNAL             500
    ├── Unauthorized                  UNAUTHORIZED         401
    ├── NotFound                                           404
    │   ├── RobotUnknown              ROBOT_UNKNOWN
    │   ├── GoalNotFound              GOAL_NOT_FOUND
    │   └── NoTrajectory              NO_TRAJECTORY
    ├── Conflict                                           409
    │   ├── RobotOffline              ROBOT_OFFLINE
    │   ├── PoseStale                 POSE_STALE
    │   ├── GoalNotActive             GOAL_NOT_ACTIVE
    │   ├── GoalOccupied              GOAL_OCCUPIED
    │   └── RobotBusy                 ROBOT_BUSY           (a YIELD goal refused inside the service)
    ├── InvalidRequest                VALIDATION_ERROR     422  (names a field)
    │   ├── LawInvalid                LAW_INVALID
    │   ├── LimitAboveTracker         LIMIT_ABOVE_TRACKER
    │   ├── ReferenceTooLarge         REFERENCE_TOO_LARGE
    │   └── MapInvalid                MAP_INVALID
    ├── PlanningFailed                the planner's code   PLANNER_STATUS (422, START_IN_COLLISION 409)
    ├── Unavailable                                        503
    │   ├── PlannerUnavailable        PLANNER_UNAVAILABLE
    │   ├── TransportUnavailable      ZENOH_UNAVAILABLE
    │   └── PlanTimeout               PLAN_TIMEOUT         504
    └── StorageFull                   STORAGE_FULL         507
"""

from __future__ import annotations


class ServiceError(Exception):
    """Base of every error the service answers with; ``code`` is the reason code."""

    code: str = "INTERNAL"

    def __init__(self, detail: str) -> None:
        super().__init__(detail)
        self.detail = detail


class Unauthorized(ServiceError):
    code = "UNAUTHORIZED"


class NotFound(ServiceError):
    """The thing named in the path does not exist."""

    code = "NOT_FOUND"


class RobotUnknown(NotFound):
    code = "ROBOT_UNKNOWN"


class GoalNotFound(NotFound):
    code = "GOAL_NOT_FOUND"


class NoTrajectory(NotFound):
    """A park or point goal: nothing was planned."""

    code = "NO_TRAJECTORY"


class Conflict(ServiceError):
    """The request is valid but the state of a robot or goal refuses it."""

    code = "CONFLICT"


class RobotOffline(Conflict):
    code = "ROBOT_OFFLINE"


class PoseStale(Conflict):
    code = "POSE_STALE"


class GoalNotActive(Conflict):
    code = "GOAL_NOT_ACTIVE"


class GoalOccupied(Conflict):
    """The goal's final pose lies in another cart's held footprint (service.traffic; the detail names it,
    ``blocking`` lists the carts)."""

    code = "GOAL_OCCUPIED"

    def __init__(self, detail: str, blocking: tuple[str, ...] = ()) -> None:
        super().__init__(detail)
        self.blocking = tuple(blocking)


class NotPausable(Conflict):
    """A pause asked of a robot whose active goal cannot be held in place (a park or point goal, or a
    path goal with no fresh pose of its cart): nothing was changed."""

    code = "NOT_PAUSABLE"


class RobotBusy(Conflict):
    """A YIELD goal for a robot that got a goal of its own meanwhile (service.traffic.yielding): it is
    not sent aside.  Raised inside the service only: no route submits a YIELD goal."""

    code = "ROBOT_BUSY"


class InvalidRequest(ServiceError):
    """A request that passed the schema but is refused by a deeper check; ``field`` is the dotted path."""

    code = "VALIDATION_ERROR"

    def __init__(self, detail: str, *, field: str) -> None:
        super().__init__(detail)
        self.field = field


class LawInvalid(InvalidRequest):
    """The law does not fit the mode, breaks its conditions or lacks its design point."""

    code = "LAW_INVALID"


class LimitAboveTracker(InvalidRequest):
    """A goal's limit lies above the trackers' command bound (``Settings.tracker_limits``)."""

    code = "LIMIT_ABOVE_TRACKER"


class ReferenceTooLarge(InvalidRequest):
    """The encoded reference is larger than the trackers take (``wire.fields.MAX_JSON_BYTES``)."""

    code = "REFERENCE_TOO_LARGE"


class MapInvalid(InvalidRequest):
    """The planner refused the uploaded map."""

    code = "MAP_INVALID"


class PlanningFailed(ServiceError):
    """The planner refused or failed; ``code`` is the planner's (``GOAL_IN_COLLISION`` ...)."""

    def __init__(self, code: str, detail: str, field: str | None = None) -> None:
        super().__init__(detail)
        self.code = code
        self.field = field  # the request's field at fault (``via.2``, ``pose``), when the planner names one


class Unavailable(ServiceError):
    """A part the service needs (planner, Zenoh) cannot serve the request now."""

    code = "UNAVAILABLE"


class PlannerUnavailable(Unavailable):
    code = "PLANNER_UNAVAILABLE"


class TransportUnavailable(Unavailable):
    code = "ZENOH_UNAVAILABLE"


class ServiceLate(Unavailable):
    """The service itself ran so late (an overloaded machine) that the start it chose for a goal's
    reference aged past what the trackers take before it could be recorded, at every admission tried.
    Nothing is recorded; the request may be repeated."""

    code = "SERVICE_LATE"


class PlanTimeout(Unavailable):
    """A plan outlived its budget plus the grace period (the pool was replaced)."""

    code = "PLAN_TIMEOUT"


class StorageFull(ServiceError):
    """The goal log cannot grow: its disk is full, or it reached its cap (``db_max_bytes``).

    Nothing the request asked to record was recorded (a ``DELETE``'s cancel was still sent: the detail
    says so).  Reads keep working; retention (:mod:`service.goals.retention`) or a freed disk ends it.
    """

    code = "STORAGE_FULL"
