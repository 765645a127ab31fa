"""FastAPI dependencies: the runtime of the app and the bearer-token checks.

Every route, the token checks included, reaches the runtime through :func:`get_runtime`, so
``app.dependency_overrides[get_runtime]`` swaps it whole (see :func:`service.app.create_app`).
"""

from __future__ import annotations

import secrets
from typing import Annotated

from fastapi import Depends, Query, WebSocket
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.requests import HTTPConnection

from service.core import Runtime
from service.errors import Unauthorized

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
    rt: RuntimeDep,
    cred: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
    token: Annotated[str | None, Query(description="token for clients that cannot set headers (SSE)")] = None,
) -> None:
    """Read routes: open when ``REFCART_OPEN_READS`` is set, else the token (header or ``?token=``)."""
    if rt.settings.open_reads:
        return
    _check(rt, cred.credentials if cred else token)


def ws_read_access(rt: Runtime, websocket: WebSocket) -> bool:
    """WebSocket variant of :func:`read_access` (header or ``?token=``); True when allowed."""
    if rt.settings.open_reads:
        return True
    auth = websocket.headers.get("authorization", "")
    token = auth[7:] if auth.lower().startswith("bearer ") else websocket.query_params.get("token")
    try:
        _check(rt, token)
    except Unauthorized:
        return False
    return True
