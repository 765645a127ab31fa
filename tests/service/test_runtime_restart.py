"""The goal log survives a restart; goals active at the stop come back aborted / SERVICE_RESTART."""

from __future__ import annotations

import time
from pathlib import Path

import httpx
import pytest

from harness.service import start, start_service, wait_robots

pytestmark = pytest.mark.process

PREFIX = "restart"


def test_goal_log_after_restart(hub: str, tmp_path: Path):
    db = tmp_path / "goals.sqlite3"
    sim = start(
        "sim-restart",
        [
            "sim",
            "--robot",
            "r1",
            "--robot",
            "r2",
            "--pose",
            "0,0,0",
            "--pose",
            "0,1,0",
            "--connect",
            hub,
            "--prefix",
            PREFIX,
        ],
    )
    svc = None
    try:
        svc = start_service("service-restart-1", hub, db, extra=["--prefix", PREFIX],
                            env={"REFCART_REFERENCE_CONFIRM_TIMEOUT": "600"})  # no tracker: it stays accepted
        wait_robots(svc, ["r1", "r2"])
        with svc.client() as c:
            done = c.post("/v1/robots/r1/goals", json={"pose": [1.0, 0.0, 0.0]}).json()
            assert c.delete(f"/v1/goals/{done['id']}").json()["state"] == "canceled"
            active = c.post("/v1/robots/r2/goals", json={"pose": [1.0, 1.0, 0.5], "mode": "park"}).json()
            assert active["state"] == "accepted"  # no tracker on this prefix: it stays active
            before = {g["id"]: g for g in c.get("/v1/goals").json()["items"]}
        assert svc.proc.stop() == 0  # graceful SIGTERM
        svc = start_service("service-restart-2", hub, db, extra=["--prefix", PREFIX])
        with svc.client() as c:
            after = {g["id"]: g for g in c.get("/v1/goals").json()["items"]}
            assert set(after) == set(before)
            assert after[done["id"]]["state"] == "canceled" and after[done["id"]]["reason"] == "CANCELED"
            g = after[active["id"]]
            assert (
                g["state"] == "aborted" and g["reason"] == "SERVICE_RESTART" and g["finished_at"] is not None
            )
            # never silently resumed: the record is terminal and the robot has no current goal
            assert c.delete(f"/v1/goals/{active['id']}").json()["code"] == "GOAL_NOT_ACTIVE"
            wait_robots(svc, ["r2"])
            assert c.get("/v1/robots/r2").json()["current_goal"] is None
            # everything else of the record is kept as accepted
            for k in ("robot", "mode", "pose", "tolerance", "created_at", "trajectory"):
                assert g[k] == before[active["id"]][k], k
            assert c.get(f"/v1/goals/{done['id']}/trajectory").json()["goal_id"] == done["id"]
            assert 'refcart_goals{state="aborted"} 1.0' in httpx.get(svc.base + "/metrics").text
            # a robot whose liveliness token goes away is listed offline and refuses goals
            sim.stop()
            deadline = time.monotonic() + 15
            while time.monotonic() < deadline and c.get("/v1/robots/r1").json()["online"]:
                time.sleep(0.2)
            assert c.get("/v1/robots/r1").json()["online"] is False
            r = c.post("/v1/robots/r1/goals", json={"pose": [0.0, 0.0, 0.0]})
            assert r.status_code == 409 and r.json()["code"] == "ROBOT_OFFLINE", r.text
    finally:
        if svc:
            svc.proc.stop()
        sim.stop()
