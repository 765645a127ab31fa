"""REST contract against a real uvicorn service, real Zenoh and simulated carts (no tracker: goals stay
``accepted``): strict validation, auth, error mapping, goals listing, map upload, health and metrics."""

from __future__ import annotations

import base64
import json
import math
import time
from pathlib import Path

import httpx
import pytest
from conftest import ROOT, Service, start, start_service, wait_robots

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
            "service-bare", hub, tmp_path_factory.mktemp("bare") / "goals.sqlite3", extra=["--prefix", PREFIX]
        )
        wait_robots(svc, ["b1", "b2"])
        yield svc
    finally:
        if svc:
            svc.proc.stop()
        sim.stop()


def total(c: httpx.Client) -> int:
    return c.get("/v1/goals").json()["total"]


def _lq(**gains) -> dict:
    return {"pose": [1.0, 2.0, 0.0], "law": {"name": "lq", "gains": gains}}


BAD_GOALS = [
    # (body, field named in the 422)
    ({"pose": [1.0, 2.0, 3.2]}, "pose.2"),  # theta > pi
    ({"pose": [1.0, 2.0, -3.2]}, "pose.2"),  # theta < -pi
    ({"pose": [1.0, 2.0]}, "pose"),  # too short
    ({"pose": [1.0, 2.0, 0.0, 1.0]}, "pose"),  # too long
    ({"pose": ["1", 2.0, 0.0]}, "pose.0"),  # string for a number
    ({"pose": [True, 2.0, 0.0]}, "pose.0"),  # boolean for a number
    ({"pose": [1e9, 2.0, 0.0]}, "pose.0"),  # absurd magnitude
    ({"pose": [1.0, 2.0, 0.0], "speed": 3}, "speed"),  # extra field
    ({"mode": "path"}, "pose"),  # missing pose
    ({"pose": [1.0, 2.0, 0.0], "mode": "fly"}, "mode"),
    ({"pose": [1.0, 2.0, 0.0], "tolerance": [0.0, 0.1]}, "tolerance.0"),
    ({"pose": [1.0, 2.0, 0.0], "tolerance": [0.1, 4.0]}, "tolerance.1"),
    ({"pose": [1.0, 2.0, 0.0], "limits": {"v_max": -1.0}}, "limits.v_max"),
    ({"pose": [1.0, 2.0, 0.0], "limits": {"v_max": 1e6}}, "limits.v_max"),
    ({"pose": [1.0, 2.0, 0.0], "limits": {"warp": 9}}, "limits.warp"),
    ({"pose": [1.0, 2.0, 0.0], "law": {"name": "eq99"}}, "law.name"),
    ({"pose": [1.0, 2.0, 0.0], "law": {"name": "eq28", "gains": {"g1": -1.0}}}, "law"),  # condition fails
    ({"pose": [1.0, 2.0, 0.0], "law": {"name": "eq28", "gains": {"zz": 1.0}}}, "law"),  # unknown gain
    ({"pose": [1.0, 2.0, 0.0], "law": {"name": "eq14"}}, "law.name"),  # point law for a path goal
    ({"pose": [1.0, 2.0, 0.0], "mode": "point", "law": {"name": "eq28"}}, "law.name"),
    (_lq(Q=[[1.0, 0.0], [0.0, 1.0]]), "law.gains.Q"),  # lq's Q is 3x3 (or its diagonal)
    (_lq(Q=1.0), "law.gains.Q"),
    (_lq(Q=[[1, 0, 0], [0, 1], [0, 0, 1]]), "law.gains.Q"),  # ragged rows
    (_lq(R=[[1.0, "0"], [0.0, 1.0]]), "law.gains.R"),
    (_lq(R=[[1e9, 0.0], [0.0, 1.0]]), "law.gains.R"),  # absurd magnitude
    (_lq(Q=[[1, 2, 0], [0, 1, 0], [0, 0, 1]]), "law"),  # not symmetric: the law's condition
    ({"pose": [1.0, 2.0, 0.0], "law": {"name": "eq28", "gains": {"g1": [[1.0]]}}}, "law.gains.g1"),
    (_lq(Q=[1.0, 1.0, 1.0]), "law.gains"),  # no design point: undefined where the reference stops
    ({"pose": [1.0, 2.0, 0.0], "mode": "park", "law": {"name": "eq25", "gains": {}}}, "law.gains"),
]
RAW_BAD = [
    ('{"pose": [1.0, 2.0, NaN]}', "pose.2"),
    ('{"pose": [Infinity, 2.0, 0.0]}', "pose.0"),
    ('{"pose": [1.0, -Infinity, 0.0]}', "pose.1"),
    ('{"pose": [1.0, 2.0, 1e400]}', "pose.2"),
    ('{"pose": [1.0, 2.0, 0.0], "tolerance": [NaN, 0.1]}', "tolerance.0"),
    ('{"pose": [1.0, 2.0, 0.0], "limits": {"a_max": Infinity}}', "limits.a_max"),
    ('{"pose": [1.0, 2.0, 0.0], "law": {"name": "eq28", "gains": {"g1": NaN}}}', "law.gains.g1"),
    ('{"pose": [1.0, 2.0, 0.0], "law": {"name": "lq", "gains": {"Q": [[1, 0, NaN], [0, 1, 0], [0, 0, 1]]}}}',
     "law.gains.Q"),
    ('{"pose": [1.0, 2.0, 0.0], "law": {"name": "lq", "gains": {"R": [Infinity, 1]}}}', "law.gains.R"),
    ('{"pose": [1.0, 2.0, 0.0]', "body"),  # malformed JSON
]


