"""Goals: submit (plans, preempts), get, list, cancel, trajectory samples."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Path, Query, Response, status

from service.api.bodies import JsonBodyRoute
from service.api.dependencies import RuntimeDep, read_access, require_token
from service.api.schemas import (
    MAX_PAGE,
    ErrorOut,
    GoalId,
    GoalIn,
    GoalOut,
    GoalPage,
    GoalState,
    RobotId,
    TrajectorySamples,
)

router = APIRouter(prefix="/v1", tags=["goals"], route_class=JsonBodyRoute)

_FULL = {507: {"model": ErrorOut,
               "description": "STORAGE_FULL: the goal log cannot grow (a full disk or its cap); nothing "
               "recorded (a cancel was still sent: the detail says so)"}}

_ERR = {
    401: {"model": ErrorOut, "description": "missing or invalid bearer token"},
    404: {"model": ErrorOut, "description": "unknown robot or goal (ROBOT_UNKNOWN, GOAL_NOT_FOUND)"},
    422: {
        "model": ErrorOut,
        "description": "invalid body (VALIDATION_ERROR naming the field) or planning "
        "refused (GOAL_IN_COLLISION, OUT_OF_BOUNDS, NO_PATH_FOUND, ...)",
    },
}


@router.post(
    "/robots/{robot}/goals",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=GoalOut,
    dependencies=[Depends(require_token)],
    responses={
        **_ERR,
        409: {
            "model": ErrorOut,
            "description": "ROBOT_OFFLINE, POSE_STALE, START_IN_COLLISION, GOAL_OCCUPIED (the goal lies in "
            "another cart's footprint and that cart may not be sent aside; the detail names it)",
        },
        503: {"model": ErrorOut, "description": "PLANNER_UNAVAILABLE, ZENOH_UNAVAILABLE"},
        504: {"model": ErrorOut, "description": "PLAN_TIMEOUT"},
        **_FULL,
    },
    summary="Send a goal to a robot (preempts its current goal)",
)
async def post_goal(rt: RuntimeDep, robot: Annotated[RobotId, Path()], body: GoalIn) -> GoalOut:
    """Plan from the robot's latest pose (mode ``path``), schedule it against the other carts' reservations
    (docs/traffic.md), send the reference to the tracker and record the goal; answers 202 with the goal,
    state ``accepted`` (or ``waiting``, reason TRAFFIC, when it cannot be scheduled within the horizon: it
    is published as soon as it can), and a summary of the planned trajectory."""
    return await rt.submit_goal(robot, body)


@router.get(
    "/goals/{goal_id}",
    response_model=GoalOut,
    dependencies=[Depends(read_access)],
    responses=_ERR,
    summary="A goal: state, reason, timestamps, progress",
)
async def get_goal(rt: RuntimeDep, goal_id: Annotated[GoalId, Path()]) -> GoalOut:
    return rt.get_goal(goal_id)


@router.get(
    "/goals",
    response_model=GoalPage,
    dependencies=[Depends(read_access)],
    responses=_ERR,
    summary="Goals, newest first, filtered and paginated",
)
async def list_goals(
    rt: RuntimeDep,
    robot: Annotated[RobotId | None, Query()] = None,
    state: Annotated[GoalState | None, Query()] = None,
    limit: Annotated[int, Query(ge=1, le=MAX_PAGE)] = 50,
    offset: Annotated[int, Query(ge=0, le=10_000_000)] = 0,
) -> GoalPage:
    return rt.list_goals(robot, state, limit, offset)


@router.delete(
    "/goals/{goal_id}",
    response_model=GoalOut,
    dependencies=[Depends(require_token)],
    responses={
        **_ERR,
        202: {"model": GoalOut, "description": "canceled in the log, but the goal's owner has not confirmed "
              "the stop yet (`cancel_pending` true): the cancel is sent again until it does"},
        409: {"model": ErrorOut, "description": "GOAL_NOT_ACTIVE"},
        **_FULL,
    },
    summary="Cancel a goal (the cart stops smoothly)",
)
async def cancel_goal(rt: RuntimeDep, goal_id: Annotated[GoalId, Path()], response: Response) -> GoalOut:
    """Cancel the goal: 200 once the goal's owner (the tracker that claims the robot) confirmed the stop
    within a short wait (`cancel_confirm_wait`), else 202 with `cancel_pending` true; the service sends the
    cancel again until the owner confirms it (`GET` shows `cancel_pending` until then)."""
    goal = await rt.cancel_goal(goal_id)
    if goal.cancel_pending:
        response.status_code = status.HTTP_202_ACCEPTED
    return goal


@router.get(
    "/goals/{goal_id}/trajectory",
    response_model=TrajectorySamples,
    dependencies=[Depends(read_access)],
    responses=_ERR,
    summary="The goal's reference sampled every dt seconds",
)
async def goal_trajectory(
    rt: RuntimeDep,
    goal_id: Annotated[GoalId, Path()],
    dt: Annotated[float, Query(ge=0.01, le=10.0, allow_inf_nan=False, description="[s]")] = 0.1,
) -> TrajectorySamples:
    return rt.trajectory(goal_id, dt)
