"""Idle carts make way, in process: the real app and runtime (OMPL/Ruckig in this process, a
:class:`~service.robots.transport.LocalTransport` for the robots' side).

- a cart parked on another goal's pose gets a YIELD goal of its own (reason ``YIELD``, ``yield_for`` the
  goal it serves) to a pose clear of that goal's way; the blocked goal waits, then is admitted behind it
  (the two references, in absolute time, keep the footprints apart);
- a cart standing in a corridor, the only way to another goal, yields out of the corridor;
- yielding forbidden by the fleet (``yield_idle`` off) or by the robot (``PUT /v1/robots/{r}/yielding``)
  keeps today's 409 ``GOAL_OCCUPIED`` or ``waiting``; allowed again, the waiting goal's retry sends it aside;
  a cart with no pose aside keeps the 409 too, nothing recorded; a yield whose cart got a goal of its own
  meanwhile is refused, not preempting it;
- with ``yield_return`` on, the cart returns where it stood once the goal it made way for has ended;
- the way test (points against capsules, all at once) agrees with the exact capsule gap.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from harness import wait_until
from planner.reference.codec import from_json as decode_reference
from service.api.app import create_app
from service.api.dependencies import get_runtime
from service.planning import InlinePlanner
from service.robots.transport import LocalTransport
from service.runtime import Runtime
from service.settings import Settings
from wire.payloads import Pose, Reference

pytestmark = pytest.mark.unit

TOKEN = "test-token-yield"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
RADIUS = 0.25  # [m] footprint
DEADLINE = 15.0  # [s] a waiting goal is retried at once after a yield, and every 2 s
PARKED = (2.5, 0.0, 0.0)  # cart5 stands here: cart1's goal pose, or the middle of the corridor
CORRIDOR = {"x": (1.0, 4.0), "half_width": 0.55}  # [m] walls along y = +-0.55 from x = 1 to x = 4
CORRIDOR_GOAL = (5.0, 0.0, 0.0)  # cart1's goal, through the corridor


@dataclass
class App:
    client: TestClient
    runtime: Runtime
    transport: LocalTransport

    def post(self, robot: str, pose, **body):
        return self.client.post(f"/v1/robots/{robot}/goals", json={"pose": list(pose), **body}, headers=AUTH)

    def goal(self, gid: str) -> dict:
        return self.client.get(f"/v1/goals/{gid}", headers=AUTH).json()

    def goals_of(self, robot: str) -> list[dict]:
        return self.client.get("/v1/goals", headers=AUTH, params={"robot": robot}).json()["items"]

    def references(self) -> dict[str, Reference]:
        return {m.goal_id: m for _, m in self.transport.sent if isinstance(m, Reference)}

    def status(self, robot: str, gid: str, state: str) -> None:
        self.runtime.events.on_event("status", robot, {"t": time.time(), "robot": robot, "tracker": "trk",
                                                       "goal_id": gid, "state": state, "reason": None,
                                                       "detail": None})

    def pose(self, robot: str, pose) -> None:
        x, y, th = (float(v) for v in pose)
        self.transport.announce(robot, Pose(t=time.time(), x=x, y=y, theta=th))
        self.runtime.events.on_event("pose", robot, {"t": time.time(), "x": x, "y": y, "theta": th})


def _corridor_map(tmp: Path) -> Path:
    (x0, x1), w = CORRIDOR["x"], CORRIDOR["half_width"]
    doc = {"bounds": [-1.5, -2.5, 6.5, 2.5], "obstacles": [
        {"polygon": [[x0, w], [x1, w], [x1, 2.5], [x0, 2.5]]},
        {"polygon": [[x0, -2.5], [x1, -2.5], [x1, -w], [x0, -w]]},
    ]}
    path = tmp / "corridor.json"
    path.write_text(json.dumps(doc))
    return path


@contextmanager
def in_process(tmp: Path, carts: dict, corridor: bool = False, **overrides) -> Iterator[App]:
    settings = Settings(token=TOKEN, open_reads=False, db_path=tmp / "goals.sqlite3", map_store=tmp / "map",
                        pose_stale_after=3600.0, plan_time_budget=1.0,
                        map_path=_corridor_map(tmp) if corridor else None, **overrides)
    transport = LocalTransport()
    runtime = Runtime(settings, planner=InlinePlanner(), transport=transport)
    for robot, (x, y, th) in carts.items():
        transport.announce(robot, Pose(t=time.time(), x=x, y=y, theta=th))
    transport.announce_tracker("trk")
    for robot in carts:
        transport.claim(robot, "trk")
    app = create_app(settings)
    app.dependency_overrides[get_runtime] = lambda: runtime
    with TestClient(app) as client:
        yield App(client, runtime, transport)


def _wait_for(pred, what: str):
    return wait_until(pred, DEADLINE, 0.05, what)


def _samples(ref_msg: Reference, t: np.ndarray) -> np.ndarray:
    """(x, y) of a sent reference at absolute times ``t`` [s], shape (len(t), 2) (held at its ends)."""
    r = decode_reference(ref_msg.trajectory)
    s = r.sample(np.clip(t - ref_msg.t0, 0.0, r.duration))
    return np.column_stack([np.asarray(s.x, float), np.asarray(s.y, float)])


def _clearance(a: Reference, b: Reference) -> float:
    """Least footprint clearance [m] of two sent references, every 10 ms in absolute time (each held at its
    start before it and at its end after it)."""
    ra, rb = decode_reference(a.trajectory), decode_reference(b.trajectory)
    t = np.arange(min(a.t0, b.t0), max(a.t0 + ra.duration, b.t0 + rb.duration) + 0.5, 0.01)
    return float(np.hypot(*(_samples(a, t) - _samples(b, t)).T).min()) - 2 * RADIUS


def _yield_goal(app: App, robot: str) -> dict | None:
    return next((g for g in app.goals_of(robot) if g["reason"] == "YIELD"), None)


def _made_way(app: App, served: str, robot: str = "cart5") -> tuple[dict, Reference, Reference]:
    """``robot``'s YIELD goal for ``served`` and, once the served goal is admitted behind it, both
    references as sent."""
    y = _wait_for(lambda: _yield_goal(app, robot), f"{robot}'s YIELD goal")
    assert y["yield_for"] == served and served in y["detail"] and y["state"] == "accepted", y
    sent = _wait_for(lambda: app.references().get(served), "the served goal admitted behind the yield")
    g = app.goal(served)
    assert g["state"] == "accepted" and g["trajectory"]["waited"] > 0.0, g
    return y, app.references()[y["id"]], sent


def test_a_cart_parked_on_a_goal_pose_makes_way_and_the_goal_is_admitted_behind_it(tmp_path):
    with in_process(tmp_path, {"cart1": (0.0, 0.0, 0.0), "cart5": PARKED}) as app:
        r = app.post("cart1", PARKED)
        assert r.status_code == 202, r.text
        w = r.json()
        assert w["state"] == "waiting" and "cart5" in w["detail"], w  # behind the yield, not refused
        y, yref, sent = _made_way(app, w["id"])
        # the aside pose is clear of cart1's goal footprint, near where cart5 stood
        gx, gy, _ = y["pose"]
        away = math.hypot(gx - PARKED[0], gy - PARKED[1])
        waited = app.goal(w["id"])["trajectory"]["waited"]
        print(f"cart5 went {away:.2f} m aside; cart1's goal waited {waited:.3f} s")
        assert 2 * RADIUS < away <= app.runtime.settings.yield_max_distance, y["pose"]
        # scheduled behind it: the two references, in absolute time, keep the footprints apart
        clearance = _clearance(yref, sent)
        print(f"least footprint clearance of the yield and the served goal: {clearance:.3f} m")
        assert clearance > 0.0
        # positive control: had cart1's goal started as it was first planned, at once, cart5 stood on it
        assert float(np.hypot(*(_samples(sent, np.array([sent.t0 + 1e4]))[0] - PARKED[:2]))) < 0.05
        assert sent.t0 >= yref.t0
        # the goal log: its own id, reason YIELD kept through the tracker's states, the goal it serves
        app.status("cart5", y["id"], "executing")
        assert app.goal(y["id"])["reason"] == "YIELD" and app.goal(y["id"])["yield_for"] == w["id"]
        app.status("cart5", y["id"], "succeeded")
        done = app.goal(y["id"])
        assert done["state"] == "succeeded" and done["reason"] == "YIELD", done
        assert app.runtime.yielding.yields == 1
        assert app.client.get("/v1/robots/cart5", headers=AUTH).json()["may_yield"] is True


def test_a_cart_on_the_only_way_through_a_corridor_makes_way(tmp_path):
    with in_process(tmp_path, {"cart1": (0.0, 0.0, 0.0), "cart5": PARKED}, corridor=True) as app:
        r = app.post("cart1", CORRIDOR_GOAL)
        assert r.status_code == 202, r.text
        w = r.json()
        assert w["state"] == "waiting", w
        y, yref, sent = _made_way(app, w["id"])
        gx, gy, _ = y["pose"]
        (x0, x1), half = CORRIDOR["x"], CORRIDOR["half_width"]
        assert not (x0 - RADIUS < gx < x1 + RADIUS), y["pose"]  # out of the corridor
        clearance = _clearance(yref, sent)
        print(f"corridor: cart5 aside to ({gx:.2f}, {gy:.2f}); least footprint clearance {clearance:.3f} m")
        assert clearance > 0.0
        # positive control: cart1's way runs through the corridor, over the spot where cart5 stood
        r1 = decode_reference(sent.trajectory)
        s = r1.sample(np.linspace(0.0, r1.duration, 2000))
        assert float(np.hypot(np.asarray(s.x) - PARKED[0], np.asarray(s.y) - PARKED[1]).min()) < 0.1
        assert float(np.abs(np.asarray(s.y)).max()) < half  # within the corridor's walls


def test_yielding_forbidden_by_the_fleet_keeps_the_409_and_the_wait(tmp_path):
    with in_process(tmp_path, {"cart1": (0.0, 0.0, 0.0), "cart5": PARKED}, corridor=True,
                    yield_idle=False) as app:
        r = app.post("cart1", PARKED)
        assert r.status_code == 409 and r.json()["code"] == "GOAL_OCCUPIED" and "cart5" in r.json()["detail"]
        assert app.goals_of("cart1") == []
        w = app.post("cart1", CORRIDOR_GOAL).json()
        assert w["state"] == "waiting" and "cart5" in w["detail"], w
        app.runtime.traffic.changed()  # a retry: still nobody sent aside
        time.sleep(0.5)
        assert app.goals_of("cart5") == [] and app.goal(w["id"])["state"] == "waiting"
        assert app.client.get("/v1/robots/cart5", headers=AUTH).json()["may_yield"] is False


def test_a_cart_with_no_pose_aside_keeps_the_409_and_nothing_is_recorded(tmp_path):
    with in_process(tmp_path, {"cart1": (0.0, 0.0, 0.0), "cart5": PARKED}, yield_max_distance=0.2) as app:
        r = app.post("cart1", PARKED)  # within 0.2 m of cart5 every pose is still in the way
        assert r.status_code == 409 and r.json()["code"] == "GOAL_OCCUPIED" and "cart5" in r.json()["detail"]
        assert app.goals_of("cart1") == [] and app.goals_of("cart5") == []
        assert app.post("cart1", (1.5, -0.5, 0.0)).status_code == 202  # positive control: a free goal


def test_yielding_forbidden_for_one_robot_keeps_the_wait_until_it_is_allowed_again(tmp_path):
    with in_process(tmp_path, {"cart1": (0.0, 0.0, 0.0), "cart5": PARKED}, corridor=True) as app:
        url = "/v1/robots/cart5/yielding"
        bad = app.client.put(url, json={"allowed": "no"}, headers=AUTH)
        assert bad.status_code == 422 and "allowed" in bad.text
        unknown = app.client.put("/v1/robots/nobody/yielding", json={"allowed": False}, headers=AUTH)
        assert unknown.status_code == 404 and unknown.json()["code"] == "ROBOT_UNKNOWN"
        assert app.client.put(url, json={"allowed": False}).status_code == 401
        r = app.client.put(url, json={"allowed": False}, headers=AUTH)
        assert r.status_code == 200 and r.json() == {"robot": "cart5", "allowed": False, "may_yield": False}
        occupied = app.post("cart1", PARKED)
        assert occupied.status_code == 409 and occupied.json()["code"] == "GOAL_OCCUPIED", occupied.text
        w = app.post("cart1", CORRIDOR_GOAL).json()
        assert w["state"] == "waiting" and "cart5" in w["detail"], w
        app.runtime.traffic.changed()
        time.sleep(0.5)
        assert app.goals_of("cart5") == [] and app.goal(w["id"])["state"] == "waiting"
        # allowed again: the waiting goal's retry sends cart5 aside, and the goal goes behind it
        assert app.client.put(url, json={"allowed": True}, headers=AUTH).json()["may_yield"] is True
        app.runtime.traffic.changed()
        _, yref, sent = _made_way(app, w["id"])
        assert _clearance(yref, sent) > 0.0


def _returns(app: App, served: str) -> list[dict]:
    """cart5's YIELD goal for ``served`` succeeds and, after a retry with ``served`` still active (no return
    then), ``served`` succeeds: cart5's goals once the retry loop has run again."""
    y, _, _ = _made_way(app, served)
    app.status("cart5", y["id"], "succeeded")
    app.pose("cart5", y["pose"])
    app.runtime.traffic.changed()
    time.sleep(0.5)
    assert [g["id"] for g in app.goals_of("cart5")] == [y["id"]]  # not while the goal it serves is active
    app.pose("cart1", CORRIDOR_GOAL)
    app.status("cart1", served, "succeeded")
    assert app.goal(served)["state"] == "succeeded" and app.goal(y["id"])["state"] == "succeeded"
    app.runtime.traffic.changed()
    return y


