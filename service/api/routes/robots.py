"""Robots seen through Zenoh liveliness (and the goal log)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Path

from service.api.bodies import JsonBodyRoute
from service.api.dependencies import RuntimeDep, read_access, require_token
from service.api.schemas import (
    ErrorOut,
    PausedIn,
    PausedOut,
    RobotId,
    RobotList,
    RobotOut,
    YieldingIn,
    YieldingOut,
)

router = APIRouter(prefix="/v1", tags=["robots"], dependencies=[Depends(read_access)],
                   route_class=JsonBodyRoute)


@router.get(
    "/robots",
    response_model=RobotList,
    summary="Every robot seen: online or offline, pose, goal",
    responses={401: {"model": ErrorOut}},
)
async def list_robots(rt: RuntimeDep) -> RobotList:
    return rt.list_robots()


@router.get(
    "/robots/{robot}",
    response_model=RobotOut,
    summary="One robot",
    responses={
        401: {"model": ErrorOut},
        404: {"model": ErrorOut, "description": "ROBOT_UNKNOWN"},
        422: {"model": ErrorOut, "description": "not a robot id (the wire's rule, wire.keys)"},
    },
)
async def get_robot(rt: RuntimeDep, robot: Annotated[RobotId, Path()]) -> RobotOut:
    return rt.get_robot(robot)


@router.put(
    "/robots/{robot}/yielding",
    response_model=YieldingOut,
    dependencies=[Depends(require_token)],
    summary="Allow or forbid sending an idle robot aside out of other goals' way",
    responses={
        401: {"model": ErrorOut},
        404: {"model": ErrorOut, "description": "ROBOT_UNKNOWN"},
        422: {"model": ErrorOut, "description": "VALIDATION_ERROR naming the field"},
    },
)
async def put_yielding(rt: RuntimeDep, robot: Annotated[RobotId, Path()], body: YieldingIn) -> YieldingOut:
    """``allowed: false`` keeps the robot where it stands while idle (a cart being loaded): a goal it
    blocks waits (``TRAFFIC``) or is refused ``GOAL_OCCUPIED``, as with the fleet's ``yield_idle`` off.
    Kept in memory: a restarted service allows every robot again (docs/traffic.md)."""
    return rt.set_yielding(robot, body.allowed)


@router.put(
    "/robots/{robot}/paused",
    response_model=PausedOut,
    dependencies=[Depends(require_token)],
    summary="Pause a robot where it stands, or resume it",
    responses={
        401: {"model": ErrorOut},
        404: {"model": ErrorOut, "description": "ROBOT_UNKNOWN"},
        409: {"model": ErrorOut, "description": "NOT_PAUSABLE: a park or point goal being driven, or no "
                                                "fresh pose of the cart (nothing changed)"},
        422: {"model": ErrorOut, "description": "VALIDATION_ERROR naming the field"},
    },
)
async def put_paused(rt: RuntimeDep, robot: Annotated[RobotId, Path()], body: PausedIn) -> PausedOut:
    """``paused: true`` holds the robot where it stands: its path goal being driven waits (reason
    ``PAUSED``) under its own id, its cart stopped by a standing reference; a goal posted meanwhile is
    recorded ``waiting`` (``PAUSED``) and not driven.  ``paused: false`` resumes it: its goal is rescheduled
    from where the cart stands.  Kept in memory: a restarted service has no robot paused."""
    return await rt.set_paused(robot, body.paused)
