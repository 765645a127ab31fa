"""The pure-ASGI guard: body limit before reading, token before body, failed-token throttle, headers.

In process (TestClient) for the rules, and once over a real socket to a real uvicorn server for the
100 MB body that must be refused before it is read.
"""

from __future__ import annotations

import socket
import threading
import time

import pytest
import uvicorn
from fastapi import FastAPI, Request
from fastapi.testclient import TestClient

from service.api.guard import CSP, HttpGuard

pytestmark = pytest.mark.process

TOKEN = "s3cret"


def _app(max_body: int = 1000, failures: int = 3, window: float = 60.0, clock=time.monotonic):
    inner = FastAPI()
    seen: list[int] = []

    @inner.post("/v1/echo")
    async def echo(request: Request) -> dict:
        body = await request.body()
        seen.append(len(body))
        return {"n": len(body)}

    @inner.get("/v1/read")
    async def read() -> dict:
        return {"ok": True}

    guard = HttpGuard(inner, token=lambda: TOKEN, max_body=max_body, throttle_failures=failures,
                      throttle_window=window, clock=clock)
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
    assert TestClient(guard).get("/v1/read").status_code == 200


def test_failed_tokens_are_throttled_per_client_then_forgiven() -> None:
    now = [1000.0]
    guard, seen = _app(failures=3, window=10.0, clock=lambda: now[0])
    c = TestClient(guard)
    bad = {"Authorization": "Bearer wrong"}
    assert [c.post("/v1/echo", headers=bad).status_code for _ in range(3)] == [401, 401, 401]
    r = c.post("/v1/echo", headers=AUTH)  # even the right token waits out the window
    assert r.status_code == 429 and r.json()["code"] == "TOO_MANY_FAILURES"
    assert 1 <= int(r.headers["retry-after"]) <= 10
    now[0] += 10.5
    assert c.post("/v1/echo", headers=AUTH).status_code == 200
    assert seen == [0]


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


def test_real_server_refuses_100_mb_unauthenticated_body_without_reading_it() -> None:
    guard, seen = _app(max_body=1 << 20)
    port = _free_port()
    server = uvicorn.Server(uvicorn.Config(guard, host="127.0.0.1", port=port, log_level="warning"))
    th = threading.Thread(target=server.run, daemon=True)
    th.start()
    deadline = time.monotonic() + 20
    while not server.started:
        assert time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.02)
    try:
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
    finally:
        server.should_exit = True
        th.join(10)
