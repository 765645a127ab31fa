"""Planning for the traffic schedule (:mod:`service.traffic`): references decoded, goals planned around the
standing carts."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

from service import errors

if TYPE_CHECKING:
    from service.traffic import Traffic

#: Share of the time budget [-] of the plan without the standing carts (an unreachable goal fails twice).
FALLBACK_SHARE = 0.1
#: [s] least budget of that plan.
MIN_FALLBACK_BUDGET = 0.15


def decode_reference(doc: dict[str, Any]):
    """The planner's reference JSON as a reference object (curvature-continuous ones included)."""
    if doc.get("kind", "trajectory") == "trajectory" and doc.get("timing") == "cc":
        from planner.cc_trajectory import CCTrajectory

        return CCTrajectory.from_json(doc)
    if doc.get("timing") == "held":
        from planner.held import held_from_json

        return held_from_json(doc, decode_reference)
    from planner.trajectory import reference_from_json

    return reference_from_json(doc)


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
