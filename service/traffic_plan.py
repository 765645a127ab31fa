"""Planning for the traffic schedule (:mod:`service.traffic`): references decoded, goals planned around the
standing carts, the reference messages of scheduled goals and of goals re-timed in place."""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING, Any

from planner.limits import Limits
from planner.reference.standing import STAND_V_EPS, stand_decel, standing_reference
from service import errors, pipeline
from traffic.reservations import ReservationKind

if TYPE_CHECKING:
    from service.traffic import Traffic

#: Share of the time budget [-] of the plan without the standing carts (an unreachable goal fails twice).
FALLBACK_SHARE = 0.1
#: [s] least budget of that plan.
MIN_FALLBACK_BUDGET = 0.15
#: [s] a goal re-timed in place is held this long by its standing reference (refreshed before it ends)
STAND_HOLD = 300.0
#: [s] the standing reference is published again when less than this is left of it
STAND_REFRESH = 60.0
#: [s] sample spacing of a standing reference's JSON (the tracker rebuilds it from its segments)
STAND_JSON_DT = 1.0


def standing_payload(goal, goal_id: str, pose, v0: float, omega0: float, limits, rev: int, t0: float):
    """The revision ``rev`` of a path goal that stops its cart where it stands and holds it there
    (:func:`planner.reference.standing.standing_reference`, :data:`STAND_HOLD`), and the limits
    [Limits] its stop run keeps (for the braking hull the schedule reserves).  Raises ValueError (no
    finite pose)."""
    lim = limits if isinstance(limits, Limits) else Limits()
    ref = standing_reference(pose, v0, omega0, STAND_HOLD, lim)
    doc = ref.to_json(dt=STAND_JSON_DT)
    doc["traffic"] = {"standing": True, "hold": STAND_HOLD}
    brake = dataclasses.replace(lim, a_max=stand_decel(v0, omega0, lim))
    return pipeline.reference_payload(goal, goal_id, t0, doc, rev), brake


def stand_in_place(rt, cur, goal, goal_id: str, rev: int, now: float):
    """What re-timing ``goal`` in place at ``now`` [s] publishes and reserves: ``(payload, pose [m, m, rad],
    speed [m/s], brake limits)`` for its cart, whose current reservation is ``cur``; the stop run starts
    from the cart's measured speed and turn rate when its poses carry them, else its motion's; None when
    it cannot be (not a path goal, no transport, no fresh pose)."""
    if goal.mode.value != "path" or rt.transport is None:
        return None
    try:
        pose = pipeline.start_pose(rt.transport, rt.store, goal.robot, rt.settings.pose_stale_after)
    except errors.ServiceError:
        return None
    v0, w0, limits = 0.0, 0.0, None
    if cur is not None and cur.kind == ReservationKind.MOTION and cur.reference is not None:
        s = cur.reference.sample(min(max(now - cur.t0, 0.0), cur.reference.duration))
        v0, w0, limits = float(s.v), float(s.omega), getattr(cur.reference, "limits", None)
    info = rt.transport.robot(goal.robot)
    measured = (float(info.pose.v), float(info.pose.omega)) if info is not None and info.pose else (0.0, 0.0)
    if abs(measured[0]) > STAND_V_EPS and all(math.isfinite(q) for q in measured):
        v0, w0 = measured  # the cart's own speed when its poses carry it
    try:
        payload, brake = standing_payload(goal, goal_id, pose, v0, w0, limits, rev, now)
    except ValueError:
        return None
    return payload, pose, abs(v0), brake


class KeepoutPlanner:
    """A :class:`service.planning.Planner` that plans around the idle carts: each request gets the
    keepouts of every held footprint except the one the request starts in (the robot's own)."""

    def __init__(self, inner: Any, traffic: Traffic) -> None:
        self._inner = inner
        self._traffic = traffic

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)

    async def plan(self, req):
        """Plan around the standing carts; when they leave no way, plan without them (the schedule then
        makes the goal wait for them, ``TRAFFIC``, rather than the request failing ``NO_PATH_FOUND``)."""
        keep = self._traffic.keepouts_for(req.start, req.goal, getattr(req, "limits", None))
        if not (keep and hasattr(req, "keepouts")):
            return await self._inner.plan(req)
        try:
            return await self._inner.plan(dataclasses.replace(req, keepouts=tuple(req.keepouts) + keep))
        except errors.PlanningFailed as exc:
            if exc.code != "NO_PATH_FOUND":
                raise
        budget = min(req.time_budget, max(MIN_FALLBACK_BUDGET, FALLBACK_SHARE * req.time_budget))
        return await self._inner.plan(dataclasses.replace(req, time_budget=budget))
