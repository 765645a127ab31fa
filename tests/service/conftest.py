"""Real processes for the service tests: a Zenoh hub in the test process (as zenohd in the compose
topology), and ``refcart serve``, ``refcart tracker``, ``refcart sim`` as subprocesses on loopback, each
on a free port, logs under ``tests/artifacts/service/``, every process stopped at teardown.

The helpers are in ``harness.service``.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from harness import ZenohHub
from harness.service import Service, close_service_procs, start, start_service, wait_robots

FLEET_CARTS = 4  # simulated carts cart1..cart4 of the shared `fleet`


@pytest.fixture(scope="session", autouse=True)
def _service_processes() -> Iterator[None]:
    """Whatever the service tests started in the shared group is stopped at the end of the session."""
    yield
    close_service_procs()


@pytest.fixture(scope="session")
def hub() -> Iterator[str]:
    """A Zenoh router in the test process; yields its endpoint."""
    with ZenohHub() as zhub:
        yield zhub.endpoint


@pytest.fixture(scope="session")
def zsession(hub: str):
    """A client session of the test process (subscribe to cmd/telemetry like any robot would)."""
    from session import zconf

    s = zconf.open_session(zconf.ZenohSetup(connect=[hub], mode="client"))
    yield s
    s.close()


@pytest.fixture(scope="session")
def fleet(hub: str, tmp_path_factory) -> Iterator[Service]:
    """Service + tracker + 4 simulated carts, shared by the tests that drive carts."""
    # a pose timeout with margin: the two cores are shared with other suites running at the same time
    procs = [
        start("tracker", ["tracker", "--connect", hub, "--pose-timeout", "1.0"]),
        start("sim", ["sim", "--robots", str(FLEET_CARTS), "--connect", hub]),
    ]
    svc = None
    try:
        svc = start_service("service", hub, tmp_path_factory.mktemp("fleet") / "goals.sqlite3")
        svc.procs = procs
        wait_robots(svc, [f"cart{i}" for i in range(1, FLEET_CARTS + 1)])
        yield svc
    finally:
        for p in ([svc.proc] if svc else []) + procs:
            p.stop()
