"""Carts park in a row at 0.6 m centre to centre: the service's traffic admission in process (the real app
and runtime, OMPL/Ruckig in this process, a :class:`~service.robots.transport.LocalTransport`).

- three goals posted at once to (2.5, 1.6), (2.5, 1.0), (2.5, 0.4) (0.25 m footprints, 0.1 m between them):
  each accepted and scheduled (none 409), their references keep the footprints apart; once they succeed
  each cart reserves its footprint plus the at-rest margin (tolerance + the tracker's stand-still bound)
  about its goal, and no two reservations meet; a fourth goal 0.5 m from the row is still 409 (the parked
  cart it meets not allowed to yield);
- a parked cart reported drifted (``DRIFT``), or whose pose (stamped after it parked) leaves its at-rest
  margin, reserves what it really occupies: its footprint plus the moving margin where it is.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from control.loop import rest_margin
from planner.reference.codec import from_json as decode_reference
from service.api.app import create_app
from service.api.dependencies import get_runtime
from service.planning import InlinePlanner
from service.robots.transport import LocalTransport
from service.runtime import Runtime
from service.settings import Settings
from traffic.reservations import DEFAULT_FOOTPRINT_RADIUS, TRACKING_MARGIN
from wire.payloads import DEFAULT_TOLERANCE, Pose, Reference

pytestmark = pytest.mark.unit

TOKEN = "test-token-parking"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
CARTS = {f"cart{i + 1}": (0.0, float(i), 0.0) for i in range(4)}  # refcart up's layout
ROW = {"cart3": (2.5, 1.6, 0.0), "cart2": (2.5, 1.0, 0.0), "cart1": (2.5, 0.4, 0.0)}  # 0.6 m apart
RADIUS = DEFAULT_FOOTPRINT_RADIUS  # [m]
REST = RADIUS + rest_margin(DEFAULT_TOLERANCE[0])  # [m] a parked cart's reserved radius
MOVING = RADIUS + TRACKING_MARGIN  # [m]


@contextmanager
def in_process(tmp: Path) -> Iterator[tuple[TestClient, Runtime, LocalTransport]]:
    settings = Settings(token=TOKEN, open_reads=False, db_path=tmp / "goals.sqlite3", map_store=tmp / "map",
                        pose_stale_after=3600.0, plan_time_budget=1.0)
    transport = LocalTransport()
    runtime = Runtime(settings, planner=InlinePlanner(), transport=transport)
    for robot, (x, y, th) in CARTS.items():
        transport.announce(robot, Pose(t=time.time(), x=x, y=y, theta=th))
    transport.announce_tracker("trk")  # one tracker speaks for every cart
    for robot in CARTS:
        transport.claim(robot, "trk")
    app = create_app(settings)
    app.dependency_overrides[get_runtime] = lambda: runtime
    with TestClient(app) as client:
        yield client, runtime, transport


def _post(client, robot: str, pose) -> dict:
    r = client.post(f"/v1/robots/{robot}/goals", json={"pose": list(pose)}, headers=AUTH)
    assert r.status_code == 202, r.text
    return r.json()


def _arrive(runtime: Runtime, transport: LocalTransport, robot: str, gid: str, pose) -> None:
    """The cart stands at ``pose`` and its tracker says the goal succeeded."""
    transport.announce(robot, Pose(t=time.time(), x=pose[0], y=pose[1], theta=pose[2]))
    status = {"t": time.time(), "robot": robot, "tracker": "trk", "goal_id": gid, "state": "succeeded",
              "reason": None, "detail": None}
    runtime.events.on_event("status", robot, status)


def _min_clearance(refs: list[Reference]) -> float:
    """Least footprint clearance [m] of the reference carts, sampled every 10 ms in absolute time."""
    objs = [(m.t0, decode_reference(m.trajectory)) for m in refs]
    t = np.arange(min(t0 for t0, _ in objs), max(t0 + r.duration for t0, r in objs) + 0.5, 0.01)
    xy = [np.column_stack([(s := r.sample(np.clip(t - t0, 0.0, r.duration))).x, s.y]) for t0, r in objs]
    return min(float(np.hypot(*(a - b).T).min()) - 2 * RADIUS for i, a in enumerate(xy) for b in xy[i + 1:])


def _parked_row(client, runtime, transport) -> dict[str, str]:
    ids = {}
    for robot, goal in ROW.items():  # posted at once: none has arrived when the next is posted
        g = _post(client, robot, goal)
        assert g["state"] == "accepted", g
        ids[robot] = g["id"]
    refs = {m.goal_id: m for _, m in transport.sent if isinstance(m, Reference)}
    assert set(refs) == set(ids.values())
    clearance = _min_clearance(list(refs.values()))
    print(f"parking row at 0.6 m: least footprint clearance of the references {clearance:.3f} m")
    assert clearance > 0.0
    for robot, goal in ROW.items():
        _arrive(runtime, transport, robot, ids[robot], goal)
    return ids


def test_three_carts_park_in_a_row_at_0_6_m(tmp_path):
    with in_process(tmp_path) as (client, runtime, transport):
        ids = _parked_row(client, runtime, transport)
        for gid in ids.values():
            assert client.get(f"/v1/goals/{gid}", headers=AUTH).json()["state"] == "succeeded"
        _arrive(runtime, transport, "cart2", ids["cart2"], ROW["cart2"])  # its end again (reconciliation)
        sched = runtime.traffic.schedule
        for robot, goal in ROW.items():
            res = sched.get(robot)
            assert res.kind == "idle" and res.tracks[0].head_radius == pytest.approx(REST)
            assert np.allclose(res.tracks[0].head[0], goal[:2])
        assert sched.check(time.time()) == []  # no two parked carts' reservations meet
        doc = client.get("/v1/traffic", headers=AUTH).json()
        radii = {r["robot"]: r["regions"][0]["radius"] for r in doc["reservations"]}
        assert radii["cart4"] == pytest.approx(MOVING)  # an undriven cart keeps the moving margin
        assert all(radii[r] == pytest.approx(REST) for r in ROW)
        # positive control: a goal 0.5 m from the row's end is refused, its footprint meets a parked one's
        # (cart3 may not yield: else it would be sent aside, idle carts make way)
        no_yield = client.put("/v1/robots/cart3/yielding", json={"allowed": False}, headers=AUTH)
        assert no_yield.status_code == 200, no_yield.text
        r = client.post("/v1/robots/cart4/goals", json={"pose": [2.5, 2.1, 0.0]}, headers=AUTH)
        assert r.status_code == 409 and r.json()["code"] == "GOAL_OCCUPIED" and "cart3" in r.json()["detail"]
        assert _post(client, "cart4", (2.5, 2.2, 0.0))["state"] == "accepted"  # 0.6 m: it fits


def test_a_drifted_parked_cart_reserves_what_it_really_occupies(tmp_path):
    with in_process(tmp_path) as (client, runtime, transport):
        _parked_row(client, runtime, transport)
        sched = runtime.traffic.schedule
        # cart2 moved less than its margin: its reservation stays where it parked
        x, y, th = ROW["cart2"]
        runtime.events.on_event("pose", "cart2", {"t": time.time(), "x": x + 0.005, "y": y, "theta": th})
        assert sched.get("cart2").tracks[0].head_radius == pytest.approx(REST)
        # a pose stamped before it parked (late on the wire) is not a drift, wherever it lies
        early = sched.get("cart2").t_start - 0.5
        runtime.events.on_event("pose", "cart2", {"t": early, "x": x - 0.05, "y": y, "theta": th})
        assert sched.get("cart2").tracks[0].head_radius == pytest.approx(REST)
        # its tracker reports it drifted: it reserves its footprint plus the moving margin where it is
        pose = (x + 0.04, y + 0.03, th)
        tel = {"t": time.time(), "robot": "cart2", "tracker": "trk", "goal_id": None, "state": "idle",
               "pose": pose, "reference": None, "error": None, "cmd": (0.0, 0.0), "progress": None,
               "held": {"reason": "DRIFT", "since": time.time(), "duration": 0.0, "total": 0.0}}
        runtime.events.on_event("telemetry", "cart2", tel)
        res = sched.get("cart2")
        assert res.tracks[0].head_radius == pytest.approx(MOVING)
        assert np.allclose(res.tracks[0].head[0], pose[:2])
        assert {frozenset(p[:2]) for p in sched.check(time.time())} >= {frozenset(("cart2", "cart3"))}
        # cart1's pose leaves its margin (no report of its tracker yet): grown the same way
        x1, y1, _ = ROW["cart1"]
        assert sched.get("cart1").tracks[0].head_radius == pytest.approx(REST)
        runtime.events.on_event("pose", "cart1", {"t": time.time(), "x": x1, "y": y1 - 0.05, "theta": 0.0})
        res = sched.get("cart1")
        assert res.tracks[0].head_radius == pytest.approx(MOVING)
        assert math.hypot(*(res.tracks[0].head[0] - (x1, y1 - 0.05))) < 1e-9
