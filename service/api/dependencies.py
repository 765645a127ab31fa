"""FastAPI dependencies: the runtime of the app and the bearer-token (and stream-ticket) checks.

Every route, the token checks included, reaches the runtime through :func:`get_runtime`, so
``app.dependency_overrides[get_runtime]`` swaps it whole (see :func:`service.api.app.create_app`).
"""

from __future__ import annotations

import secrets
from typing import Annotated

from fastapi import Depends, Query, WebSocket
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.requests import HTTPConnection

from service.api.guard import note_auth_failure
from service.errors import Unauthorized
from service.runtime import Runtime

_bearer = HTTPBearer(auto_error=False, description="REFCART_TOKEN (printed by `refcart up`)")


def get_runtime(conn: HTTPConnection) -> Runtime:
    """The runtime the app's lifespan started (HTTP requests and WebSockets alike)."""
    return conn.app.state.runtime


RuntimeDep = Annotated[Runtime, Depends(get_runtime)]


def _check(rt: Runtime, token: str | None) -> None:
    expected = rt.settings.token
    if not expected:
        raise Unauthorized("this service has no token configured (set REFCART_TOKEN): mutations are refused")
    if token is None:
        raise Unauthorized("missing bearer token (Authorization: Bearer <token>)")
    if not secrets.compare_digest(token.encode(), expected.encode()):
        raise Unauthorized("invalid bearer token")


def require_token(
    rt: RuntimeDep, cred: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
) -> None:
    """Mutating routes: a valid ``Authorization: Bearer`` token."""
    _check(rt, cred.credentials if cred else None)


def read_access(
    rt: RuntimeDep, cred: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
) -> None:
    """Read routes: open when ``REFCART_OPEN_READS`` is set, else the bearer token in the header.  A
    token is never accepted in the URL, where access logs and browser histories would keep it."""
    if rt.settings.open_reads:
        return
    _check(rt, cred.credentials if cred else None)


def stream_access(
    rt: RuntimeDep,
    cred: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
    ticket: Annotated[
        str | None, Query(max_length=64, description="one-time ticket from POST /v1/telemetry/ticket")
    ] = None,
) -> None:
    """The Server-Sent Events stream: :func:`read_access`, or a one-time ``?ticket=`` for clients that
    cannot set headers (``EventSource``).  Tickets open the streams only, no other route."""
    if rt.settings.open_reads:
        return
    if cred is None and ticket is not None:
        if rt.tickets.redeem(ticket):
            return
        raise Unauthorized("invalid or expired ticket (POST /v1/telemetry/ticket gives one)")
    _check(rt, cred.credentials if cred else None)


def origin_allowed(rt: Runtime, websocket: WebSocket) -> bool:
    """A browser's WebSocket must come from the service's own origin or a configured one.

    Clients that are not browsers send no ``Origin`` and are judged by their credentials alone."""
    origin = websocket.headers.get("origin")
    if origin is None:
        return True
    host = websocket.headers.get("host", "")
    own = {f"http://{host}", f"https://{host}"}
    return origin in own or origin in rt.settings.allowed_origins


def ws_read_access(rt: Runtime, websocket: WebSocket) -> bool:
    """WebSocket variant of :func:`stream_access`: the ``Authorization`` header or a one-time
    ``?ticket=`` (browsers cannot set headers on a WebSocket); True when allowed.  A refusal is noted
    for the guard's throttle (:func:`service.api.guard.note_auth_failure`)."""
    if rt.settings.open_reads:
        return True
    auth = websocket.headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        try:
            _check(rt, auth[7:])
        except Unauthorized:
            note_auth_failure(websocket.scope)
            return False
        return True
    if rt.tickets.redeem(websocket.query_params.get("ticket")):
        return True
    note_auth_failure(websocket.scope)
    return False
