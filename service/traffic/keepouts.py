"""Plans around the standing carts: every plan request gets the keepouts of the carts' held footprints."""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

from planner.limits import Limits
from service import errors
from service.planning import Planner, PlanRequest, PlanResult, Pose3
from traffic.schedule import TrafficSchedule

#: Share of the time budget [-] of the plan without the standing carts (an unreachable goal fails twice).
FALLBACK_SHARE = 0.1
#: [s] least budget of that plan.
MIN_FALLBACK_BUDGET = 0.15

Disc = tuple[float, float, float]  # (x [m], y [m], clearance [m])


def keepouts_for(schedule: TrafficSchedule, start: Pose3, goal: Pose3 | None = None,
                 limits: Limits | None = None) -> tuple[Disc, ...]:
    """The keepout discs of every held footprint in ``schedule``, but of the robots whose reservation
    meets the footprint at ``start`` now (the planning robot's own, or one it already overlaps).

    Parameters
    ----------
    schedule : TrafficSchedule
    start, goal : tuple of float
        (x [m], y [m], theta [rad]) of the planning robot; ``goal`` None = the start only.
    limits : Limits, optional
        The reference's bounds: the radii are those the schedule certifies with for them.

    Returns
    -------
    tuple of (float, float, float)
        (x [m], y [m], clearance [m]) per kept-out cart, shape (n, 3).
    """
    skip = set(schedule.overlapping("", start, time.time()))
    poses = (start,) if goal is None else (start, goal)
    out = []
    for k in schedule.idle_keepouts("", poses, limits):
        if k.robot not in skip and math.hypot(k.x - start[0], k.y - start[1]) > k.clearance:
            out.append((k.x, k.y, k.clearance))
    return tuple(out)


class KeepoutPlanner:
    """A :class:`~service.planning.Planner` that plans around the idle carts: each request gets the
    keepouts of every held footprint except the one the request starts in (the robot's own)."""

    def __init__(self, inner: Planner, schedule: TrafficSchedule) -> None:
        self._inner = inner
        self._schedule = schedule

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)

    async def plan(self, req: PlanRequest) -> PlanResult:
        """Plan around the standing carts; when they leave no way, plan without them (the schedule then
        makes the goal wait for them, ``TRAFFIC``, rather than the request failing ``NO_PATH_FOUND``)."""
        keep = keepouts_for(self._schedule, req.start, req.goal, getattr(req, "limits", None))
        if not (keep and hasattr(req, "keepouts")):
            return await self._inner.plan(req)
        try:
            return await self._inner.plan(dataclasses.replace(req, keepouts=tuple(req.keepouts) + keep))
        except errors.PlanningFailed as exc:
            if exc.code != "NO_PATH_FOUND":
                raise
        budget = min(req.time_budget, max(MIN_FALLBACK_BUDGET, FALLBACK_SHARE * req.time_budget))
        return await self._inner.plan(dataclasses.replace(req, time_budget=budget))
