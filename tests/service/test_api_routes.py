"""REST contract end to end: a real uvicorn service, real Zenoh, the planning pool and simulated carts
(no tracker: goals stay ``accepted``): a goal planned, listed, preempted and canceled, planner errors
through the worker pool, a robot without a pose, auth, health and metrics.  Request validation runs in
process (test_api_validation.py)."""

from __future__ import annotations

import json
import math
import time

import httpx
import pytest

from harness import ROOT
from harness.service import Service, start, start_service, wait_robots

pytestmark = pytest.mark.process

PREFIX = "bare"


@pytest.fixture(scope="module")
def bare(hub: str, tmp_path_factory) -> Service:
    sim = start(
        "sim-bare",
        ["sim", "--robot", "b1", "--robot", "b2", "--pose", "1,1,0", "--connect", hub, "--prefix", PREFIX],
    )
    svc = None
    try:
        svc = start_service(
            "service-bare", hub, tmp_path_factory.mktemp("bare") / "goals.sqlite3",
            extra=["--prefix", PREFIX], env={"REFCART_REFERENCE_CONFIRM_TIMEOUT": "600"},  # no tracker
        )
        wait_robots(svc, ["b1", "b2"])
        yield svc
    finally:
        if svc:
            svc.proc.stop()
        sim.stop()


def total(c: httpx.Client) -> int:
    return c.get("/v1/goals").json()["total"]


def test_auth_over_http(bare: Service):
    """The token checks over a real server (the full matrix runs in process, test_api_validation.py)."""
    with httpx.Client(base_url=bare.base) as c:
        wrong = {"Authorization": "Bearer wrong"}
        r = c.post("/v1/robots/b1/goals", json={"pose": [1.0, 1.0, 0.0]}, headers=wrong)
        assert r.status_code == 401 and r.json()["code"] == "UNAUTHORIZED", r.text
        assert r.headers["www-authenticate"] == "Bearer"
        assert c.get("/v1/goals").status_code == 401
        assert c.get("/v1/goals", params={"token": bare.token}).status_code == 401  # never in a URL
        assert c.get("/v1/goals", headers=bare.auth).status_code == 200  # positive control
        ticket = c.post("/v1/telemetry/ticket", headers=bare.auth).json()["ticket"]
        assert c.get("/v1/goals", params={"ticket": ticket}).status_code == 401  # tickets open streams only
        r = c.get("/v1/robots/zz/telemetry", params={"ticket": ticket})  # past the access check
        assert r.status_code == 404 and r.json()["code"] == "ROBOT_UNKNOWN", r.text


def test_goal_accepted_listed_cancelled_and_errors_mapped(bare: Service):
    with bare.client() as c:
        r = c.post("/v1/robots/b1/goals", json={"pose": [2.0, 1.5, 0.5], "limits": {"v_max": 0.4}})
        assert r.status_code == 202, r.text
        g = r.json()
        assert g["state"] == "accepted" and g["robot"] == "b1" and g["mode"] == "path"
        assert g["trajectory"]["kind"] == "trajectory"
        assert g["trajectory"]["duration"] > 0 and g["trajectory"]["length"] > 0
        assert g["trajectory"]["start"] == pytest.approx([1.0, 1.0, 0.0], abs=1e-6)
        assert g["limits"] == {"v_max": 0.4}
        assert c.get(f"/v1/goals/{g['id']}").json()["id"] == g["id"]
        assert c.get("/v1/robots/b1").json()["current_goal"] == g["id"]
        # samples of the planned reference start at the cart and end at the goal
        tr = c.get(f"/v1/goals/{g['id']}/trajectory", params={"dt": 0.2}).json()
        assert len(tr["t"]) == len(tr["x"]) == len(tr["theta"]) >= 2
        assert (tr["x"][0], tr["y"][0]) == pytest.approx((1.0, 1.0), abs=1e-6)
        assert (tr["x"][-1], tr["y"][-1], tr["theta"][-1]) == pytest.approx((2.0, 1.5, 0.5), abs=1e-6)
        assert max(abs(v) for v in tr["v"]) <= 0.4 + 1e-6
        # a second goal preempts the first in the log
        g2 = c.post("/v1/robots/b1/goals", json={"pose": [1.0, 1.0, 0.0], "mode": "point"}).json()
        assert c.get(f"/v1/goals/{g['id']}").json()["state"] == "preempted"
        assert c.get(f"/v1/goals/{g['id']}").json()["reason"] == "PREEMPTED"
        assert c.get(f"/v1/goals/{g2['id']}/trajectory").json()["code"] == "NO_TRAJECTORY"
        # filters and pagination
        page = c.get("/v1/goals", params={"robot": "b1", "limit": 1}).json()
        assert page["limit"] == 1 and len(page["items"]) == 1 and page["total"] >= 2
        assert page["items"][0]["id"] == g2["id"]  # newest first
        page2 = c.get("/v1/goals", params={"robot": "b1", "limit": 1, "offset": 1}).json()
        assert page2["items"][0]["id"] != g2["id"]
        pre = c.get("/v1/goals", params={"state": "preempted"}).json()
        assert all(i["state"] == "preempted" for i in pre["items"]) and pre["total"] >= 1
        # cancel (no tracker confirms the stop: 202 cancel_pending), then again (still pending: sent again)
        r = c.delete(f"/v1/goals/{g2['id']}")
        assert r.status_code == 202 and r.json()["state"] == "canceled" and r.json()["cancel_pending"], r.text
        r = c.delete(f"/v1/goals/{g2['id']}")
        assert r.status_code == 202 and r.json()["cancel_pending"], r.text
        r = c.delete(f"/v1/goals/{g['id']}")  # preempted, and no stop of it pending
        assert r.status_code == 409 and r.json()["code"] == "GOAL_NOT_ACTIVE"
        assert c.get("/v1/robots/b1").json()["current_goal"] is None
        # unknown things
        assert c.get("/v1/goals/" + "f" * 32).json()["code"] == "GOAL_NOT_FOUND"
        # one refusal over the wire (the cases run in process, test_api_validation.py): nothing recorded
        before = total(c)
        r = c.post("/v1/robots/b1/goals", content='{"pose": [1.0, 2.0, NaN]}',
                   headers={"Content-Type": "application/json"})
        assert r.status_code == 422 and r.json()["errors"][0]["field"] == "pose.2", r.text
        assert total(c) == before
        r = c.post("/v1/robots/ghost/goals", json={"pose": [0.0, 0.0, 0.0]})
        assert r.status_code == 404 and r.json()["code"] == "ROBOT_UNKNOWN"
        assert c.get("/v1/robots/ghost").status_code == 404


