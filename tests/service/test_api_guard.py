"""The pure-ASGI guard: body limit before reading, token before body, refused-credentials throttle,
headers.

In process (TestClient) for the rules; over real sockets to a real uvicorn server for the 100 MB body
that must be refused before it is read, and for the client address the throttle keys on (uvicorn
configured as ``refcart serve`` configures it: ``X-Forwarded-For`` believed only from configured proxies).
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from collections.abc import Iterator

import httpx
import pytest
import uvicorn
from fastapi import FastAPI, Header, Request, WebSocket
from fastapi.responses import JSONResponse
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from refcart.serve import uvicorn_config
from service.api.guard import CSP, HttpGuard, note_auth_failure
from service.settings import Settings

pytestmark = pytest.mark.process

TOKEN = "s3cret"


def _app(max_body: int = 1000, failures: int = 3, window: float = 60.0, clock=time.monotonic,
         max_peers: int = 4096):
    """The guard in front of a small app: a mutation, a cancel, a read that checks the token as the
    routes do, an open read, a stream that takes the ticket ``good``, a WebSocket and ``/v1/whoami``
    (the client address the app sees)."""
    inner = FastAPI()
    seen: list[int] = []

    def authorized(auth: str | None, ticket: str | None = None) -> bool:
        return auth == f"Bearer {TOKEN}" or (auth is None and ticket == "good")

    @inner.post("/v1/echo")
    async def echo(request: Request) -> dict:
        body = await request.body()
        seen.append(len(body))
        return {"n": len(body)}

    @inner.delete("/v1/goals/{goal}")
    async def cancel(goal: str) -> dict:
        return {"id": goal, "state": "canceled"}

    @inner.get("/v1/read")
    async def read(authorization: str | None = Header(None), ticket: str | None = None):
        if not authorized(authorization, ticket):
            return JSONResponse({"code": "UNAUTHORIZED", "detail": "no"}, status_code=401)
        return {"ok": True}

    @inner.get("/v1/open")
    async def open_read() -> dict:
        return {"ok": True}

    @inner.get("/v1/whoami")
    async def whoami(request: Request) -> dict:
        return {"client": request.client.host if request.client else None}

    @inner.websocket("/v1/ws")
    async def ws(websocket: WebSocket) -> None:
        if not authorized(websocket.headers.get("authorization"), websocket.query_params.get("ticket")):
            note_auth_failure(websocket.scope)
            await websocket.close(code=1008)
            return
        await websocket.accept()
        await websocket.send_text("hello")
        await websocket.close()

    guard = HttpGuard(inner, token=lambda: TOKEN, max_body=max_body, throttle_failures=failures,
                      throttle_window=window, clock=clock, max_peers=max_peers)
    return guard, seen


AUTH = {"Authorization": f"Bearer {TOKEN}"}


def test_body_within_the_limit_passes_and_over_it_is_413_unread() -> None:
    guard, seen = _app(max_body=1000)
    c = TestClient(guard)
    r = c.post("/v1/echo", content=b"x" * 1000, headers=AUTH)
    assert r.status_code == 200 and r.json() == {"n": 1000}  # positive control: at the limit
    r = c.post("/v1/echo", content=b"x" * 1001, headers=AUTH)
    assert r.status_code == 413 and r.json()["code"] == "BODY_TOO_LARGE"
    assert seen == [1000]  # the route never ran for the large body


def test_chunked_body_is_cut_at_the_limit() -> None:
    guard, seen = _app(max_body=1000)
    c = TestClient(guard)

    def chunks(n: int):
        for _ in range(n):
            yield b"y" * 300

    assert c.post("/v1/echo", content=chunks(3), headers=AUTH).status_code == 200  # 900 bytes
    r = c.post("/v1/echo", content=chunks(4), headers=AUTH)  # 1200 bytes, no Content-Length
    assert r.status_code == 413 and r.json()["code"] == "BODY_TOO_LARGE"
    assert seen == [900]


@pytest.mark.parametrize(
    ("headers", "detail"),
    [({}, "missing bearer token"), ({"Authorization": "Bearer nope"}, "invalid bearer token"),
     ({"Authorization": f"Basic {TOKEN}"}, "missing bearer token")],
)
def test_mutation_without_the_token_is_401_before_the_body(headers: dict, detail: str) -> None:
    guard, seen = _app()
    r = TestClient(guard).post("/v1/echo", content=b"z" * 10, headers=headers)
    assert r.status_code == 401 and r.json()["code"] == "UNAUTHORIZED" and detail in r.json()["detail"]
    assert r.headers["www-authenticate"] == "Bearer"
    assert seen == []
    assert TestClient(guard).post("/v1/echo", content=b"z" * 10, headers=AUTH).status_code == 200
    assert seen == [10]


def test_reads_are_left_to_the_routes() -> None:
    guard, _ = _app()
    c = TestClient(guard)
    assert c.get("/v1/read", headers=AUTH).status_code == 200
    assert c.get("/v1/read").status_code == 401  # the route's answer, not the guard's
    assert c.get("/v1/open").status_code == 200


BAD = {"Authorization": "Bearer wrong"}


def test_bad_tokens_throttle_the_peer_but_never_the_right_token() -> None:
    """A flood of bad tokens from the holder's own address: the holder's POST and cancel still pass."""
    now = [1000.0]
    guard, seen = _app(failures=3, window=10.0, clock=lambda: now[0])
    c = TestClient(guard)
    assert [c.post("/v1/echo", headers=BAD).status_code for _ in range(3)] == [401, 401, 401]
    r = c.post("/v1/echo", headers=BAD)  # the peer is throttled now
    assert r.status_code == 429 and r.json()["code"] == "TOO_MANY_FAILURES"
    assert 1 <= int(r.headers["retry-after"]) <= 10
    assert c.post("/v1/echo").status_code == 429  # no token at all: throttled as well
    for _ in range(3):  # the holder, between more bad guesses: served each time
        assert c.post("/v1/echo", content=b"go", headers=AUTH).status_code == 200
        r = c.delete("/v1/goals/g1", headers=AUTH)
        assert r.status_code == 200 and r.json()["state"] == "canceled"
        assert c.post("/v1/echo", headers=BAD).status_code == 429
    assert seen == [2, 2, 2]
    now[0] += 10.5  # the window passes: forgiven
    assert c.post("/v1/echo", headers=BAD).status_code == 401


def test_bad_token_reads_count_and_are_throttled() -> None:
    guard, _ = _app(failures=3)
    c = TestClient(guard)
    assert [c.get("/v1/read", headers=BAD).status_code for _ in range(3)] == [401, 401, 401]
    r = c.get("/v1/read", headers=BAD)
    assert r.status_code == 429 and r.json()["code"] == "TOO_MANY_FAILURES" and "retry-after" in r.headers
    assert c.get("/v1/open").status_code == 429  # no credentials from a throttled peer: not even open reads
    assert c.post("/v1/echo", headers=BAD).status_code == 429  # one count for reads and mutations
    assert c.get("/v1/read", headers=AUTH).status_code == 200  # the right token: never throttled
    assert c.get("/v1/open", headers=AUTH).status_code == 200
    assert c.get("/healthz").status_code == 404  # outside /v1: the app's answer, never a 429


def test_a_ticket_reaches_the_stream_of_a_throttled_peer_but_a_bad_token_beside_it_does_not() -> None:
    guard, _ = _app(failures=3)
    c = TestClient(guard)
    for _ in range(3):
        assert c.get("/v1/read", params={"ticket": "forged"}).status_code == 401  # refused tickets count
    assert c.get("/v1/read", headers=BAD).status_code == 429
    assert c.get("/v1/read", params={"ticket": "good"}).status_code == 200  # the holder's browser
    assert c.get("/v1/read", params={"ticket": "good"}, headers=BAD).status_code == 429  # no bypass
    assert c.post("/v1/echo", params={"ticket": "good"}).status_code == 429  # tickets do not mutate


def test_websockets_count_and_are_throttled_like_reads() -> None:
    guard, _ = _app(failures=3)
    c = TestClient(guard)
    with c.websocket_connect("/v1/ws", headers=AUTH) as ws:  # positive control
        assert ws.receive_text() == "hello"
    for _ in range(3):
        with pytest.raises(WebSocketDisconnect):
            with c.websocket_connect("/v1/ws", headers=BAD):
                pass
    assert c.get("/v1/read", headers=BAD).status_code == 429  # the refused sockets counted
    with pytest.raises(WebSocketDisconnect) as refused:
        with c.websocket_connect("/v1/ws?ticket=good", headers=BAD):
            pass
    assert refused.value.code == 1008
    with c.websocket_connect("/v1/ws", headers=AUTH) as ws:  # the right token: never throttled
        assert ws.receive_text() == "hello"
    with c.websocket_connect("/v1/ws?ticket=good") as ws:  # nor a ticket without a header
        assert ws.receive_text() == "hello"


def test_the_throttle_keys_on_the_peer_and_its_table_is_bounded() -> None:
    guard, _ = _app(failures=3, max_peers=64)
    attacker = TestClient(guard, client=("10.0.0.66", 40000))
    holder = TestClient(guard, client=("10.0.0.1", 40001))
    for _ in range(3):
        attacker.post("/v1/echo", headers={**BAD, "X-Forwarded-For": "10.0.0.1"})
    assert attacker.post("/v1/echo", headers=BAD).status_code == 429
    assert holder.post("/v1/echo", headers=BAD).status_code == 401  # another peer: not throttled
    for i in range(1000):  # failures from many peers: the table stays within its bound
        r = TestClient(guard, client=(f"10.1.{i // 250}.{i % 250}", 1)).get("/v1/read", headers=BAD)
        assert r.status_code == 401
        assert guard.peers <= 64
    assert guard.peers == 64


def test_security_headers_on_every_response() -> None:
    guard, _ = _app()
    c = TestClient(guard)
    for r in (c.get("/v1/read"), c.post("/v1/echo"), c.get("/nowhere")):
        assert r.headers["content-security-policy"] == CSP
        assert r.headers["x-frame-options"] == "DENY"
        assert r.headers["x-content-type-options"] == "nosniff"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def _running(config: uvicorn.Config) -> Iterator[None]:
    """A real uvicorn server on loopback, in a thread, for the block."""
    server = uvicorn.Server(config)
    th = threading.Thread(target=server.run, daemon=True)
    th.start()
    deadline = time.monotonic() + 20
    while not server.started:
        assert th.is_alive() and time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.02)
    try:
        yield
    finally:
        server.should_exit = True
        th.join(10)


def test_real_server_refuses_100_mb_unauthenticated_body_without_reading_it() -> None:
    guard, seen = _app(max_body=1 << 20)
    port = _free_port()
    with _running(uvicorn.Config(guard, host="127.0.0.1", port=port, log_level="warning")):
        for headers, want in ((b"", b"401"), (f"Authorization: Bearer {TOKEN}\r\n".encode(), b"413")):
            with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
                t0 = time.monotonic()
                s.sendall(b"POST /v1/echo HTTP/1.1\r\nHost: x\r\nContent-Type: application/octet-stream\r\n"
                          + headers + b"Content-Length: 100000000\r\n\r\n" + b"x" * 65536)
                reply = s.recv(4096)
                elapsed = time.monotonic() - t0
            assert reply.split(b" ")[1] == want, reply[:200]
            assert elapsed < 2.0  # answered from the headers, not after 100 MB
        with socket.create_connection(("127.0.0.1", port), timeout=10) as s:  # positive control
            s.sendall(b"POST /v1/echo HTTP/1.1\r\nHost: x\r\n" + f"Authorization: Bearer {TOKEN}\r\n".encode()
                      + b"Content-Length: 5\r\nConnection: close\r\n\r\nhello")
            assert s.recv(4096).split(b" ")[1] == b"200"
        assert seen == [5]


def _xff(ip: str, auth: dict | None = None) -> dict:
    return {**(auth or BAD), "X-Forwarded-For": ip}


def test_real_server_believes_x_forwarded_for_only_from_configured_proxies() -> None:
    """uvicorn as ``refcart serve`` configures it.  By default the socket peer (loopback) is the client:
    a forwarded header neither spreads guesses over invented addresses nor aims the throttle at
    another address.  With loopback configured as a proxy, its forwarded address is the client."""
    guard, _ = _app(failures=3)
    port = _free_port()
    settings = Settings(host="127.0.0.1", port=port)
    assert settings.trusted_proxies == []
    with _running(uvicorn_config(guard, settings, "warning")), \
            httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10) as c:
        assert c.get("/v1/whoami", headers=_xff("10.0.0.7", AUTH)).json() == {"client": "127.0.0.1"}
        codes = [c.post("/v1/echo", headers=_xff(f"10.0.0.{i}")).status_code for i in range(1, 5)]
        assert codes == [401, 401, 401, 429]  # four invented addresses, one peer: throttled
        assert c.post("/v1/echo", headers=_xff("10.0.0.99")).status_code == 429
        assert c.post("/v1/echo", headers=_xff("10.0.0.99", AUTH)).status_code == 200  # the holder

    guard, _ = _app(failures=3)
    port = _free_port()
    settings = Settings(host="127.0.0.1", port=port, trusted_proxies=["127.0.0.1"])
    with _running(uvicorn_config(guard, settings, "warning")), \
            httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10) as c:
        assert c.get("/v1/whoami", headers=_xff("10.0.0.7", AUTH)).json() == {"client": "10.0.0.7"}
        codes = [c.post("/v1/echo", headers=_xff(f"10.0.0.{i}")).status_code for i in range(1, 5)]
        assert codes == [401, 401, 401, 401]  # four forwarded clients, one failure each
        codes = [c.post("/v1/echo", headers=_xff("10.0.0.7")).status_code for _ in range(4)]
        assert codes == [401, 401, 401, 429]  # the forwarded client is the one throttled
        assert c.post("/v1/echo", headers=_xff("10.0.0.8")).status_code == 401  # not its neighbour
