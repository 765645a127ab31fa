"""`refcart up` restarts a crashed child (with a backoff and a limit) instead of stopping everything."""

from __future__ import annotations

import os
import re
import signal
import time
from pathlib import Path

import httpx
import pytest
from test_up import ARTIFACTS, UP_TIMEOUT, Up

from harness import alive, children_of, wait_until
from refcart import up

pytestmark = pytest.mark.system


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _child(up_pid: int, role: str) -> int | None:
    for pid in children_of(up_pid):
        if alive(pid) and f"refcart.main {role}" in _cmdline(pid):
            return pid
    return None


def _wait(pred, timeout: float, what: str, show=lambda: ""):
    return wait_until(pred, timeout, 0.1, lambda: f"{what} {show()}")


def test_crashed_tracker_and_sim_are_restarted_and_goals_still_succeed(tmp_path: Path):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    u = Up("up-restart", 1, tmp_path)
    try:
        assert u.ready.wait(UP_TIMEOUT), u.text()
        url = re.search(r"refcart is up: (http://127\.0\.0\.1:\d+)/", u.text()).group(1)
        auth = {"Authorization": "Bearer " + re.search(r"token:\s+(\S+)", u.text()).group(1)}
        for role in ("tracker", "sim"):
            old = _wait(lambda r=role: _child(u.p.pid, r), 10, f"the {role}")
            os.kill(old, signal.SIGKILL)
            new = _wait(lambda r=role, o=old: (p := _child(u.p.pid, r)) and p != o and p, 30,
                        f"a new {role}")
            assert new != old and u.p.poll() is None  # up kept running and started it again

        def online() -> bool:
            items = httpx.get(f"{url}/v1/robots", headers=auth, timeout=5).json()["items"]
            return any(r["id"] == "cart1" and r["online"] for r in items)

        _wait(online, 30, "cart1 back online")
        r = httpx.post(f"{url}/v1/robots/cart1/goals", headers=auth, timeout=60,
                       json={"pose": [0.6, 0.3, 0.5], "mode": "park", "tolerance": [0.05, 0.1]})
        assert r.status_code == 202, r.text
        gid = r.json()["id"]
        def goal() -> dict:
            return httpx.get(f"{url}/v1/goals/{gid}", headers=auth, timeout=5).json()

        active = ("accepted", "executing", "parking", "waiting")
        done = _wait(lambda: (g := goal())["state"] not in active and g, 120, "the goal", goal)
        assert done["state"] == "succeeded", done
        assert "tracker exited with -9; restarting" in Path(u.log.name).read_text()
    finally:
        assert u.stop(signal.SIGTERM) == 0


def test_a_crash_loop_is_given_up_on(tmp_path: Path):
    kids = up.Children(tmp_path)
    kids.start("broken", ["no-such-command"], {"PYTHONPATH": str(Path(up.__file__).parents[1]),
                                                "PATH": "/usr/bin:/bin"})
    now = 0.0
    given_up = []
    starts = 1
    deadline = time.monotonic() + 60
    while not given_up:
        assert time.monotonic() < deadline, "never gave up"
        kids.procs[-1][1].wait(10)  # exits at once (exit code 2: unknown command)
        before = kids.restarts
        given_up = kids.supervise(now)
        now += up.RESTART_BACKOFF_MAX + 0.1  # the backoff has passed at the next call
        if not given_up:
            kids.supervise(now)
            starts += kids.restarts - before
    assert starts == up.RESTART_LIMIT + 1  # the first start and RESTART_LIMIT restarts
    assert "broken exited with 2" in given_up[0]
    kids.stop()
