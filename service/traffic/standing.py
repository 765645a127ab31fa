"""The standing reference of a path goal re-timed in place: its cart stops where it stands and holds there.

The goal pipeline publishes it as the goal's next revision while the goal waits for traffic, and
publishes it again before its hold ends (:data:`STAND_HOLD`, :data:`STAND_REFRESH`).
"""

from __future__ import annotations

import dataclasses
import math

from planner.limits import Limits
from planner.reference.standing import STAND_V_EPS, stand_decel, standing_reference
from service.goals.checks import CheckedGoal
from service.goals.reference import reference_payload
from service.planning import Pose3
from traffic.reservations import Reservation, ReservationKind

#: [s] a goal re-timed in place is held this long by its standing reference (refreshed before it ends)
STAND_HOLD = 300.0
#: [s] the standing reference is published again when less than this is left of it
STAND_REFRESH = 60.0
#: [s] sample spacing of a standing reference's JSON (the tracker rebuilds it from its segments)
STAND_JSON_DT = 1.0


def standing_payload(goal: CheckedGoal, goal_id: str, pose: Pose3, v0: float, omega0: float,
                     limits: Limits | None, rev: int, t0: float) -> tuple[bytes, Limits]:
    """The revision ``rev`` of a path goal that stops its cart where it stands and holds it there.

    Parameters
    ----------
    goal : CheckedGoal
    goal_id : str
    pose : tuple of float
        (x [m], y [m], theta [rad]) where the cart stands.
    v0, omega0 : float
        [m/s], [rad/s] the speed and turn rate the stop run starts from.
    limits : Limits or None
        The bounds of the stop run (None: the defaults).
    rev : int
        The revision of the goal's reference.
    t0 : float
        [s UNIX] start of the reference.

    Returns
    -------
    payload : bytes
        The encoded :class:`wire.payloads.Reference`
        (:func:`planner.reference.standing.standing_reference`, held :data:`STAND_HOLD` s).
    brake : Limits
        The limits its stop run keeps (for the braking hull the schedule reserves).

    Raises
    ------
    ValueError
        No finite pose.
    """
    lim = limits if isinstance(limits, Limits) else Limits()
    ref = standing_reference(pose, v0, omega0, STAND_HOLD, lim)
    doc = ref.to_json(dt=STAND_JSON_DT)
    doc["traffic"] = {"standing": True, "hold": STAND_HOLD}
    brake = dataclasses.replace(lim, a_max=stand_decel(v0, omega0, lim))
    return reference_payload(goal, goal_id, t0, doc, rev), brake


def stand_in_place(cur: Reservation | None, goal: CheckedGoal, goal_id: str, rev: int, now: float,
                   pose: Pose3, measured: tuple[float, float] | None
                   ) -> tuple[bytes, float, Limits] | None:
    """What re-timing ``goal`` in place at ``now`` [s] publishes and reserves for its cart.

    Parameters
    ----------
    cur : Reservation or None
        The cart's current reservation: the stop run starts from its motion's speed and turn rate...
    goal : CheckedGoal
        A path goal.
    goal_id : str
    rev : int
        The revision the standing reference gets.
    now : float
        [s UNIX]
    pose : tuple of float
        (x [m], y [m], theta [rad]) the cart's fresh pose.
    measured : tuple of float or None
        ...or from the cart's own (v [m/s], omega [rad/s]) when its poses carry a speed.

    Returns
    -------
    tuple or None
        ``(payload, speed [m/s], brake limits)``; None when no standing reference can be built.
    """
    v0, w0, limits = 0.0, 0.0, None
    if cur is not None and cur.kind == ReservationKind.MOTION and cur.reference is not None:
        s = cur.reference.sample(min(max(now - cur.t0, 0.0), cur.reference.duration))
        v0, w0, limits = float(s.v), float(s.omega), getattr(cur.reference, "limits", None)
    measured = measured or (0.0, 0.0)
    if abs(measured[0]) > STAND_V_EPS and all(math.isfinite(q) for q in measured):
        v0, w0 = measured  # the cart's own speed when its poses carry it
    try:
        payload, brake = standing_payload(goal, goal_id, pose, v0, w0, limits, rev, now)
    except ValueError:
        return None
    return payload, abs(v0), brake
