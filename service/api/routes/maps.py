"""The planning map: JSON obstacles, or a ROS map_server YAML with its image (base64)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Depends

from service.api.bodies import JsonBodyRoute
from service.api.dependencies import RuntimeDep, read_access, require_token
from service.api.schemas import ErrorOut, MapIn, MapOut

router = APIRouter(prefix="/v1", tags=["map"], route_class=JsonBodyRoute)


@router.get(
    "/map",
    response_model=MapOut,
    dependencies=[Depends(read_access)],
    responses={401: {"model": ErrorOut}},
    summary="The planning map in use",
)
async def get_map(rt: RuntimeDep) -> MapOut:
    return await rt.get_map()


@router.put(
    "/map",
    response_model=MapOut,
    dependencies=[Depends(require_token)],
    responses={
        401: {"model": ErrorOut},
        422: {"model": ErrorOut, "description": "VALIDATION_ERROR or MAP_INVALID naming the field"},
    },
    summary="Replace the planning map (validated before it is used)",
)
async def put_map(rt: RuntimeDep, body: Annotated[MapIn, Body()]) -> MapOut:
    """``{"format": "json", "map": {...}}`` (planner JSON map) or
    ``{"format": "ros", "yaml": "<map.yaml text>", "image": "<base64 PGM/PNG>"}``; the new map is used by
    the goals submitted afterwards."""
    return await rt.put_map(body)
