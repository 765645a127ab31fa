"""A pure-ASGI guard in front of the whole app: body size, token before body, failed-token throttle,
security headers.

It runs before FastAPI reads anything, so a hostile request costs a header parse, not a body:

- a body over ``max_body`` bytes gets 413 ``BODY_TOO_LARGE`` from its ``Content-Length``, before one
  byte of it is read; a chunked body is counted as it streams and cut off at the limit;
- a mutating request (``POST``/``PUT``/``PATCH``/``DELETE``) under ``/v1`` without the right bearer token
  gets 401 before its body is read (the routes check the token again: defence in depth);
- a client (by peer address) that failed the token ``throttle_failures`` times within
  ``throttle_window`` seconds gets 429 ``TOO_MANY_FAILURES`` with ``Retry-After`` until the window
  passes; the table of clients is bounded (oldest forgotten first);
- every HTTP response carries a Content-Security-Policy, ``X-Frame-Options: DENY``,
  ``X-Content-Type-Options: nosniff`` and ``Referrer-Policy: no-referrer``.

Error bodies have the service's ``{"code", "detail"}`` shape.
"""

from __future__ import annotations

import json
import secrets
import time
from collections import OrderedDict, deque
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

__all__ = ["CSP", "HttpGuard"]

MUTATING = frozenset({"POST", "PUT", "PATCH", "DELETE"})
#: the dashboard loads only its own files; it talks to this origin over HTTP and WebSocket
CSP = ("default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
       "connect-src 'self' ws: wss:; object-src 'none'; base-uri 'none'; frame-ancestors 'none'; "
       "form-action 'self'")
SECURITY_HEADERS = [
    (b"content-security-policy", CSP.encode()),
    (b"x-frame-options", b"DENY"),
    (b"x-content-type-options", b"nosniff"),
    (b"referrer-policy", b"no-referrer"),
]
MAX_CLIENTS = 4096  # [-] clients whose failed tokens are remembered


class HttpGuard:
    """ASGI middleware; see the module docstring.

    Parameters
    ----------
    app : ASGI app
        The FastAPI application.
    token : callable
        ``token() -> str | None``: the expected bearer token (None: mutations are refused).
    max_body : int
        [bytes] largest request body.
    throttle_failures : int
        [-] failed tokens from one client within ``throttle_window`` before it is throttled.
    throttle_window : float
        [s] window of the failed-token count.
    clock : callable
        Monotonic clock [s] (tests pass their own).
    """

    def __init__(self, app: ASGIApp, token: Callable[[], str | None], max_body: int = 1 << 20,
                 throttle_failures: int = 20, throttle_window: float = 60.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.app = app
        self.token = token
        self.max_body = int(max_body)
        self.throttle_failures = int(throttle_failures)
        self.throttle_window = float(throttle_window)
        self.clock = clock
        self._failures: OrderedDict[str, deque[float]] = OrderedDict()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = {k.lower(): v for k, v in scope.get("headers", [])}

        async def send_secure(message: Message) -> None:
            if message["type"] == "http.response.start":
                message.setdefault("headers", [])
                message["headers"] = [*message["headers"], *SECURITY_HEADERS]
            await send(message)

        client = (scope.get("client") or ("?", 0))[0]
        if scope.get("method") in MUTATING and scope.get("path", "").startswith("/v1/"):
            retry = self._throttled(client)
            if retry is not None:
                await _error(send_secure, 429, "TOO_MANY_FAILURES", "too many failed tokens from this client",
                             [(b"retry-after", str(retry).encode())])
                return
            why = self._token_problem(headers.get(b"authorization"))
            if why is not None:
                self._fail(client)
                await _error(send_secure, 401, "UNAUTHORIZED", why, [(b"www-authenticate", b"Bearer")])
                return
        length = headers.get(b"content-length")
        if length is not None:
            try:
                n = int(length)
            except ValueError:
                await _error(send_secure, 400, "BAD_REQUEST", "Content-Length is not a number")
                return
            if n > self.max_body:
                await _error(send_secure, 413, "BODY_TOO_LARGE",
                             f"the body is {n} bytes; the limit is {self.max_body}")
                return
        seen = 0
        state = {"started": False, "cut": False}

        async def receive_capped() -> Message:
            nonlocal seen
            if state["cut"]:
                return {"type": "http.disconnect"}
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_body:  # a body without Content-Length, streamed past the limit
                    state["cut"] = True
                    if not state["started"]:
                        state["started"] = True
                        await _error(send_secure, 413, "BODY_TOO_LARGE",
                                     f"the body is over {self.max_body} bytes")
                    return {"type": "http.disconnect"}  # the app sees the client go away
            return message

        async def send_tracked(message: Message) -> None:
            if state["cut"]:
                return  # the 413 is the answer; whatever the app says after it is dropped
            if message["type"] == "http.response.start":
                state["started"] = True
            await send_secure(message)

        try:
            await self.app(scope, receive_capped, send_tracked)
        except Exception:
            if not state["cut"]:
                raise  # a real error of the app; only the cut-off body is ours to swallow

    def _token_problem(self, auth: bytes | None) -> str | None:
        """None when ``auth`` carries the expected token, else why not (the routes' wording)."""
        expected = self.token()
        if not expected:
            return "this service has no token configured (set REFCART_TOKEN): mutations are refused"
        if auth is None or auth[:7].lower() != b"bearer ":
            return "missing bearer token (Authorization: Bearer <token>)"
        if not secrets.compare_digest(auth[7:].strip(), expected.encode()):
            return "invalid bearer token"
        return None

    def _prune(self, q: deque[float], now: float) -> None:
        while q and q[0] <= now - self.throttle_window:
            q.popleft()

    def _throttled(self, client: str) -> int | None:
        q = self._failures.get(client)
        if q is None:
            return None
        now = self.clock()
        self._prune(q, now)
        if len(q) < self.throttle_failures:
            return None
        return max(1, int(q[0] + self.throttle_window - now + 0.999))

    def _fail(self, client: str) -> None:
        q = self._failures.pop(client, None) or deque(maxlen=self.throttle_failures)
        q.append(self.clock())
        self._failures[client] = q  # most recent last
        while len(self._failures) > MAX_CLIENTS:
            self._failures.popitem(last=False)


async def _error(send: Send, status: int, code: str, detail: str,
                 extra: list[tuple[bytes, bytes]] | None = None) -> None:
    body = json.dumps({"code": code, "detail": detail}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close"), *(extra or [])]})
    await send({"type": "http.response.body", "body": body})
