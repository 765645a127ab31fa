"""The traffic schedule: every reservation (swept footprints over time) and every goal waiting for traffic."""

from __future__ import annotations

from fastapi import APIRouter, Depends
from pydantic import BaseModel, ConfigDict, Field

from service.api.bodies import JsonBodyRoute
from service.api.dependencies import RuntimeDep, read_access
from service.api.schemas import ErrorOut

router = APIRouter(prefix="/v1", tags=["traffic"], dependencies=[Depends(read_access)],
                   route_class=JsonBodyRoute)

_OUT = ConfigDict(extra="forbid")


class Footprints(BaseModel):
    """Reserved footprint centres of a motion at slice ends (decimated), each reserved with ``radius``."""

    model_config = _OUT

    t: list[float] = Field(..., description="[s] UNIX time")
    x: list[float] = Field(..., description="[m]")
    y: list[float] = Field(..., description="[m]")


class Region(BaseModel):
    """A held capsule: ``head`` (before the motion), ``tail`` (after it, no end) or ``static``."""

    model_config = _OUT

    role: str
    polygon: list[tuple[float, float]] = Field(..., description="closed ring [[x, y], ...] [m] containing it")
    radius: float = Field(..., description="[m] capsule radius")


class ReservationOut(BaseModel):
    model_config = _OUT

    robot: str
    goal_id: str | None = Field(None, description="the goal it belongs to; None for an undriven cart")
    kind: str = Field(..., description="motion | idle | region")
    t_start: float = Field(..., description="[s] UNIX time")
    t_end: float | None = Field(None, description="[s] end of the motion; None: no end")
    radius: float = Field(..., description="[m] reserved radius about the mid-axle point")
    rest_radius: float | None = Field(
        None, description="[m] radius of its final footprint once parked (footprint + at-rest margin: a goal "
                          "that ends within tolerance, a parked cart); None: the moving margin")
    footprints: Footprints
    regions: list[Region]


class WaitingOut(BaseModel):
    model_config = _OUT

    goal_id: str
    robot: str
    since: float = Field(..., description="[s] UNIX time it started waiting")
    reason: str = Field(..., description="TRAFFIC")
    blocking: list[str] = Field(..., description="robots whose reservations it could not get past")
    detail: str


class WaitEdgeOut(BaseModel):
    """An edge of the wait-for graph: ``robot``'s waiting goal waits for ``waits_for``'s reservation."""

    model_config = _OUT

    robot: str
    goal_id: str
    waits_for: str


class CycleOut(BaseModel):
    """A deadlock: a cycle of the wait-for graph, open or resolved."""

    model_config = _OUT

    members: list[str] = Field(..., description="robots in wait order (each waits for the next)")
    goals: list[str] = Field(..., description="their waiting goals, in the same order")
    detected_at: float = Field(..., description="[s] UNIX time it formed")
    resolved_at: float | None = Field(None, description="[s] UNIX time it was resolved or broken")
    seconds: float | None = Field(None, description="[s] from detection to resolution")
    first: str | None = Field(None, description="the member that went first")
    aside: str | None = Field(None, description="the member that stepped aside for it")
    resolution: str | None = Field(None, description="STEP_ASIDE, BROKEN (a member stopped waiting) or "
                                   "GAVE_UP (nobody could step aside; `aside`'s goal fails DEADLOCK)")
    attempts: int = Field(..., description="resolutions tried")


class WaitForOut(BaseModel):
    """The wait-for graph of the waiting goals and its deadlocks."""

    model_config = _OUT

    edges: list[WaitEdgeOut]
    cycles: list[CycleOut] = Field(..., description="deadlocks open now")
    detected: int = Field(..., description="deadlocks detected since the service started")
    resolved: int = Field(..., description="deadlocks resolved (a member stepped aside)")
    attempts_failed: int = Field(..., description="resolutions that found no way yet (tried again)")
    broken: int = Field(..., description="deadlocks that opened by themselves (a member's goal canceled, "
                        "scheduled by its retry, or its blockers changed)")
    given_up: int = Field(..., description="deadlocks no member could resolve for 20 s, broken by failing "
                          "their youngest member's goal (DEADLOCK)")
    recent: list[CycleOut] = Field(..., description="the latest deadlocks resolved or broken")


class TrafficOut(BaseModel):
    """The live schedule."""

    model_config = _OUT

    time: float = Field(..., description="[s] UNIX time of the snapshot")
    slice: float = Field(..., description="[s] time slice of the reservations")
    margin: float = Field(..., description="[m] tracking margin included in every reservation but a parked "
                                           "cart's (its at-rest margin, rest_radius)")
    horizon: float = Field(..., description="[s] most delay a goal is given before it waits")
    footprint_radius: float = Field(..., description="[m] footprint circumradius")
    version: int = Field(..., description="bumped on every change of the schedule")
    reservations: list[ReservationOut]
    waiting: list[WaitingOut]
    waitfor: WaitForOut | None = Field(None, description="the wait-for graph and its deadlocks")


@router.get(
    "/traffic",
    response_model=TrafficOut,
    summary="Reservations of every cart (swept footprints over time) and the goals waiting for traffic",
    responses={401: {"model": ErrorOut}},
)
async def get_traffic(rt: RuntimeDep) -> TrafficOut:
    return TrafficOut.model_validate(rt.traffic.snapshot())