def test_a_cart_sent_aside_stays_there_by_default(tmp_path):
    with in_process(tmp_path, {"cart1": (0.0, 0.0, 0.0), "cart5": PARKED}, corridor=True) as app:
        y = _returns(app, app.post("cart1", CORRIDOR_GOAL).json()["id"])
        time.sleep(0.5)
        assert [g["id"] for g in app.goals_of("cart5")] == [y["id"]]


def test_a_cart_sent_aside_returns_where_it_stood_when_configured(tmp_path):
    with in_process(tmp_path, {"cart1": (0.0, 0.0, 0.0), "cart5": PARKED}, corridor=True,
                    yield_return=True) as app:
        w = app.post("cart1", CORRIDOR_GOAL).json()
        y = _returns(app, w["id"])
        ret = _wait_for(lambda: next((g for g in app.goals_of("cart5") if g["id"] != y["id"]), None),
                        "cart5's return")
        assert ret["reason"] == "YIELD" and ret["yield_for"] == w["id"] and "returning" in ret["detail"]
        assert np.allclose(ret["pose"], PARKED, atol=1e-6), ret
        assert ret["state"] in ("accepted", "waiting"), ret  # through the pipeline like any goal


def test_a_yield_for_a_cart_that_got_a_goal_of_its_own_is_refused_not_preempting_it(tmp_path):
    """The race a yield loses: chosen while its cart was idle, submitted once the cart got a goal of its
    own (its lock was free when it was chosen); the yield is refused and the cart's goal goes on."""
    from service import errors
    from service.api.schemas import GoalIn
    from service.traffic.yielding import YieldFor

    with in_process(tmp_path, {"cart1": (0.0, 0.0, 0.0), "cart5": PARKED}) as app:
        own = app.post("cart5", (2.5, -1.5, 0.0)).json()
        assert own["state"] == "accepted", own

        async def yield_now() -> str:
            aside = GoalIn(pose=(2.5, 1.5, 0.0))
            return await app.runtime.goals.submit("cart5", aside, YieldFor("g", "aside"))

        with pytest.raises(errors.RobotBusy):
            app.client.portal.call(yield_now)
        assert app.goal(own["id"])["state"] == "accepted" and len(app.goals_of("cart5")) == 1


def test_the_way_test_agrees_with_the_capsule_gap():
    """The aside poses' way test (every point against every capsule at once) against the exact
    capsule gap of traffic.geometry, on random capsules."""
    from service.traffic.yielding import _point_capsule_gap
    from traffic.geometry import capsule_gap

    rng = np.random.default_rng(7)
    pts = rng.uniform(-3, 3, (200, 2))
    caps = rng.uniform(-3, 3, (50, 2, 2))
    caps[::5, 1] = caps[::5, 0]  # some discs
    rads = rng.uniform(0.1, 0.5, 50)
    fast = _point_capsule_gap(pts, caps, rads)
    exact = capsule_gap(np.repeat(pts[:, None, None, :], 2, axis=2), 0.0, caps[None], rads[None]).min(axis=1)
    assert np.allclose(fast, exact, atol=1e-9), np.abs(fast - exact).max()
    assert fast.min() < 0.0 < fast.max()  # control: both sides of the test are met
