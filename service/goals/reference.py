"""The reference message the service sends for a goal (:class:`wire.payloads.Reference`).

The service never sends a reference whose start ``t0`` lies further from now than the trackers take
(:data:`T0_PAST_MAX`, :data:`T0_FUTURE_MAX`): :func:`check_t0` runs when a goal is recorded and again just
before its reference is published (a goal that waited for traffic is published later than it was planned).
"""

from __future__ import annotations

import time
from typing import Any

from service import errors
from service.goals.checks import CheckedGoal
from wire.payloads import PATH_PARK, Reference
from wire.states import Mode

#: A reference starts at most this long before now, and at most this long after it (the trackers'
#: defaults ``ref_past_max`` and ``ref_future_max``, which refuse what lies further) [s].
T0_PAST_MAX = 5.0
T0_FUTURE_MAX = 60.0


def check_t0(t0: float, now: float | None = None) -> None:
    """Refuse a reference start ``t0`` [s, UNIX time] further from ``now`` than the trackers take.

    Raises :class:`~service.errors.InvalidRequest` naming ``t0``.
    """
    now = time.time() if now is None else now
    if not now - T0_PAST_MAX <= t0 <= now + T0_FUTURE_MAX:
        raise errors.InvalidRequest(
            f"the reference would start {t0 - now:+.1f} s from now (trackers take {-T0_PAST_MAX:+g} "
            f"to {T0_FUTURE_MAX:+g} s)", field="t0")


def reference_payload(goal: CheckedGoal, goal_id: str, t0: float, trajectory: dict[str, Any] | None,
                      rev: int = 0) -> bytes:
    """The encoded :class:`wire.payloads.Reference` of ``goal`` starting at ``t0`` [s UNIX], revision
    ``rev`` (the one builder of the references the service sends); raises ProtocolError."""
    return Reference(
        goal_id=goal_id,
        robot=goal.robot,
        mode=goal.mode.value,
        t0=t0,
        goal=goal.pose,
        tolerance=goal.tolerance,
        law=goal.law.spec,
        trajectory=trajectory,
        park=dict(PATH_PARK) if goal.mode == Mode.PATH else None,  # the final swing its reservation holds
        d=goal.law.d,
        rev=rev,
    ).encode()
