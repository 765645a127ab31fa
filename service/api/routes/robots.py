"""Robots seen through Zenoh liveliness (and the goal log)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Path

from service.api.bodies import JsonBodyRoute
from service.api.dependencies import RuntimeDep, read_access
from service.api.schemas import ErrorOut, RobotId, RobotList, RobotOut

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
