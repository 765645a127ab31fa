"""The whole system for the client tests, started the way a user starts it: ``refcart up``.

One ``refcart up`` (service, tracker and four simulated carts over Zenoh on loopback, HTTP and Zenoh on
free ports, the goal log in a temporary directory) shared by the SDK, CLI and browser tests; each test
module drives its own carts so that their goals do not preempt one another.  It is stopped as soon as the
last test of this folder has run, so that it does not load the shared cores during the rest of the suite.
The children's logs are copied to ``tests/artifacts/clients/`` at teardown.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from fleet_helpers import free_endpoint, free_port  # the suite's helpers (tests/ is on sys.path)

from clients.sdk import Refcart

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = ROOT / "tests" / "artifacts" / "clients"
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
_STOPPERS: list = []  # stop() of the running system, called after the last test of this folder


@pytest.hookimpl(trylast=True)
def pytest_runtest_teardown(item: pytest.Item, nextitem: pytest.Item | None) -> None:
    if _STOPPERS and (nextitem is None or HERE not in Path(nextitem.path).resolve().parents):
        _STOPPERS.pop()()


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


def _tail(path: Path, n: int = 30) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""


@pytest.fixture(scope="session")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    """``refcart up --carts 4`` on free ports, with :data:`TEST_MAP` loaded."""
    workdir = tmp_path_factory.mktemp("up")
    port, endpoint = free_port(), free_endpoint()
    log = workdir / "up.log"
    env = {**os.environ, "REFCART_TOKEN": TOKEN, "PYTHONUNBUFFERED": "1"}
    env.pop("REFCART_URL", None)
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "refcart.main", "up", "--carts", str(CARTS), "--port", str(port),
             "--zenoh-listen", endpoint, "--quiet-children",
             # the end-to-end tests share 2 cores with a browser: POSE_STALE itself is tested at the
             # tracker's 0.2 s default in tests/tracker/test_process_fleet.py
             "--pose-timeout", "1.0"],
            cwd=workdir, stdout=out, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    children = workdir / "var" / f"up-{port}"

    def stop() -> None:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(STOP_TIMEOUT)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
            ARTIFACTS.mkdir(parents=True, exist_ok=True)
            shutil.copy(log, ARTIFACTS / "up.log")
            for p in children.glob("*.log"):
                shutil.copy(p, ARTIFACTS / p.name)

    _STOPPERS.append(stop)
    try:
        deadline = time.monotonic() + UP_TIMEOUT
        while "refcart is up" not in log.read_text(errors="replace"):
            if proc.poll() is not None or time.monotonic() > deadline:
                logs = "\n".join(f"--- {p.name}\n{_tail(p)}" for p in sorted(children.glob("*.log")))
                pytest.fail(f"refcart up did not come up (exit {proc.poll()}):\n{_tail(log)}\n{logs}")
            time.sleep(0.25)
        system = System(f"http://127.0.0.1:{port}", TOKEN, endpoint, workdir, map=TEST_MAP)
        with system.api() as api:
            api.put_map(TEST_MAP)
        yield system
    finally:
        stop()
        if stop in _STOPPERS:
            _STOPPERS.remove(stop)
