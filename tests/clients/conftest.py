"""The whole system for the client tests, started the way a user starts it: ``refcart up``.

One ``refcart up`` per test module (service, tracker and four simulated carts over Zenoh on loopback, HTTP
and Zenoh on free ports, the goal log in a temporary directory) for the SDK, CLI and browser tests; each
module drives its own carts.  pytest stops it once the module's last test has run (the fixture's module
scope), so that it does not load the shared cores during the rest of the suite.  Its log is
``tests/artifacts/clients/up-<module>.log`` (named after the module: two modules' systems run at once on
two workers), and the children's logs are copied there at teardown as ``<module>-<child>.log``.
"""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from clients.sdk import Refcart
from harness import ARTIFACTS as ALL_ARTIFACTS
from harness import Procs, free_endpoint, free_port

ARTIFACTS = ALL_ARTIFACTS / "clients"
TOKEN = "clients-test-token-7f3a"
CARTS = 4  # cart i starts at x = 0, y = i - 1, theta = 0
UP_TIMEOUT = 120.0  # [s] `refcart up` until it prints its URL (two shared cores, OMPL workers to load)
STOP_TIMEOUT = 20.0  # [s] SIGTERM to exit (up gives its children 8 s)

# The planning map of the session: walls and posts that leave the carts' start poses free.
TEST_MAP = {
    "bounds": [-1.5, -1.5, 7.5, 4.5],
    "obstacles": [
        {"polygon": [[2.0, -1.5], [2.4, -1.5], [2.4, 1.6], [2.0, 1.6]]},
        {"polygon": [[4.4, 1.2], [4.8, 1.2], [4.8, 4.5], [4.4, 4.5]]},
        {"circle": [3.4, 3.1, 0.35]},
        {"circle": [6.0, 0.0, 0.4]},
    ],
    "footprint": {"front": 0.3, "rear": 0.15, "width": 0.4, "margin": 0.05},
}


HERE = Path(__file__).resolve().parent


@dataclass
class System:
    url: str
    token: str
    zenoh: str  # endpoint hosted by `refcart up`
    workdir: Path
    carts: int = CARTS
    map: dict | None = None  # the planning map loaded for the session

    def api(self, **kw) -> Refcart:
        return Refcart(self.url, self.token, **kw)


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory, request: pytest.FixtureRequest) -> Iterator[System]:
    """``refcart up --carts 4`` on free ports, with :data:`TEST_MAP` loaded: one per module, so that each
    module's carts start where ``refcart up`` puts them (the traffic schedule makes positions matter)."""
    module = request.module.__name__.rsplit(".", 1)[-1]  # its own log: another module's may run meanwhile
    workdir = tmp_path_factory.mktemp("up")
    port, endpoint = free_port(), free_endpoint()
    procs = Procs(ARTIFACTS)
    up = procs.refcart(
        f"up-{module}", "up", "--carts", str(CARTS), "--port", str(port), "--zenoh-listen", endpoint,
        "--quiet-children",
        # plain Zenoh: these tests read telemetry with no credentials (the secure default is
        # tests/refcart/test_up_secure.py, which also reads it with the SDK and `watch --zenoh`)
        "--insecure",
        # the end-to-end tests share 2 cores with a browser: POSE_STALE itself is tested at the
        # tracker's 0.2 s default in tests/tracker/test_tracker_with_sims.py
        "--pose-timeout", "1.0",
        cwd=workdir, env={"REFCART_TOKEN": TOKEN, "REFCART_URL": None})
    children = workdir / "var" / f"up-{port}"

    def stop() -> None:
        if procs.procs:
            procs.close(STOP_TIMEOUT)
            for p in children.glob("*.log"):
                shutil.copy(p, ARTIFACTS / f"{module}-{p.name}")

    try:
        try:
            up.wait_ready("refcart is up", UP_TIMEOUT)
        except AssertionError as exc:
            logs = "\n".join(f"--- {p.name}\n{_tail(p)}" for p in sorted(children.glob("*.log")))
            pytest.fail(f"refcart up did not come up: {exc}\n{logs}")
        system = System(f"http://127.0.0.1:{port}", TOKEN, endpoint, workdir, map=TEST_MAP)
        with system.api() as api:
            api.put_map(TEST_MAP)
        yield system
    finally:
        stop()  # pytest tears a module's fixture down once its last test has run (or before another
        # module's test runs in between, and sets it up again for the module's next test)


def _tail(path: Path, n: int = 30) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""

