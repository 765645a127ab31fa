"""Liveness, readiness and Prometheus metrics (never behind the token)."""

from __future__ import annotations

from fastapi import APIRouter, Response

from service.api.bodies import JsonBodyRoute
from service.api.dependencies import RuntimeDep
from service.api.schemas import Health, Ready
from service.metrics import CONTENT_TYPE

router = APIRouter(tags=["health"], route_class=JsonBodyRoute)


@router.get("/healthz", response_model=Health, summary="The process answers")
async def healthz() -> Health:
    return Health(status="ok")


@router.get(
    "/readyz",
    response_model=Ready,
    response_model_exclude_none=True,  # db_problem only when there is one
    responses={503: {"model": Ready}},
    summary="Zenoh connected, planning pool up, goal log writable with room for a goal",
)
async def readyz(rt: RuntimeDep, response: Response) -> Ready:
    r = await rt.ready()
    response.status_code = 200 if r.ready else 503
    return r


@router.get(
    "/metrics",
    summary="Prometheus metrics",
    response_class=Response,
    responses={200: {"content": {CONTENT_TYPE: {}}}},
)
async def metrics(rt: RuntimeDep) -> Response:
    return Response(rt.metrics_text(), media_type=CONTENT_TYPE)
