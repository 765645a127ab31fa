"""Real processes for the service tests: a Zenoh hub in the test process (as zenohd in the compose
topology), and `refcart serve`, `refcart tracker`, `refcart sim` as subprocesses on loopback, each on a
free port, logs kept under tests/artifacts/service/, every process stopped at teardown.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest
from fleet_helpers import free_port  # the one free-port helper of the suite (tests/ is on sys.path)

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = ROOT / "tests" / "artifacts" / "service"
READY_TIMEOUT = 60.0  # [s] generous: two shared cores, OMPL workers to load
TOKEN = "test-token-0123456789"


@dataclass
class Proc:
    name: str
    popen: subprocess.Popen
    log: Path

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int:
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
        return self.popen.returncode

    def tail(self, n: int = 40) -> str:
        try:
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""


def start(name: str, argv: list[str], env: dict[str, str] | None = None) -> Proc:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    log = ARTIFACTS / f"{name}.log"
    out = open(log, "wb")  # noqa: SIM115 - owned by the process
    popen = subprocess.Popen(
        [sys.executable, "-m", "refcart.main", *argv],
        cwd=ROOT,
        stdout=out,
        stderr=subprocess.STDOUT,
        env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
    )
    out.close()
    return Proc(name, popen, log)


@dataclass
class Service:
    proc: Proc
    base: str
    token: str
    db: Path
    endpoint: str
    procs: list[Proc] = field(default_factory=list)

    @property
    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}

    def client(self, **kw) -> httpx.Client:
        return httpx.Client(base_url=self.base, headers=self.auth, timeout=kw.pop("timeout", 30.0), **kw)


def start_service(
    name: str,
    endpoint: str,
    db: Path,
    *,
    token: str = TOKEN,
    env: dict | None = None,
    extra: list[str] | None = None,
) -> Service:
    port = free_port()
    proc = start(
        name,
        [
            "serve",
            "--port",
            str(port),
            "--db",
            str(db),
            "--connect",
            endpoint,
            "--log-level",
            "warning",
            *(extra or []),
        ],
        {"REFCART_TOKEN": token, **(env or {})},
    )
    svc = Service(proc, f"http://127.0.0.1:{port}", token, db, endpoint)
    deadline = time.monotonic() + READY_TIMEOUT
    while time.monotonic() < deadline:
        if proc.popen.poll() is not None:
            raise RuntimeError(f"{name} exited with {proc.popen.returncode}:\n{proc.tail()}")
        with contextlib.suppress(httpx.HTTPError):
            if httpx.get(svc.base + "/readyz", timeout=2.0).status_code == 200:
                return svc
        time.sleep(0.2)
    proc.stop()
    raise RuntimeError(f"{name} not ready after {READY_TIMEOUT} s:\n{proc.tail()}")


def wait_robots(svc: Service, robots: list[str], timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    online: set[str] = set()
    while time.monotonic() < deadline:
        items = httpx.get(svc.base + "/v1/robots", headers=svc.auth, timeout=5.0).json()["items"]
        online = {r["id"] for r in items if r["online"] and r["pose"] is not None}
        if set(robots) <= online:
            return
        time.sleep(0.2)
    raise RuntimeError(f"robots {sorted(set(robots) - online)} not online after {timeout} s")


@pytest.fixture(scope="session")
def hub() -> Iterator[str]:
    """A Zenoh router in the test process; yields its endpoint."""
    from wire import zconf

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = zconf.open_session(zconf.ZenohSetup(listen=[endpoint], mode="router"))
    yield endpoint
    session.close()


@pytest.fixture(scope="session")
def zsession(hub: str):
    """A client session of the test process (subscribe to cmd/telemetry like any robot would)."""
    from wire import zconf

    s = zconf.open_session(zconf.ZenohSetup(connect=[hub], mode="client"))
    yield s
    s.close()


@pytest.fixture(scope="session")
def fleet(hub: str, tmp_path_factory) -> Iterator[Service]:
    """Service + tracker + 4 simulated carts, shared by the tests that drive carts."""
    # a pose timeout with margin: the two cores are shared with other suites running at the same time
    procs = [
        start("tracker", ["tracker", "--connect", hub, "--pose-timeout", "1.0"]),
        start("sim", ["sim", "--robots", "4", "--connect", hub]),
    ]
    svc = None
    try:
        svc = start_service("service", hub, tmp_path_factory.mktemp("fleet") / "goals.sqlite3")
        svc.procs = procs
        wait_robots(svc, [f"cart{i}" for i in range(1, 5)])
        yield svc
    finally:
        for p in ([svc.proc] if svc else []) + procs:
            p.stop()
