"""A pure-ASGI guard in front of the whole app: body size, token before body, failed-credentials
throttle, security headers.

It runs before FastAPI reads anything, so a hostile request costs a header parse, not a body:

- a body over ``max_body`` bytes gets 413 ``BODY_TOO_LARGE`` from its ``Content-Length``, before one
  byte of it is read; a chunked body is counted as it streams and cut off at the limit;
- a mutating request (``POST``/``PUT``/``PATCH``/``DELETE``) under ``/v1`` without the right bearer token
  gets 401 before its body is read (the routes check the token again: defence in depth);
- the throttle: a peer whose credentials were refused ``throttle_failures`` times within
  ``throttle_window`` seconds gets 429 ``TOO_MANY_FAILURES`` with ``Retry-After`` on every ``/v1``
  request (HTTP or WebSocket, read or mutation) that does not carry the right token, until the window
  passes.  The token is checked first: a request with the right token is never throttled, so a flood
  of bad guesses from the holder's own address (loopback) cannot lock the holder out, nor stop a
  cancel.  A refusal is the guard's 401, the app's 401, or a WebSocket the app refused for its
  credentials (:func:`note_auth_failure`).  A request with no ``Authorization`` header and a
  ``?ticket=`` is left to the app even when throttled (a ticket is 192 random bits: no guess; a
  ticket is what a token holder's browser streams with).  The table of peers is bounded (``max_peers``,
  oldest forgotten first);
- every HTTP response carries a Content-Security-Policy, ``X-Frame-Options: DENY``,
  ``X-Content-Type-Options: nosniff`` and ``Referrer-Policy: no-referrer``.

The peer is ``scope["client"]``: the socket peer, unless the server was told to believe a proxy's
``X-Forwarded-For`` (``refcart serve`` does so only for ``REFCART_TRUSTED_PROXIES``).  The throttle
does not deny a guesser the answer (the right token still passes); what makes guessing hopeless is the
token's entropy (``refcart up`` generates 192 bits).  It sheds the cost of a flood of failures.

Error bodies have the service's ``{"code", "detail"}`` shape.
"""

from __future__ import annotations

import json
import secrets
import time
from collections import OrderedDict, deque
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any
from urllib.parse import parse_qsl

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

__all__ = ["CSP", "HttpGuard", "note_auth_failure"]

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
MAX_PEERS = 4096  # [-] peers whose refused credentials are remembered
#: the scope key an app sets on a connection it refused for its credentials (see note_auth_failure)
AUTH_FAILED = "refcart.auth_failed"
WS_POLICY_VIOLATION = 1008  # WebSocket close code of a refused connection (the client sees HTTP 403)


def note_auth_failure(scope: Scope) -> None:
    """Tell the guard that the app refused this connection for its credentials (a WebSocket: HTTP
    answers are judged by their 401 status), so that it counts against the peer's throttle."""
    scope[AUTH_FAILED] = True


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
        [-] refused credentials from one peer within ``throttle_window`` before it is throttled.
    throttle_window : float
        [s] window of the count.
    clock : callable
        Monotonic clock [s] (tests pass their own).
    max_peers : int
        [-] peers remembered (the least recently refused is forgotten first).
    """

    def __init__(self, app: ASGIApp, token: Callable[[], str | None], max_body: int = 1 << 20,
                 throttle_failures: int = 20, throttle_window: float = 60.0,
                 clock: Callable[[], float] = time.monotonic, max_peers: int = MAX_PEERS) -> None:
        self.app = app
        self.token = token
        self.max_body = int(max_body)
        self.throttle_failures = int(throttle_failures)
        self.throttle_window = float(throttle_window)
        self.clock = clock
        self.max_peers = int(max_peers)
        self._failures: OrderedDict[str, deque[float]] = OrderedDict()

    @property
    def peers(self) -> int:
        """[-] peers in the failure table now (bounded by ``max_peers``)."""
        return len(self._failures)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "websocket":
            await self._websocket(scope, receive, send)
            return
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = {k.lower(): v for k, v in scope.get("headers", [])}

        async def send_secure(message: Message) -> None:
            if message["type"] == "http.response.start":
                message.setdefault("headers", [])
                message["headers"] = [*message["headers"], *SECURITY_HEADERS]
            await send(message)

        peer = _peer(scope)
        if scope.get("path", "").startswith("/v1/"):
            auth = headers.get(b"authorization")
            why = self._token_problem(auth)
            if why is not None:  # only a request without the right token is ever throttled
                retry = self._throttled(peer, auth, scope)
                if retry is not None:
                    await _error(send_secure, 429, "TOO_MANY_FAILURES",
                                 "too many refused credentials from this client",
                                 [(b"retry-after", str(retry).encode())])
                    return
                if scope.get("method") in MUTATING:
                    self._fail(peer)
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
                if message.get("status") == 401:  # the routes refused its credentials (a read, a ticket)
                    self._fail(peer)
            await send_secure(message)

        try:
            await self.app(scope, receive_capped, send_tracked)
        except Exception:
            if not state["cut"]:
                raise  # a real error of the app; only the cut-off body is ours to swallow

    async def _websocket(self, scope: Scope, receive: Receive, send: Send) -> None:
        """A WebSocket: throttled as an HTTP read; a refusal the app notes counts against the peer."""
        peer = _peer(scope)
        headers = {k.lower(): v for k, v in scope.get("headers", [])}
        auth = headers.get(b"authorization")
        if (scope.get("path", "").startswith("/v1/") and self._token_problem(auth) is not None
                and self._throttled(peer, auth, scope) is not None):
            message = await receive()  # websocket.connect
            if message["type"] == "websocket.connect":
                await send({"type": "websocket.close", "code": WS_POLICY_VIOLATION,
                            "reason": "too many refused credentials from this client"})
            return
        accepted = False

        async def send_tracked(message: Message) -> None:
            nonlocal accepted
            if message["type"] == "websocket.accept":
                accepted = True
            elif message["type"] == "websocket.close" and not accepted and scope.get(AUTH_FAILED):
                self._fail(peer)
            await send(message)

        await self.app(scope, receive, send_tracked)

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

    def _throttled(self, peer: str, auth: bytes | None, scope: Scope) -> int | None:
        """[s] to wait (``Retry-After``) when ``peer`` is throttled for a request without the right
        token, else None.  A ticket without an ``Authorization`` header is left to the app."""
        q = self._failures.get(peer)
        if q is None:
            return None
        now = self.clock()
        self._prune(q, now)
        if len(q) < self.throttle_failures:
            return None
        if auth is None and scope.get("method") not in MUTATING and _has_ticket(scope):
            return None
        return max(1, int(q[0] + self.throttle_window - now + 0.999))

    def _fail(self, peer: str) -> None:
        q = self._failures.pop(peer, None) or deque(maxlen=self.throttle_failures)
        q.append(self.clock())
        self._failures[peer] = q  # most recent last
        while len(self._failures) > self.max_peers:
            self._failures.popitem(last=False)


def _peer(scope: Scope) -> str:
    """The client address the server reports: the socket peer (or a trusted proxy's forwarded one)."""
    client = scope.get("client")
    return str(client[0]) if client else "?"


def _has_ticket(scope: Scope) -> bool:
    query = scope.get("query_string", b"")
    return b"ticket=" in query and any(k == "ticket" for k, _ in parse_qsl(query.decode("latin-1")))


async def _error(send: Send, status: int, code: str, detail: str,
                 extra: list[tuple[bytes, bytes]] | None = None) -> None:
    body = json.dumps({"code": code, "detail": detail}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close"), *(extra or [])]})
    await send({"type": "http.response.body", "body": body})
