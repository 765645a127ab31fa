"""The goal log's states, derived from the wire's (:mod:`wire.states`).

The log keeps a goal in the wire's states but ``idle`` (which only telemetry uses), plus two of its own:

- ``waiting``: the traffic schedule could not fit the goal within its horizon (reason ``TRAFFIC``); the
  goal is active (cancel and preempt work) and rescheduled whenever the schedule changes
  (:mod:`service.goals.pipeline`).  A goal that waits from its submission has not been published to any
  tracker yet; a path goal re-timed while it executes waits in place, its tracker holding the cart on a
  standing revision of its reference (:mod:`service.traffic.standing`).
- ``aborted``: no tracker finished the goal (the service restarted and no tracker knew it,
  :mod:`service.goals.reconcile`).
"""

from __future__ import annotations

import enum

from wire import states as wire_states
from wire.payloads import SERVICE_FAILURES

#: The log's states, in the order the API lists them: ``waiting``, the wire's (but ``idle``), ``aborted``.
GoalState = enum.StrEnum(
    "GoalState",
    [("WAITING", "waiting")]
    + [(s.name, s.value) for s in wire_states.GoalState if s is not wire_states.GoalState.IDLE]
    + [("ABORTED", "aborted")],
    module=__name__,
)
GoalState.__doc__ = "Life cycle of a goal in the goal log (module docstring)."

#: States of a goal that still holds its robot: the wire's active states and ``waiting``.
ACTIVE_STATES = frozenset(GoalState(s.value) for s in wire_states.ACTIVE_STATES) | {GoalState.WAITING}
#: The detail of a goal preempted by the service, before the id of the goal that replaced it.
PREEMPTED_BY = "preempted by goal "


def preempted_by(state: str, detail: str | None) -> str | None:
    """The goal that replaced a goal the log holds ``preempted`` (its ``detail``), else None."""
    if state != GoalState.PREEMPTED.value or not detail or not detail.startswith(PREEMPTED_BY):
        return None
    return detail[len(PREEMPTED_BY):] or None


def failed_by_service(state: str, reason: str | None) -> str | None:
    """The reason a goal the log holds ``failed`` was failed with by the service itself
    (``wire.payloads.SERVICE_FAILURES``: a cancel tells the tracker so), else None."""
    return reason if state == GoalState.FAILED.value and reason in SERVICE_FAILURES else None


#: States a goal ends in: the wire's terminal states and ``aborted``.
TERMINAL_STATES = frozenset(GoalState(s.value) for s in wire_states.TERMINAL_STATES) | {GoalState.ABORTED}

#: Reason of a goal that sends an idle cart aside, out of another goal's way (or back where it stood
#: afterwards): its ``yield_for`` names the goal it makes way for (:mod:`service.traffic.yielding`).  The
#: log keeps it as the goal's reason through the tracker's states that bring none.
YIELD = "YIELD"
