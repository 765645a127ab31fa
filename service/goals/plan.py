"""Step 2 of the goal pipeline: the robot's fresh pose, then the plan of a ``path`` goal.

:func:`start_pose` refuses a robot that is unknown, offline or whose pose is stale; :func:`plan_goal`
sends one :class:`~service.planning.PlanRequest` (:func:`plan_request`, with the goal's planning options)
to the planner for a ``path`` goal.  Modes ``park`` and ``point`` plan nothing: the tracker builds the
parking reference, eq. (14) needs none.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from planner.limits import Limits
from planner.reference.codec import Reference
from service import errors
from service.api.schemas import DEFAULT_REVERSING, DEFAULT_TIMING, PlanningOut, TrajectorySummary, ViaPass
from service.goals.checks import CheckedGoal
from service.goals.store import GoalStore
from service.planning import Planner, PlanRequest, PlanResult, Pose3
from service.robots.transport import Transport
from service.settings import Settings
from wire.states import Mode


def start_pose(transport: Transport, store: GoalStore, robot: str, stale_after: float) -> Pose3:
    """The robot's latest pose [m, m, rad]; raises RobotUnknown, RobotOffline or PoseStale.

    ``stale_after`` [s]: a pose received longer ago than this cannot start a goal.
    """
    info = transport.robot(robot)
    if info is None:
        if robot in store.robots():
            raise errors.RobotOffline(f"robot {robot} is offline")
        raise errors.RobotUnknown(f"robot {robot} has never been seen on Zenoh")
    if not info.online:
        raise errors.RobotOffline(f"robot {robot} is offline (no liveliness token)")
    age = None if info.pose_rx is None else time.time() - info.pose_rx
    if info.pose is None or age is None or age > stale_after:
        raise errors.PoseStale(f"robot {robot} has no pose newer than {stale_after:g} s")
    return (info.pose.x, info.pose.y, info.pose.theta)


@dataclass(frozen=True)
class Plan:
    """A goal's plan: where it starts, its reference, the summary its record shows."""

    start: Pose3  # [m, m, rad] the robot's pose the goal starts from
    reference: Reference | None  # the planned reference cart (mode path); None for park and point
    summary: TrajectorySummary


def via_passes(res: PlanResult) -> list[ViaPass] | None:
    """Where a plan's reference passes its vias, as the goal's summary shows it (None: no via)."""
    return [ViaPass.model_validate(v) for v in res.via] if res.via else None


def plan_request(
    goal: CheckedGoal, start: Pose3, map_ref: tuple[str, int] | None, settings: Settings
) -> PlanRequest:
    """The planner's request for ``goal`` from ``start``; ``map_ref`` = (map file, version) or None."""
    opts = goal.planning or PlanningOut(timing=DEFAULT_TIMING, reversing=DEFAULT_REVERSING)
    return PlanRequest(
        start=start,
        goal=goal.pose,
        map_ref=map_ref,
        limits=Limits.from_dict(goal.limits),
        turning_radius=settings.turning_radius,
        time_budget=settings.plan_time_budget,
        timing=opts.timing,
        reversing=opts.reversing,
        reverse_penalty=opts.reverse_penalty,
        cusp_penalty=opts.cusp_penalty,
        max_duration=settings.reference_duration_cap(),
        via=goal.via,
        leg_v_max=goal.leg_v_max,
    )


async def plan_goal(
    goal: CheckedGoal,
    start: Pose3,
    planner: Planner,
    map_ref: tuple[str, int] | None,
    settings: Settings,
) -> Plan:
    """Plan a ``path`` goal from ``start`` [m, m, rad] (:func:`start_pose`); raises PlanningFailed,
    PlanTimeout or PlannerUnavailable.  ``park`` and ``point`` goals get a summary only."""
    if goal.mode != Mode.PATH:
        return Plan(start, None, TrajectorySummary(kind=goal.mode.value, plan_time=0.0, start=start))
    try:
        res = await planner.plan(plan_request(goal, start, map_ref, settings))
    except errors.PlanningFailed as exc:
        if exc.code != "REFERENCE_TOO_LONG":
            raise
        raise errors.PlanningFailed(exc.code, (
            f"{exc.detail} (the service's cap: {settings.reference_duration_cap():g} s, at most "
            f"{settings.max_reference_duration:g} s and {settings.max_reference_samples} samples of "
            f"{settings.trajectory_dt:g} s)"), field=exc.field) from exc
    summary = TrajectorySummary(
        kind="trajectory", duration=res.duration, length=res.length, plan_time=res.plan_time, start=start,
        planning=goal.planning, reverse_length=res.reverse_length, cusps=res.cusps,
        via=via_passes(res), leg_v_max=res.leg_v_max,
    )
    return Plan(start, res.reference, summary)
