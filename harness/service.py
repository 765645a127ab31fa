"""``refcart serve`` as a test process: started on a free port, waited for, and a client for it.

The service tests connect every process to a hub in the test process (as zenohd in the compose
topology).  Processes started without a :class:`~harness.procs.Procs` of their own go to one shared
group (:func:`service_procs`, logs under ``tests/artifacts/service/``), which ``tests/service/conftest.py``
closes at the end of the session; a test still stops its own processes as soon as it is done with them.
"""

from __future__ import annotations

import contextlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import httpx

from .paths import ARTIFACTS
from .ports import free_port
from .procs import READY_TIMEOUT, Proc, Procs
from .wait import wait_until

SERVICE_ARTIFACTS = ARTIFACTS / "service"
TOKEN = "test-token-0123456789"
ROBOTS_TIMEOUT = 30.0  # [s] every robot online with a pose, once the service is ready
HTTP_TIMEOUT = 30.0  # [s] of one request of a test client

_SHARED: list[Procs] = []


def service_procs() -> Procs:
    """The shared group of the service tests' processes (created on first use)."""
    if not _SHARED:
        _SHARED.append(Procs(SERVICE_ARTIFACTS))
    return _SHARED[0]


def close_service_procs() -> None:
    """Stop whatever is left in the shared group (end of the session)."""
    while _SHARED:
        _SHARED.pop().close()


def start(name: str, argv: Sequence[str], env: Mapping[str, str | None] | None = None,
          procs: Procs | None = None) -> Proc:
    """Start ``refcart <argv>`` (``--connect`` is the caller's) in ``procs`` or the shared group."""
    return (procs or service_procs()).refcart(name, *argv, connect=False, env=env)


@dataclass
class Service:
    """A running ``refcart serve``."""

    proc: Proc
    base: str  # http://127.0.0.1:<port>
    token: str
    db: Path
    endpoint: str  # the Zenoh endpoint it connects to
    procs: list[Proc] = field(default_factory=list)  # companions (tracker, sim) started with it

    @property
    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}

    def client(self, **kw) -> httpx.Client:
        """An ``httpx.Client`` on ``base`` with the bearer token (the caller closes it)."""
        timeout = kw.pop("timeout", HTTP_TIMEOUT)
        return httpx.Client(base_url=self.base, headers=self.auth, timeout=timeout, **kw)


def start_service(name: str, endpoint: str, db: Path, *, token: str = TOKEN,
                  env: Mapping[str, str | None] | None = None, extra: Sequence[str] | None = None,
                  procs: Procs | None = None, timeout: float = READY_TIMEOUT) -> Service:
    """Start ``refcart serve`` on a free port connected to ``endpoint`` and wait for ``/readyz``.

    Parameters
    ----------
    name : str
        Process (and log) name.
    endpoint : str
        Zenoh endpoint to connect to.
    db : Path
        SQLite goal log.
    token, env, extra
        ``REFCART_TOKEN``; more environment; more ``serve`` arguments.
    procs : Procs, optional
        Group to start it in (default: :func:`service_procs`).
    timeout : float
        [s] until ``/readyz`` answers 200.

    Raises
    ------
    AssertionError
        If the process exits first or is not ready in time (it is then stopped), with its log's tail.
    """
    port = free_port()
    proc = start(name, ["serve", "--port", str(port), "--db", str(db), "--connect", endpoint,
                        "--log-level", "warning", *(extra or [])],
                 {"REFCART_TOKEN": token, **(env or {})}, procs)
    svc = Service(proc, f"http://127.0.0.1:{port}", token, db, endpoint)

    def ready() -> bool:
        if not proc.alive():
            raise AssertionError(f"{name} exited with {proc.returncode}:\n{proc.tail()}")
        with contextlib.suppress(httpx.HTTPError):
            return httpx.get(svc.base + "/readyz", timeout=2.0).status_code == 200
        return False

    try:
        wait_until(ready, timeout, 0.2, lambda: f"{name} /readyz:\n{proc.tail()}")
    except AssertionError:
        proc.stop()
        raise
    return svc


def wait_robots(svc: Service, robots: Sequence[str], timeout: float = ROBOTS_TIMEOUT) -> None:
    """Wait until every robot of ``robots`` is online with a pose in ``GET /v1/robots``."""
    online: set[str] = set()

    def all_online() -> bool:
        nonlocal online
        with contextlib.suppress(httpx.HTTPError):
            items = httpx.get(svc.base + "/v1/robots", headers=svc.auth, timeout=5.0).json()["items"]
            online = {r["id"] for r in items if r["online"] and r["pose"] is not None}
        return set(robots) <= online

    wait_until(all_online, timeout, 0.2, lambda: f"robots {sorted(set(robots) - online)} online")