def test_planning_errors_are_mapped_and_not_recorded(bare: Service):
    room = ROOT / "examples" / "maps" / "warehouse.json"
    with bare.client() as c:
        r = c.put("/v1/map", json={"format": "json", "map": json.loads(room.read_text())})
        assert r.status_code == 200, r.text
        try:
            before = total(c)
            # b1 sits at (1, 1): inside the warehouse bounds and free; a goal inside the wall at x=3.3
            r = c.post("/v1/robots/b1/goals", json={"pose": [3.3, 2.0, 0.0]})
            assert r.status_code == 422 and r.json()["code"] == "GOAL_IN_COLLISION", r.text
            r = c.post("/v1/robots/b1/goals", json={"pose": [50.0, 2.0, 0.0]})
            assert r.status_code == 422 and r.json()["code"] in ("OUT_OF_BOUNDS", "GOAL_IN_COLLISION"), r.text
            # b2 sits at (0, 0): on the boundary, its footprint leaves the map
            r = c.post("/v1/robots/b2/goals", json={"pose": [1.0, 1.0, 0.0]})
            assert r.status_code == 409 and r.json()["code"] in ("START_IN_COLLISION", "OUT_OF_BOUNDS"), (
                r.text
            )
            assert total(c) == before
            text = c.get("/metrics").text
            assert 'refcart_plan_seconds_count{outcome="GOAL_IN_COLLISION"}' in text
        finally:
            c.put("/v1/map", json={"format": "json", "map": {"bounds": [-100, -100, 100, 100]}})


def test_robot_without_fresh_pose_refuses_goals(bare: Service, hub: str):
    mute = start(
        "sim-bare-mute", ["sim", "--robot", "mute", "--drop", "1.0", "--connect", hub, "--prefix", PREFIX]
    )
    try:
        with bare.client() as c:
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline and c.get("/v1/robots/mute").status_code != 200:
                time.sleep(0.2)
            r = c.get("/v1/robots/mute").json()
            assert r["online"] is True and r["pose"] is None  # liveliness token, but every pose is dropped
            before = total(c)
            r = c.post("/v1/robots/mute/goals", json={"pose": [1.0, 0.0, 0.0]})
            assert r.status_code == 409 and r.json()["code"] == "POSE_STALE", r.text
            assert total(c) == before
    finally:
        mute.stop()


def test_robots_listing(bare: Service):
    with bare.client() as c:
        items = {r["id"]: r for r in c.get("/v1/robots").json()["items"]}
        assert {"b1", "b2"} <= set(items)
        b1 = items["b1"]
        assert b1["online"] is True
        assert (b1["pose"]["x"], b1["pose"]["y"]) == pytest.approx((1.0, 1.0), abs=1e-6)
        assert math.isfinite(b1["last_seen"])


def test_health_ready_metrics_openapi(bare: Service):
    with httpx.Client(base_url=bare.base) as c:
        assert c.get("/healthz").json() == {"status": "ok"}
        assert c.get("/readyz").json() == {"ready": True, "zenoh": True, "planner": True, "db": True}
        text = c.get("/metrics").text
        for name in (
            'refcart_goals{state="accepted"}',
            "refcart_plan_seconds_bucket",
            "refcart_robots",
            "refcart_goals_submitted_total",
            "refcart_zenoh_messages_total",
        ):
            assert name in text, name
        doc = c.get("/openapi.json").json()
        paths = doc["paths"]
        for p in (
            "/v1/robots/{robot}/goals",
            "/v1/goals",
            "/v1/goals/{goal_id}",
            "/v1/goals/{goal_id}/trajectory",
            "/v1/robots",
            "/v1/robots/{robot}",
            "/v1/map",
            "/v1/robots/{robot}/telemetry",
            "/healthz",
            "/readyz",
            "/metrics",
        ):
            assert p in paths, p
        assert doc["components"]["schemas"]["GoalIn"]["examples"]
