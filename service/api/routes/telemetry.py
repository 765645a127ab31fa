"""Live progress bridged from Zenoh: Server-Sent Events per robot and a WebSocket for any robots.

Each message is one protocol payload: ``telemetry`` (tracking error, command, progress), ``status``
(a goal state change) or ``pose`` (the robot's pose, at most ``REFCART_POSE_EVENT_RATE`` per second).

- SSE ``GET /v1/robots/{robot}/telemetry?events=telemetry,status``: ``event: <kind>`` and
  ``data: <payload JSON>``; a comment line every ``KEEPALIVE`` seconds.
- WebSocket ``/v1/telemetry?robot=cart1&robot=cart2&events=...&ticket=...``: text frames
  ``{"event": <kind>, "robot": <id>, "data": <payload>}``; no ``robot`` = every robot.
  Without access (no ``Authorization`` header and no valid one-time ticket), from a foreign browser
  origin, or with an invalid ``robot``, the socket is closed with code 1008 (policy violation).
- ``POST /v1/telemetry/ticket`` (read access, token in the header): a one-time ticket for a stream,
  so that no token is put in a URL.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import APIRouter, Depends, Path, Query, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import StreamingResponse

from service.api.bodies import JsonBodyRoute
from service.api.dependencies import RuntimeDep, origin_allowed, read_access, stream_access, ws_read_access
from service.api.schemas import ErrorOut, RobotId, TicketOut
from service.api.tickets import TICKET_TTL
from service.errors import InvalidRequest
from service.hub import Hub
from wire.errors import ProtocolError
from wire.keys import validate_robot_id

router = APIRouter(prefix="/v1", tags=["telemetry"], route_class=JsonBodyRoute)

KEEPALIVE = 10.0  # [s]


def _kinds(events: str | None) -> frozenset[str]:
    if not events:
        return Hub.KINDS
    kinds = frozenset(e.strip() for e in events.split(",") if e.strip())
    bad = kinds - Hub.KINDS
    if bad or not kinds:
        raise InvalidRequest(f"unknown event kind(s) {sorted(bad)}; use {sorted(Hub.KINDS)}", field="events")
    return kinds


@router.get(
    "/robots/{robot}/telemetry",
    dependencies=[Depends(stream_access)],
    response_class=StreamingResponse,
    responses={
        200: {"content": {"text/event-stream": {}}, "description": "event stream"},
        404: {"model": ErrorOut, "description": "ROBOT_UNKNOWN"},
        401: {"model": ErrorOut},
    },
    summary="Live telemetry, status and pose of one robot (Server-Sent Events)",
)
async def sse_telemetry(
    request: Request,
    rt: RuntimeDep,
    robot: Annotated[RobotId, Path()],
    events: Annotated[
        str | None, Query(max_length=64, description="comma list of telemetry,status,pose")
    ] = None,
) -> StreamingResponse:
    kinds = _kinds(events)
    rt.get_robot(robot)  # 404 ROBOT_UNKNOWN for a robot never seen
    sub = rt.subscribe(frozenset({robot}), kinds)

    async def stream() -> AsyncIterator[bytes]:
        try:
            yield b"retry: 2000\n: connected\n\n"
            while True:
                try:
                    ev = await asyncio.wait_for(sub.queue.get(), KEEPALIVE)
                except TimeoutError:
                    if await request.is_disconnected():
                        return
                    yield b": keep-alive\n\n"
                    continue
                yield f"event: {ev.kind}\ndata: {json.dumps(ev.data, allow_nan=False)}\n\n".encode()
        finally:
            rt.unsubscribe(sub)

    return StreamingResponse(
        stream(),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )


@router.post(
    "/telemetry/ticket",
    dependencies=[Depends(read_access)],
    response_model=TicketOut,
    responses={401: {"model": ErrorOut}},
    summary="A one-time ticket for the WebSocket or the SSE stream (no token in the URL)",
)
async def telemetry_ticket(rt: RuntimeDep) -> TicketOut:
    return TicketOut(ticket=rt.tickets.issue(), expires_in=TICKET_TTL)


@router.websocket("/telemetry")
async def ws_telemetry(
    websocket: WebSocket,
    rt: RuntimeDep,
    robot: Annotated[list[str] | None, Query()] = None,
    events: Annotated[str | None, Query(max_length=64)] = None,
) -> None:
    """Live events of every robot (or of the ``robot`` query values) as JSON text frames."""
    if not origin_allowed(rt, websocket):
        await websocket.close(code=1008, reason="origin not allowed")
        return
    if not ws_read_access(rt, websocket):
        await websocket.close(code=1008, reason="missing or invalid token or ticket")
        return
    try:
        if robot is not None and len(robot) > 256:
            raise ProtocolError("robot", "at most 256 robots")
        for r in robot or ():
            validate_robot_id(r)
    except ProtocolError as exc:
        await websocket.close(code=1008, reason=str(exc)[:120])
        return
    try:
        kinds = _kinds(events)
    except InvalidRequest as exc:
        await websocket.close(code=1008, reason=exc.detail[:120])
        return
    await websocket.accept()
    sub = rt.subscribe(frozenset(robot) if robot else None, kinds)

    async def drain_client() -> None:  # detect the client going away; its messages are ignored
        while True:
            await websocket.receive_text()

    reader = asyncio.create_task(drain_client())
    try:
        while not reader.done():
            getter = asyncio.ensure_future(sub.queue.get())
            done, _ = await asyncio.wait({getter, reader}, return_when=asyncio.FIRST_COMPLETED)
            if getter not in done:
                getter.cancel()
                break
            ev = getter.result()
            await websocket.send_text(
                json.dumps({"event": ev.kind, "robot": ev.robot, "data": ev.data}, allow_nan=False)
            )
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        rt.unsubscribe(sub)
        reader.cancel()
