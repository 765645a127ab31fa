"""Goal modes, goal states (with the active and terminal sets) and reason codes: their one home.

The service's goal log uses these states plus ``aborted`` (a goal no tracker finished, see
``service.goals.states.GoalState``); the SDK mirrors them (a test checks the copies match).
"""

from __future__ import annotations

import enum

__all__ = ["ACTIVE_STATES", "HOLD_REASONS", "TERMINAL_STATES", "GoalState", "Mode", "Reason"]


class Mode(enum.StrEnum):
    """Goal mode of a reference message."""

    PATH = "path"
    PARK = "park"
    POINT = "point"


class GoalState(enum.StrEnum):
    """Goal states.  ``IDLE`` appears only in telemetry (no goal)."""

    IDLE = "idle"
    ACCEPTED = "accepted"
    EXECUTING = "executing"
    PARKING = "parking"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELED = "canceled"
    PREEMPTED = "preempted"


#: states a tracker reports while it drives a goal
ACTIVE_STATES = frozenset({GoalState.ACCEPTED, GoalState.EXECUTING, GoalState.PARKING})
#: states a goal ends in on the wire (the service's goal log adds ``aborted``, see service.goals.states)
TERMINAL_STATES = frozenset({GoalState.SUCCEEDED, GoalState.FAILED, GoalState.CANCELED, GoalState.PREEMPTED})


class Reason(enum.StrEnum):
    """Reason codes carried by ``status`` messages (``failed`` and others)."""

    POSE_STALE = "POSE_STALE"  # no pose newer than the pose timeout
    NO_PROGRESS = "NO_PROGRESS"  # the error to the goal did not shrink for too long
    INVALID_REFERENCE = "INVALID_REFERENCE"  # reference rejected (bad trajectory, law, gains)
    NUMERIC_ERROR = "NUMERIC_ERROR"  # a non-finite command was computed (zeroed, never published)
    LAW_CONDITION = "LAW_CONDITION"  # a law condition failed during the goal (scheduled eq25 at rest)
    NO_POSE = "NO_POSE"  # goal received for a robot that never published a pose
    PREEMPTED = "PREEMPTED"  # replaced by a newer goal (detail names it)
    CANCELED = "CANCELED"  # cancel message received
    TRACKER_SHUTDOWN = "TRACKER_SHUTDOWN"  # the tracker process stopped while the goal was active
    POSE_JUMP = "POSE_JUMP"  # poses further than the cart can move, or out of bounds (hold, then fail)
    BEHIND = "BEHIND"  # the cart lags its reference by more than the reservation margin (hold only)
    DRIFT = "DRIFT"  # a parked cart left its at-rest margin (pushed, its pose jumped): hold only, no goal
    DEADLOCK = "DEADLOCK"  # the service ended a waiting goal of a deadlock no step aside resolved
    REVISION_LIMIT = "REVISION_LIMIT"  # the service ended a goal re-timed past its revision cap


#: reasons a goal is held for (the cart stops, the reference clock pauses; telemetry ``held``)
HOLD_REASONS = (Reason.POSE_STALE, Reason.POSE_JUMP, Reason.BEHIND, Reason.DRIFT)