def _assert_422_nothing_recorded(c: httpx.Client, send, field: str) -> None:
    before = total(c)
    r = send()
    assert r.status_code == 422, r.text
    d = r.json()
    assert d["code"] in ("VALIDATION_ERROR", "LAW_INVALID"), d
    fields = [e["field"] for e in d["errors"]]
    assert any(f == field or f.startswith(field + ".") for f in fields), (field, d)
    assert field in d["detail"] or d["code"] == "LAW_INVALID"
    assert total(c) == before
    assert c.get("/v1/robots/b2").json()["current_goal"] is None


@pytest.mark.parametrize("body,field", BAD_GOALS, ids=[f for _, f in BAD_GOALS])
def test_bad_goal_is_422_naming_the_field_and_records_nothing(bare: Service, body, field: str):
    with bare.client() as c:
        _assert_422_nothing_recorded(c, lambda: c.post("/v1/robots/b2/goals", json=body), field)


@pytest.mark.parametrize("text,field", RAW_BAD, ids=[f for _, f in RAW_BAD])
def test_non_finite_or_malformed_json_is_422(bare: Service, text: str, field: str):
    with bare.client() as c:
        _assert_422_nothing_recorded(
            c,
            lambda: c.post("/v1/robots/b2/goals", content=text, headers={"Content-Type": "application/json"}),
            field,
        )


def test_lq_goal_with_matrix_gains_is_accepted_and_recorded(bare: Service):
    gains = {"Q": [[4.0, 0.0, 0.0], [0.0, 4.0, 0.0], [0.0, 0.0, 1.0]], "R": [1.0, 0.5],
             "v_r": 0.3, "omega_r": 0.0}
    with bare.client() as c:
        r = c.post("/v1/robots/b2/goals", json={"pose": [1.5, 1.0, 0.0], "mode": "park",
                                                 "law": {"name": "lq", "gains": gains}})
        assert r.status_code == 202, r.text
        g = c.get(f"/v1/goals/{r.json()['id']}").json()
        assert g["law"] == {"name": "lq", "gains": gains}
        assert c.delete(f"/v1/goals/{g['id']}").json()["state"] == "canceled"


def test_auth_required_on_mutations_and_reads(bare: Service):
    url = "/v1/robots/b1/goals"
    with httpx.Client(base_url=bare.base) as c:
        n = c.get("/v1/goals", headers=bare.auth).json()["total"]
        for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": "Basic abc"}):
            r = c.post(url, json={"pose": [1.0, 1.0, 0.0]}, headers=headers)
            assert r.status_code == 401, r.text
            assert r.json()["code"] == "UNAUTHORIZED"
            assert r.headers["www-authenticate"] == "Bearer"
            assert (
                c.put(
                    "/v1/map", json={"format": "json", "map": {"bounds": [0, 0, 1, 1]}}, headers=headers
                ).status_code
                == 401
            )
            assert c.delete("/v1/goals/" + "0" * 32, headers=headers).status_code == 401
        # reads are closed too unless REFCART_OPEN_READS; ?token= works for header-less clients
        assert c.get("/v1/goals").status_code == 401
        assert c.get("/v1/robots").status_code == 401
        assert c.get("/v1/goals", params={"token": bare.token}).status_code == 200
        # health and metrics stay open
        assert c.get("/healthz").status_code == 200
        assert c.get("/metrics").status_code == 200
        assert c.get("/v1/goals", headers=bare.auth).json()["total"] == n


def test_open_reads_setting(hub: str, tmp_path: Path):
    svc = start_service(
        "service-open",
        hub,
        tmp_path / "g.sqlite3",
        env={"REFCART_OPEN_READS": "true"},
        extra=["--prefix", "openreads"],
    )
    try:
        assert httpx.get(svc.base + "/v1/goals").status_code == 200
        assert httpx.get(svc.base + "/v1/robots").status_code == 200
        assert httpx.post(svc.base + "/v1/robots/x/goals", json={"pose": [0, 0, 0]}).status_code == 401
    finally:
        svc.proc.stop()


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
        assert c.get("/v1/goals", params={"state": "bogus"}).status_code == 422
        # cancel, then cancel again
        r = c.delete(f"/v1/goals/{g2['id']}")
        assert r.status_code == 200 and r.json()["state"] == "canceled"
        r = c.delete(f"/v1/goals/{g2['id']}")
        assert r.status_code == 409 and r.json()["code"] == "GOAL_NOT_ACTIVE"
        assert c.get("/v1/robots/b1").json()["current_goal"] is None
        # unknown things
        assert c.get("/v1/goals/" + "f" * 32).json()["code"] == "GOAL_NOT_FOUND"
        assert c.get("/v1/goals/not-an-id").status_code == 422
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


def test_map_put_get_json_and_ros(bare: Service):
    with bare.client() as c:
        before = c.get("/v1/map").json()
        doc = {"bounds": [-5.0, -5.0, 5.0, 5.0], "obstacles": [{"circle": [2.0, 2.0, 0.5]}]}
        r = c.put("/v1/map", json={"format": "json", "map": doc})
        assert r.status_code == 200, r.text
        m = r.json()
        assert m["format"] == "json" and m["version"] == before["version"] + 1
        assert m["map"] == doc and m["summary"]["circles"] == 1
        assert c.get("/v1/map").json()["version"] == m["version"]
        # a ROS map_server map: YAML + base64 image
        yaml_text = (ROOT / "examples" / "maps" / "room.yaml").read_text()
        img = base64.b64encode((ROOT / "examples" / "maps" / "room.pgm").read_bytes()).decode()
        r = c.put("/v1/map", json={"format": "ros", "yaml": yaml_text, "image": img})
        assert r.status_code == 200, r.text
        m2 = r.json()
        assert m2["format"] == "ros" and m2["version"] == m["version"] + 1 and m2["image"] == img
        assert m2["summary"]["resolution"] == pytest.approx(0.05)
        # invalid maps: 422 naming the field, map unchanged
        for body, field in [
            ({"format": "json", "map": {"bounds": [0, 0, -1, 1]}}, "map.bounds"),
            ({"format": "json", "map": {"bounds": [0, 0, 1, 1], "walls": []}}, "map.walls"),
            ({"format": "ros", "yaml": yaml_text, "image": "@@not base64@@"}, "image"),
            ({"format": "ros", "yaml": "image: x.pgm\norigin: [0, 0, 0]\n", "image": img}, "map.resolution"),
            ({"format": "ros", "yaml": yaml_text, "image": base64.b64encode(b"GIF89a").decode()}, "image"),
            ({"format": "svg", "map": {}}, "format"),
            ({"format": "json"}, "json.map"),
        ]:
            r = c.put("/v1/map", json=body)
            assert r.status_code == 422, (body, r.text)
            assert any(e["field"].startswith(field) or field in e["field"] for e in r.json()["errors"]), (
                r.json()
            )
        assert c.get("/v1/map").json()["version"] == m2["version"]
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
