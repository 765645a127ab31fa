"""The service's traffic schedule in process: the real app and runtime (OMPL/Ruckig in this process, a
:class:`~service.robots.transport.LocalTransport` for the robots' side), four carts crossing.

- the four-cart crossing posted at once: every goal accepted, the references sent to the trackers (with
  their absolute t0) keep every pair of reference carts apart (dense sampling), GET /v1/traffic lists them;
- a goal inside another cart's footprint: 409 GOAL_OCCUPIED naming the cart, nothing recorded or sent;
- with the schedule off (``traffic=False``) goals go as planned alone, nothing reserved, no 409;
- a goal that cannot be scheduled within the horizon waits (state ``waiting``, reason TRAFFIC), visible in
  /v1/traffic; cancel and preempt work in that state; it is published once the blocking goal ends.
"""

from __future__ import annotations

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
from service.goals import pipeline as goal_pipeline
from service.goals.reference import T0_PAST_MAX
from service.goals.store import GoalStore
from service.planning import InlinePlanner
from service.robots.transport import LocalTransport
from service.runtime import Runtime
from service.settings import Settings
from service.traffic.admission import HOLD_CHECK
from traffic.schedule import TrafficSchedule, TrafficSettings
from wire.payloads import Cancel, Pose, Reference

pytestmark = pytest.mark.unit

TOKEN = "test-token-traffic"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
CARTS = {f"cart{i + 1}": (0.0, float(i), 0.0) for i in range(4)}  # refcart up's layout
GOALS = {f"cart{i + 1}": (3.0, float(3 - i), 0.0) for i in range(4)}  # four carts crossing
RADIUS = 0.25  # [m] footprint
DEADLINE = 10.0  # [s] (the blocking cart would still be in the way for ~40 s)


@dataclass
class App:
    client: TestClient
    runtime: Runtime
    transport: LocalTransport

    def post(self, robot: str, pose, **body) -> object:
        return self.client.post(f"/v1/robots/{robot}/goals", json={"pose": list(pose), **body}, headers=AUTH)

    def goal(self, gid: str) -> dict:
        return self.client.get(f"/v1/goals/{gid}", headers=AUTH).json()

    def references(self) -> dict[str, Reference]:
        return {m.goal_id: m for _, m in self.transport.sent if isinstance(m, Reference)}


@contextmanager
def in_process(tmp: Path, horizon: float | None = None, **overrides) -> Iterator[App]:
    settings = Settings(
        token=TOKEN,
        open_reads=False,
        db_path=tmp / "goals.sqlite3",
        map_store=tmp / "map",
        pose_stale_after=3600.0,
        plan_time_budget=1.0,
        **overrides,
    )
    transport = LocalTransport()
    runtime = Runtime(settings, planner=InlinePlanner(), transport=transport)
    if horizon is not None:
        runtime.traffic.schedule = TrafficSchedule(
            TrafficSettings(horizon=horizon), origin=math.floor(time.time())
        )
    for robot, (x, y, th) in CARTS.items():
        transport.announce(robot, Pose(t=time.time(), x=x, y=y, theta=th))
    app = create_app(settings)
    app.dependency_overrides[get_runtime] = lambda: runtime
    with TestClient(app) as client:
        yield App(client, runtime, transport)


def _min_clearance(refs: list[Reference]) -> float:
    """Least footprint clearance [m] of the reference carts, sampled every 10 ms in absolute time."""
    objs = [(m.t0, decode_reference(m.trajectory)) for m in refs]
    t = np.arange(min(t0 for t0, _ in objs), max(t0 + r.duration for t0, r in objs) + 0.5, 0.01)
    xy = []
    for t0, r in objs:
        s = r.sample(np.clip(t - t0, 0.0, r.duration))
        xy.append(np.column_stack([s.x, s.y]))
    return min(float(np.hypot(*(a - b).T).min()) - 2 * RADIUS for i, a in enumerate(xy) for b in xy[i + 1 :])


def test_crossing_is_scheduled_without_a_collision(tmp_path):
    with in_process(tmp_path) as app:
        ids = {}
        for robot, goal in GOALS.items():
            r = app.post(robot, goal)
            assert r.status_code == 202, r.text
            assert r.json()["state"] == "accepted"
            ids[robot] = r.json()["id"]
        refs = app.references()
        assert set(refs) == set(ids.values())
        clearance = _min_clearance(list(refs.values()))
        print(f"in-process crossing: least footprint clearance of the references {clearance:.3f} m")
        assert clearance > 0.0
        delays = [app.goal(ids[r])["trajectory"]["delay"] for r in GOALS]
        assert delays[0] == 0.0 and max(delays) > 1.0, (
            delays
        )  # the first goes as planned, later ones are held
        # positive control: the same goals as planned alone, started together, collide
        alone = [
            Reference(
                goal_id=g,
                robot=r,
                mode="path",
                t0=refs[g].t0,
                goal=GOALS[r],
                tolerance=(0.01, 0.02),
                law=None,
                trajectory=_plain(app, CARTS[r], GOALS[r]),
                park=None,
                d=None,
            )
            for r, g in ids.items()
        ]
        assert _min_clearance(alone) < 0.0
        doc = app.client.get("/v1/traffic", headers=AUTH).json()
        motion = {r["robot"]: r for r in doc["reservations"] if r["kind"] == "motion"}
        assert set(motion) == set(GOALS) and all(motion[r]["goal_id"] == ids[r] for r in GOALS)
        assert doc["waiting"] == [] and doc["margin"] == 0.1


def _plain(app: App, start, goal) -> dict:
    from planner.api import plan

    return plan(start, goal).to_json()


def test_goal_inside_another_cart_is_a_409_naming_it(tmp_path):
    with in_process(tmp_path, yield_idle=False) as app:  # an idle cart is not sent aside (its own tests)
        r = app.post("cart1", (0.1, 1.0, 0.0))  # on cart2
        assert r.status_code == 409, r.text
        assert r.json()["code"] == "GOAL_OCCUPIED" and "cart2" in r.json()["detail"]
        assert app.client.get("/v1/goals", headers=AUTH).json()["total"] == 0 and app.references() == {}
        assert app.post("cart1", (1.5, -0.5, 0.0)).status_code == 202  # positive control: a free goal


def test_traffic_off_sends_every_goal_as_planned_and_reserves_nothing(tmp_path):
    """``traffic=False`` (``REFCART_TRAFFIC=false``, the lifelong benchmark's no-coordination baseline): the
    crossing goes as planned alone (no delay, references that collide), a goal on another cart is taken,
    and no motion is reserved; the same crossing through the schedule is the first test of this module."""
    with in_process(tmp_path, traffic=False) as app:
        ids = {}
        for robot, goal in GOALS.items():
            r = app.post(robot, goal)
            assert r.status_code == 202, r.text
            ids[robot] = r.json()["id"]
        refs = app.references()
        assert set(refs) == set(ids.values())
        assert all(app.goal(g)["trajectory"]["delay"] in (None, 0.0) for g in ids.values())
        assert _min_clearance(list(refs.values())) < 0.0  # nothing kept them apart
        on_cart2 = app.post("cart1", (0.1, 1.0, 0.0))  # with the schedule: 409 GOAL_OCCUPIED (above)
        assert on_cart2.status_code == 202, on_cart2.text
        doc = app.client.get("/v1/traffic", headers=AUTH).json()
        assert [r for r in doc["reservations"] if r["kind"] != "idle"] == [] and doc["waiting"] == []


def _wait_for(pred, what: str):
    return wait_until(pred, DEADLINE, 0.05, what)


def test_waiting_goal_is_visible_cancelable_and_published_when_the_way_clears(tmp_path):
    on_path = (1.5, 1.5, 0.0)  # halfway along cart2's way: no replan avoids it, only time does
    with in_process(tmp_path, horizon=0.2) as app:
        first = app.post("cart2", GOALS["cart2"], limits={"v_max": 0.1}).json()  # slow: long in the way
        r = app.post("cart3", on_path)
        assert r.status_code == 202, r.text
        w = r.json()
        assert w["state"] == "waiting" and w["reason"] == "TRAFFIC" and "cart2" in w["detail"]
        assert w["id"] not in app.references()  # not published
        doc = app.client.get("/v1/traffic", headers=AUTH).json()
        assert [x["goal_id"] for x in doc["waiting"]] == [w["id"]] and doc["waiting"][0]["blocking"] == [
            "cart2"
        ]
        # cancel in that state
        c = app.client.delete(f"/v1/goals/{w['id']}", headers=AUTH)
        assert c.status_code == 200 and c.json()["state"] == "canceled"
        assert app.client.get("/v1/traffic", headers=AUTH).json()["waiting"] == []
        # preempt in that state
        w2 = app.post("cart3", on_path).json()
        assert w2["state"] == "waiting"
        w3 = app.post("cart3", on_path).json()
        assert w3["state"] == "waiting" and app.goal(w2["id"])["state"] == "preempted"
        # cart2 arrives: its tracker says so, its pose is at the goal -> cart3's goal is scheduled and sent
        x, y, th = GOALS["cart2"]
        app.transport.announce("cart2", Pose(t=time.time(), x=x, y=y, theta=th))
        if hasattr(app.transport, "announce_tracker"):  # a tracker that speaks for cart2 (goals.owners)
            app.transport.announce_tracker("trk")
            app.transport.claim("cart2", "trk")
        app.runtime.events.on_event(
            "status",
            "cart2",
            {
                "t": time.time(),
                "robot": "cart2",
                "tracker": "trk",
                "goal_id": first["id"],
                "state": "succeeded",
                "reason": None,
                "detail": None,
            },
        )
        assert app.goal(first["id"])["state"] == "succeeded"
        sent = _wait_for(lambda: app.references().get(w3["id"]), "the waiting goal to be published")
        g3 = app.goal(w3["id"])
        assert g3["state"] == "accepted" and g3["started_at"] == sent.t0
        assert g3["trajectory"]["waited"] > 0.0 and g3["trajectory"]["delay"] >= 0.0
        assert app.client.get("/v1/traffic", headers=AUTH).json()["waiting"] == []


def test_idle_cart_near_the_start_is_planned_around_not_waited_for(tmp_path):
    """Found while integrating: cart1's goal waited for ever ("blocked by cart5") behind an idle cart 0.73 m
    ahead, which the planning map left out (too near the start for its conservative check) while the
    conflict test refused the path through it.  Now both use the same radii: it is accepted and goes round."""
    with in_process(tmp_path) as app:
        app.transport.announce("cart5", Pose(t=time.time(), x=0.73, y=0.0, theta=0.0))
        r = app.post("cart1", (2.5, 0.0, 0.0))
        assert r.status_code == 202, r.text
        assert r.json()["state"] == "accepted", r.json()
        ref = decode_reference(app.references()[r.json()["id"]].trajectory)
        s = ref.sample(np.linspace(0.0, ref.duration, 4000))
        gap = float(np.hypot(np.asarray(s.x) - 0.73, np.asarray(s.y)).min()) - 2 * RADIUS
        print(f"idle cart 0.73 m ahead: least footprint clearance of cart1's reference {gap:.3f} m")
        assert gap > 0.1  # footprints apart by more than one tracking margin
        assert ref.length > 2.55  # positive control: it went round, not through


def _telemetry(robot: str, gid: str, pose, ref_pose, held: dict | None) -> dict:
    return {
        "t": time.time(),
        "robot": robot,
        "tracker": "trk",
        "goal_id": gid,
        "state": "executing",
        "pose": tuple(pose),
        "reference": tuple(ref_pose),
        "error": (0.0, 0.0, 0.0),
        "cmd": (0.0, 0.0),
        "progress": None,
        "held": held,
    }


def _status(app: App, robot: str, gid: str, state: str, detail: str | None = None) -> None:
    status = {"t": time.time(), "robot": robot, "tracker": "trk", "goal_id": gid, "state": state,
              "reason": None, "detail": detail}
    app.runtime.events.on_event("status", robot, status)


def _sent(app: App, gid: str) -> list:
    return [m for _, m in app.transport.sent if getattr(m, "goal_id", None) == gid]


def _tracked(app: App, robots=("cart1", "cart2")) -> None:
    """One tracker, ``trk``, announced and claiming every robot: its statuses are the owner's."""
    app.transport.announce_tracker("trk")
    for robot in robots:
        app.transport.claim(robot, "trk")


def _behind_cart1(app: App) -> tuple[dict, dict]:
    """cart1's goal along y = 0 to (3, 0), cart2's across cart1's path behind it: both accepted, cart2's
    tracker reporting it ``executing``; the two goals as posted."""
    _tracked(app)
    g1 = app.post("cart1", (3.0, 0.0, 0.0)).json()
    g2 = app.post("cart2", (1.2, -1.3, -math.pi / 2)).json()
    assert g1["state"] == "accepted" and g2["state"] == "accepted", (g1, g2)
    _status(app, "cart2", g2["id"], "executing")
    return g1, g2


def test_a_held_cart_keeps_its_reservation_and_the_goals_that_meet_it_wait_in_place(tmp_path):
    """cart1 crosses the floor along y = 0; cart2's goal crosses cart1's path behind it.  cart1's tracker
    reports a pose hold mid-path: the service reserves cart1's footprint where it stands, with no end, and
    cart2's goal, which would now meet it, is re-timed in place: the goal itself goes ``waiting`` (TRAFFIC,
    naming cart1), its tracker gets revision 1 of its reference, which stops the cart where it stands (no
    cancel, no successor goal), then revision 2, rescheduled around cart1; at no moment are the two
    reservations in conflict.  The tracker's statuses of the standing revision do not end the wait, the
    scheduled one's do, and the goal ends ``succeeded`` under its own id.  The hold's end gives the rest of
    cart1's path, shifted by the hold."""
    with in_process(tmp_path) as app:
        sched = app.runtime.traffic.schedule
        g1, g2 = _behind_cart1(app)
        assert app.goal(g2["id"])["state"] == "executing"
        ref1 = decode_reference(app.references()[g1["id"]].trajectory)
        t0 = app.references()[g1["id"]].t0
        tau = 3.5  # cart1 is held when its reference is here: on cart2's way
        s = ref1.sample(tau)
        at = (float(s.x), float(s.y), float(s.theta))
        assert 0.8 < at[0] < 1.6, at
        assert sched.check(time.time()) == []  # positive control: a safe schedule before
        assert [m.rev for m in _sent(app, g2["id"])] == [0]
        held = {"reason": "POSE_STALE", "since": t0 + tau, "duration": 0.5, "total": 0.5}
        app.runtime.events.on_event("telemetry", "cart1", _telemetry("cart1", g1["id"], at, at, held))
        res1 = sched.get("cart1")
        assert res1.kind.value == "region" and math.isinf(res1.t_end) and res1.goal_id == g1["id"]
        gap = float(np.hypot(res1.tracks[0].head[:, 0] - at[0], res1.tracks[0].head[:, 1] - at[1]).min())
        assert gap < 0.05  # reserved where it stands
        row = app.goal(g2["id"])
        assert row["state"] == "waiting" and row["reason"] == "TRAFFIC" and "cart1" in row["detail"], row
        assert app.runtime.traffic.retimed == 1
        stand = _sent(app, g2["id"])[1]
        assert isinstance(stand, Reference) and stand.rev == 1  # revision 1, not a cancel
        ref2 = decode_reference(stand.trajectory)
        x2, y2, _ = CARTS["cart2"]
        end = ref2.sample(ref2.duration)
        assert math.hypot(float(end.x) - x2, float(end.y) - y2) < 0.05 and ref2.duration > 60.0  # it stands
        assert sched.check(time.time()) == []  # and was released with no conflict left
        sent = _wait_for(
            lambda: next((m for m in _sent(app, g2["id"]) if getattr(m, "rev", 0) == 2), None),
            "cart2's goal rescheduled in place",
        )
        assert app.goal(g2["id"])["state"] == "accepted" and tuple(sent.goal) == (1.2, -1.3, -math.pi / 2)
        assert not any(isinstance(m, Cancel) for m in _sent(app, g2["id"]))
        assert sched.check(time.time()) == []
        _status(app, "cart2", g2["id"], "executing", "re-timed (rev 2)")
        assert app.goal(g2["id"])["state"] == "executing"
        _status(app, "cart2", g2["id"], "succeeded")
        assert app.goal(g2["id"])["state"] == "succeeded"
        goals2 = app.client.get("/v1/goals", headers=AUTH, params={"robot": "cart2"}).json()["items"]
        assert [g["id"] for g in goals2] == [g2["id"]]  # no successor goal
        # the hold ends: the rest of cart1's path from where it stands, later by the hold
        t_resume = time.time()
        app.runtime.events.on_event("telemetry", "cart1", _telemetry("cart1", g1["id"], at, at, None))
        res1 = sched.get("cart1")
        assert res1.kind.value == "motion" and res1.t_end >= t_resume + ref1.duration - tau
        assert app.runtime.traffic.held.holds == {}


def _wait_in_place_for_good(app: App) -> str:
    """cart2's goal ends where cart1 is then held (a pose hold mid-path): re-timed in place, it stays
    ``waiting`` (its goal lies in cart1's held footprint); returns its id."""
    _tracked(app)
    g1 = app.post("cart1", (3.0, 0.0, 0.0)).json()
    g2 = app.post("cart2", (1.6, 0.0, -math.pi / 2)).json()
    assert g1["state"] == "accepted" and g2["state"] == "accepted", (g1, g2)
    ref1, t0 = decode_reference(app.references()[g1["id"]].trajectory), app.references()[g1["id"]].t0
    s = ref1.sample(3.5)
    at = (float(s.x), float(s.y), float(s.theta))
    held = {"reason": "POSE_STALE", "since": t0 + 3.5, "duration": 0.5, "total": 0.5}
    app.runtime.events.on_event("telemetry", "cart1", _telemetry("cart1", g1["id"], at, at, held))
    _wait_for(lambda: "footprint of cart1" in (app.goal(g2["id"])["detail"] or ""), "the retry: no way")
    assert app.goal(g2["id"])["state"] == "waiting"
    assert [getattr(m, "rev", None) for m in _sent(app, g2["id"])] == [0, 1]  # the standing revision
    return g2["id"]


def test_a_goal_waiting_in_place_can_be_canceled_and_its_cart_is_told(tmp_path):
    with in_process(tmp_path) as app:
        gid = _wait_in_place_for_good(app)
        assert not any(isinstance(m, Cancel) for m in _sent(app, gid))  # positive control
        c = app.client.delete(f"/v1/goals/{gid}", headers=AUTH)
        assert c.status_code == 202 and c.json()["state"] == "canceled", c.text  # unconfirmed
        assert c.json()["cancel_pending"] is True
        assert isinstance(_sent(app, gid)[-1], Cancel)  # its tracker stops the standing revision
        assert app.client.get("/v1/traffic", headers=AUTH).json()["waiting"] == []
        _status(app, "cart2", gid, "canceled")  # its tracker confirms: the revisions are forgotten
        assert gid not in app.runtime.traffic.revs and not app.goal(gid)["cancel_pending"]


def test_a_goal_waiting_in_place_can_be_preempted_and_its_cart_is_told(tmp_path):
    with in_process(tmp_path) as app:
        gid = _wait_in_place_for_good(app)
        new = app.post("cart2", (0.6, 1.5, 0.0)).json()
        assert new["state"] in ("accepted", "waiting"), new
        assert app.goal(gid)["state"] == "preempted"
        last = [m for r, m in app.transport.sent if r == "cart2"][-1]
        # the tracker is told: the new goal's reference preempts it there, or (the new goal waiting) a cancel
        assert (isinstance(last, Reference) and last.goal_id == new["id"]) or (
            isinstance(last, Cancel) and last.goal_id == gid and last.preempted_by == new["id"]
        ), last
        waiting = app.client.get("/v1/traffic", headers=AUTH).json()["waiting"]
        assert gid not in [w["goal_id"] for w in waiting]


def test_a_waiting_goal_leaves_waiting_for_a_tracker_state_only_when_the_schedule_publishes_it(tmp_path):
    """The goal log's rule behind re-timing in place: the tracker still runs a waiting goal (its standing
    revision), and its ``executing`` status must not end the wait; terminal states and a new wait detail
    still apply, and the schedule's publication (``start_waiting``) moves it on."""
    store = GoalStore(tmp_path / "g.sqlite3")
    now = time.time()
    for gid in ("w", "c"):
        store.insert({"id": gid, "robot": "cart1", "mode": "path", "state": "executing", "pose": [1, 0, 0],
                      "tolerance": [0.01, 0.02], "created_at": now, "updated_at": now}, None)
        assert store.transition(gid, "waiting", "TRAFFIC", "waiting for traffic: x")["state"] == "waiting"
    for state in ("executing", "accepted", "parking"):
        assert store.transition("w", state) is None and store.get("w")["state"] == "waiting"
    assert store.transition("w", "waiting", "TRAFFIC", "waiting for traffic: y")["detail"].endswith("y")
    assert store.start_waiting("w", None, {}, now) and store.get("w")["state"] == "accepted"
    assert store.transition("w", "executing", None, "re-timed (rev 2)")["state"] == "executing"  # control
    assert store.transition("c", "canceled", "CANCELED")["state"] == "canceled"  # cancel while waiting


def test_a_goal_the_standing_carts_close_off_waits_for_them(tmp_path):
    """Six carts stand in a ring around cart1's goal, too close for a cart to pass between them: planned
    around them there is no path, so the goal is planned without them and waits (TRAFFIC, naming them) rather
    than failing NO_PATH_FOUND; once one of them leaves, it is scheduled."""
    centre = (3.0, 0.0)
    ring = {
        f"ring{i}": (centre[0] + 0.9 * math.cos(i * math.pi / 3), centre[1] + 0.9 * math.sin(i * math.pi / 3))
        for i in range(6)
    }
    with in_process(tmp_path, yield_idle=False) as app:  # the ring stands (sent aside: test_traffic_yielding)
        for robot, (x, y) in ring.items():
            app.transport.announce(robot, Pose(t=time.time(), x=x, y=y, theta=0.0))
        r = app.post("cart1", (*centre, 0.0))
        assert r.status_code == 202, r.text
        w = r.json()
        assert w["state"] == "waiting" and w["reason"] == "TRAFFIC" and "ring" in w["detail"], w
        app.transport.announce("ring0", Pose(t=time.time(), x=6.0, y=-3.0, theta=0.0))  # one leaves
        app.runtime.events.on_event("pose", "ring0", {"t": time.time(), "x": 6.0, "y": -3.0, "theta": 0.0})
        sent = _wait_for(lambda: app.references().get(w["id"]), "the goal scheduled once the ring opened")
        assert app.goal(w["id"])["state"] == "accepted" and sent.goal == (*centre, 0.0)


def test_a_waiting_goal_whose_cart_is_gone_fails_pose_stale(tmp_path, monkeypatch):
    """A waiting goal nothing can start (its robot offline, or frozen with no fresh pose) fails POSE_STALE
    after ``STRANDED_AFTER`` instead of waiting for ever; while its robot is there it waits."""
    monkeypatch.setattr(goal_pipeline, "STRANDED_AFTER", 0.3)
    on_path = (1.5, 1.5, 0.0)
    with in_process(tmp_path, horizon=0.2) as app:
        app.post("cart2", GOALS["cart2"], limits={"v_max": 0.1})  # slow: long in the way
        w = app.post("cart3", on_path).json()
        assert w["state"] == "waiting", w
        app.runtime.traffic.changed()  # a retry with cart3 still there: it goes on waiting (control)
        time.sleep(0.5)
        assert app.goal(w["id"])["state"] == "waiting"
        app.transport.announce("cart3", None, online=False)  # cart3 is gone
        app.runtime.traffic.changed()
        _wait_for(lambda: app.goal(w["id"])["state"] == "failed", "the stranded goal to fail")
        row = app.goal(w["id"])
        assert row["reason"] == "POSE_STALE" and "cart3" in row["detail"], row
        assert app.client.get("/v1/traffic", headers=AUTH).json()["waiting"] == []


def _reservation(app: App, robot: str) -> dict:
    doc = app.client.get("/v1/traffic", headers=AUTH).json()
    return next(r for r in doc["reservations"] if r["robot"] == robot)


def test_a_canceled_goal_leaves_no_mark_on_the_next_region(tmp_path, monkeypatch):
    """cart3's goal is canceled once (its tracker says ``canceled``); cart3 then gets a point goal across
    cart4's lane.  A pose of cart3 must not turn that region into an idle footprint (the cancel's settle
    mark belongs to the reservation the cancel left), so cart4's path along its lane is not admitted
    straight through it."""
    monkeypatch.setattr("service.traffic.admission.SETTLE_TIME", 0.0)  # every mark settled at once
    with in_process(tmp_path) as app:
        lane_start = {"t": time.time(), "x": -1.5, "y": 3.0, "theta": 0.0}  # cart4 backs out of the way
        app.transport.announce("cart4", Pose(**lane_start))
        app.runtime.events.on_event("pose", "cart4", lane_start)
        first = app.post("cart3", (3.0, 2.0, 0.0)).json()
        assert first["state"] == "accepted", first
        app.transport.announce_tracker("trk")  # the tracker that speaks for cart3 (goals.owners)
        app.transport.claim("cart3", "trk")
        _status(app, "cart3", first["id"], "executing")  # its tracker runs it
        r = app.client.delete(f"/v1/goals/{first['id']}", headers=AUTH)
        assert r.status_code == 202  # not yet confirmed
        _status(app, "cart3", first["id"], "canceled")
        pose = {"t": time.time(), "x": 0.0, "y": 2.0, "theta": 0.0}
        app.runtime.events.on_event("pose", "cart3", pose)
        assert _reservation(app, "cart3")["kind"] == "idle"  # positive control: the released hull settles
        across = app.post("cart3", (1.5, 4.0, 0.0), mode="point").json()
        assert across["state"] == "accepted", across
        app.runtime.events.on_event("pose", "cart3", {**pose, "t": time.time()})
        res = _reservation(app, "cart3")
        assert res["kind"] == "region" and res["goal_id"] == across["id"], res
        lane = app.post("cart4", (4.0, 3.0, 0.0)).json()
        assert lane["state"] in ("accepted", "waiting"), lane
        assert lane["state"] == "waiting" or lane["trajectory"]["delay"] > 0.0 or (
            lane["trajectory"]["length"] > 4.05
        ), lane  # waits, is held, or is replanned around the region: never straight through it


def test_a_goal_re_timed_past_the_revision_cap_fails_with_its_reason_and_its_cart_is_told(tmp_path):
    """cart1 is held, freed and held again where cart2's goal crosses its path: each hold re-times cart2's
    goal in place (a standing revision, then the rescheduled one).  With ``max_revisions = 3`` the second
    re-timing's rescheduled revision would be the 4th: the goal fails ``REVISION_LIMIT`` instead, its
    tracker is told to stop (a cancel), its reservation is released (no conflict left) and nothing waits
    any more.  Positive control: the first re-timing (revisions 1 and 2) goes through."""
    with in_process(tmp_path, max_revisions=3) as app:
        sched = app.runtime.traffic.schedule
        g1, g2 = _behind_cart1(app)
        ref1 = decode_reference(app.references()[g1["id"]].trajectory)
        t0 = app.references()[g1["id"]].t0
        s = ref1.sample(3.5)
        at = (float(s.x), float(s.y), float(s.theta))

        def hold(since: float) -> None:
            held = {"reason": "POSE_STALE", "since": since, "duration": 0.5, "total": 0.5}
            app.runtime.events.on_event("telemetry", "cart1", _telemetry("cart1", g1["id"], at, at, held))

        def revs() -> list:
            return [getattr(m, "rev", None) for m in _sent(app, g2["id"]) if isinstance(m, Reference)]

        hold(t0 + 3.5)
        _wait_for(lambda: revs() == [0, 1, 2], "the first re-timing: standing, then rescheduled")
        assert app.goal(g2["id"])["state"] == "accepted"  # positive control: under the cap
        _status(app, "cart2", g2["id"], "executing", "re-timed (rev 2)")
        app.runtime.events.on_event("telemetry", "cart1", _telemetry("cart1", g1["id"], at, at, None))
        assert app.runtime.traffic.held.holds == {}
        # cart1 held again, now on the way cart2's rescheduled reference is still to go
        rev2 = next(m for m in _sent(app, g2["id"]) if getattr(m, "rev", None) == 2)
        ref2 = decode_reference(rev2.trajectory)
        s = ref2.sample(max(time.time() - rev2.t0, 0.0) + 0.5 * ref2.duration)
        at = (float(s.x), float(s.y), float(s.theta))
        hold(time.time())
        row = _wait_for(lambda: (lambda r: r if r["state"] == "failed" else None)(app.goal(g2["id"])),
                        "the goal failed at the revision cap")
        assert row["reason"] == goal_pipeline.REVISION_LIMIT and "max_revisions" in row["detail"], row
        assert revs() == [0, 1, 2, 3], revs()  # the second standing revision, never a 4th
        assert isinstance(_sent(app, g2["id"])[-1], Cancel)  # its tracker stops the cart
        assert app.client.get("/v1/traffic", headers=AUTH).json()["waiting"] == []
        assert g2["id"] not in app.runtime.traffic.revs
        assert sched.check(time.time()) == []


class _Clock:
    """The traffic admission's clock (``time.time``), standing still but where the test moves it: a tracker
    silent for seconds without waiting for them, and never silent by a slow test."""

    def __init__(self) -> None:
        self.t = time.time()  # [s]

    def time(self) -> float:
        return self.t

    def at(self, t: float) -> None:
        self.t = t


def _crossing(app: App, gid: str, path: np.ndarray, until: float) -> float:
    """[m] least distance between the footprints of every reference published for goal ``gid`` (sampled at
    absolute times up to ``until`` [s]) and the points ``path`` (N, 2) [m]; inf if none was published."""
    least = math.inf
    for m in _sent(app, gid):
        if not isinstance(m, Reference):
            continue
        r = decode_reference(m.trajectory)
        t = np.arange(m.t0, min(m.t0 + r.duration, until), 0.02)
        if t.size == 0:
            continue
        s = r.sample(t - m.t0)
        d = np.hypot(np.asarray(s.x)[:, None] - path[None, :, 0], np.asarray(s.y)[:, None] - path[None, :, 1])
        least = min(least, float(d.min()) - 2 * RADIUS)
    return least


def test_a_silent_tracker_holds_its_cart_and_no_goal_is_admitted_across_its_path(tmp_path, monkeypatch):
    """cart1's tracker reports 2.5 s into cart1's path along y = 0, then stops (SIGSTOP) for 8 s, past the
    plan's end.  cart2 then gets a goal across the rest of cart1's path: the schedule must not take cart1's
    motion for finished (cart1 stands where it stopped, or drives on), so cart2 is never admitted across that
    rest while cart1 is held: cart1 holds the rest of its path with no end.  When the tracker speaks again the
    rest of the path is reserved from where the cart is, from then, and the goal's end forgets the hold."""
    clock = _Clock()
    monkeypatch.setattr("service.traffic.admission.time", clock)
    with in_process(tmp_path) as app:
        traffic, sched = app.runtime.traffic, app.runtime.traffic.schedule
        _tracked(app)
        g1 = app.post("cart1", (3.0, 0.0, 0.0)).json()
        assert g1["state"] == "accepted", g1
        _status(app, "cart1", g1["id"], "executing")
        msg1 = app.references()[g1["id"]]
        ref1, t0 = decode_reference(msg1.trajectory), msg1.t0
        tau = 2.5  # its tracker's last report
        s = ref1.sample(tau)
        at = (float(s.x), float(s.y), float(s.theta))
        clock.at(t0 + tau)
        app.runtime.events.on_event("telemetry", "cart1", _telemetry("cart1", g1["id"], at, at, None))
        assert "cart1" not in traffic.held.holds  # positive control: reported, not held
        rest_t = np.linspace(tau, ref1.duration, 200)
        rs = ref1.sample(rest_t)
        rest = np.column_stack([rs.x, rs.y])  # what is left of cart1's path
        clock.at(t0 + tau + 8.0)  # silent for 8 s: cart1's plan has ended
        assert t0 + tau + 8.0 > t0 + ref1.duration
        across = (2.2, -1.2, -math.pi / 2)  # crosses y = 0 at x ~ 2.2, on the rest of cart1's path
        g2 = app.post("cart2", across).json()
        assert g2["state"] in ("accepted", "waiting"), g2
        gap = _crossing(app, g2["id"], rest, math.inf)
        print(f"silent tracker: cart2 vs the rest of cart1's path, cart1 held: {gap:.3f} m ({g2['state']})")
        assert gap > 0.0, (gap, g2)  # never admitted across it
        res1 = sched.get("cart1")
        assert res1.kind.value == "region" and math.isinf(res1.t_end)  # the rest of its path, no end
        h = traffic.held.holds["cart1"]
        assert h.reason == "SILENT" and traffic.held.silences == 1
        # positive control: the same goal as planned crosses the rest of cart1's path
        from planner.api import plan

        alone = plan(CARTS["cart2"], across)
        a = alone.sample(np.linspace(0.0, alone.duration, 400))
        d = np.hypot(np.asarray(a.x)[:, None] - rest[None, :, 0], np.asarray(a.y)[:, None] - rest[None, :, 1])
        assert float(d.min()) < 2 * RADIUS
        # held while the silence lasts: the rescheduling loop's checks (every HOLD_CHECK) change nothing
        clock.at(t0 + tau + 10.0)
        time.sleep(2 * HOLD_CHECK)
        assert sched.get("cart1") is res1 and traffic.held.holds["cart1"] is h
        assert "cart2" not in traffic.held.holds  # no tracker ever reported cart2: not a silence
        # the tracker speaks again, the cart where it stopped, first holding it for its stale poses (a pose
        # hold where it stands), then resuming: the rest of its path from there, from now
        t_back = t0 + tau + 10.5
        clock.at(t_back)
        stale = {"reason": "POSE_STALE", "since": t_back, "duration": 0.0, "total": 0.0}
        app.runtime.events.on_event("telemetry", "cart1", _telemetry("cart1", g1["id"], at, at, stale))
        assert traffic.held.holds["cart1"].reason == "POSE_STALE"
        res1 = sched.get("cart1")
        assert res1.kind.value == "region" and len(res1.tracks) == 1  # the hull where it stands
        assert float(np.hypot(*(res1.tracks[0].head - np.array(at[:2])).T).min()) < 0.05
        app.runtime.events.on_event("telemetry", "cart1", _telemetry("cart1", g1["id"], at, at, None))
        assert "cart1" not in traffic.held.holds
        res1 = sched.get("cart1")
        assert res1.kind.value == "motion" and res1.t_end >= t_back + ref1.duration - tau, res1.t_end - t_back
        _status(app, "cart1", g1["id"], "succeeded")
        assert traffic.held.holds == {}


def test_a_long_behind_hold_re_times_each_goal_it_meets_once(tmp_path):
    """cart1 crosses the floor along y = 0; cart2's goal crosses cart1's path behind it; cart4's goal stays
    clear of both.  cart1's tracker reports it ``BEHIND`` mid-path, on cart2's way, and keeps reporting
    the same hold for 6 s, each report pushing cart1's resume later.  cart2's goal, which the held cart now
    meets, is re-timed once for the whole hold: a standing revision while cart1 is held, then, when the
    hold ends, one rescheduled revision; never one re-timing per report.  cart4's goal is never touched.
    Once cart2's braking hull has given way to its footprint (it reports standing), no two reservations
    conflict."""
    with in_process(tmp_path) as app:
        traffic, sched = app.runtime.traffic, app.runtime.traffic.schedule
        _tracked(app, ("cart1", "cart2", "cart4"))
        g1, g2 = _behind_cart1(app)
        g3 = app.post("cart4", (-2.0, 3.0, 0.0)).json()
        assert g3["state"] == "accepted", g3
        _status(app, "cart4", g3["id"], "executing")
        ref1 = decode_reference(app.references()[g1["id"]].trajectory)
        t0 = app.references()[g1["id"]].t0
        s = ref1.sample(3.5)  # cart1 is held here: on cart2's way
        at = (float(s.x), float(s.y), float(s.theta))
        held = {"reason": "BEHIND", "since": t0 + 3.5, "duration": 0.0, "total": 0.0}

        def revs(gid: str) -> list:
            return [m.rev for m in _sent(app, gid) if isinstance(m, Reference)]

        assert sched.check(time.time()) == []  # positive control: a safe schedule before
        start = time.monotonic()
        settled = []  # conflicts once cart2's braking hull has given way to its footprint (SETTLE_TIME)
        resumes = set()  # [s] the earliest resume of each reservation cart1 was given
        while time.monotonic() - start < 6.0:  # the tracker's reports of the hold, 10 a second
            held = {**held, "duration": time.monotonic() - start, "total": time.monotonic() - start}
            app.runtime.events.on_event("telemetry", "cart1", _telemetry("cart1", g1["id"], at, at, held))
            # cart2 stands where it was stopped and says so (its reservation follows its poses)
            app.runtime.events.on_event("pose", "cart2", {"t": time.time(), "x": 0.0, "y": 1.0, "theta": 0.0})
            resumes.add(sched.get("cart1").t_start)
            if sched.get("cart2").kind.value == "idle":
                settled += sched.check(time.time())
            time.sleep(0.1)
        assert traffic.held.holds["cart1"].reason == "BEHIND" and sched.get("cart1").kind.value == "motion"
        assert len(resumes) >= 5  # positive control: the reports kept pushing cart1's resume later
        print(f"BEHIND for 6 s: cart2's revisions {revs(g2['id'])}, re-timed {traffic.retimed}")
        assert revs(g2["id"])[:2] == [0, 1]  # positive control: the hold met cart2's goal: it stands
        assert revs(g2["id"]) == [0, 1] and traffic.retimed == 1, (revs(g2["id"]), traffic.retimed)
        assert app.goal(g2["id"])["state"] == "waiting"
        assert revs(g3["id"]) == [0]  # a goal the held cart does not meet is never touched
        assert sched.get("cart2").kind.value == "idle" and settled == [], sorted({c[:2] for c in settled})
        # the hold ends: cart1 resumes from where it stands; cart2's goal is rescheduled, once
        app.runtime.events.on_event("telemetry", "cart1", _telemetry("cart1", g1["id"], at, at, None))
        assert traffic.held.holds == {}
        _wait_for(lambda: len(revs(g2["id"])) >= 3, "cart2's goal rescheduled after the hold")
        assert revs(g2["id"]) == [0, 1, 2] and traffic.retimed == 1
        assert app.goal(g2["id"])["state"] == "accepted" and sched.check(time.time()) == []
        assert revs(g3["id"]) == [0]


def test_a_goal_that_ends_while_the_next_is_recorded_leaves_the_next_one_reserved(tmp_path, monkeypatch):
    """cart1's goal ends (its tracker says ``succeeded``) while the service records cart1's next goal: the
    next goal's motion is reserved already, under no id yet, and the first goal's end must not replace it
    with a parked footprint (which let a crossing goal be admitted through the moving cart)."""
    real = goal_pipeline.GoalPipeline.encode
    ended: list[str] = []

    def encode_while_the_first_ends(self, goal, plan, t0, goal_id=None, rev=0):
        if goal.robot == "cart1" and goal_id is None and first_id:  # the next goal's admission
            _status(app, "cart1", first_id[0], "succeeded")  # its end arrives while this one is encoded
            ended.append(first_id[0])
        return real(self, goal, plan, t0, goal_id, rev)

    monkeypatch.setattr(goal_pipeline.GoalPipeline, "encode", encode_while_the_first_ends)
    first_id: list[str] = []
    with in_process(tmp_path) as app:
        _tracked(app, ("cart1",))
        first = app.post("cart1", (1.0, 0.0, 0.0)).json()
        assert first["state"] == "accepted", first
        _status(app, "cart1", first["id"], "executing")
        first_id.append(first["id"])
        nxt = app.post("cart1", (3.0, -1.5, 0.0)).json()
        assert nxt["state"] == "accepted", nxt
        assert ended == [first["id"]]  # positive control: the end came during the next goal's record
        res = _reservation(app, "cart1")
        assert res["kind"] == "motion" and res["goal_id"] == nxt["id"], res


def _pause(app: App, robot: str, paused: bool):
    return app.client.put(f"/v1/robots/{robot}/paused", json={"paused": paused}, headers=AUTH)


def test_a_paused_robot_is_held_where_it_stands_and_driven_again_once_resumed(tmp_path):
    """PUT /v1/robots/cart1/paused: its path goal being driven waits (PAUSED) under its own id, its cart held
    by a standing revision; a goal posted while paused is recorded waiting and never sent; resumed, that goal
    is scheduled and sent."""
    with in_process(tmp_path) as app:
        _tracked(app, ("cart1",))
        g = app.post("cart1", (3.0, 0.0, 0.0)).json()
        assert g["state"] == "accepted", g
        _status(app, "cart1", g["id"], "executing")
        assert [m.rev for m in _sent(app, g["id"])] == [0]
        r = _pause(app, "cart1", True)
        assert r.status_code == 200, r.text
        assert r.json() == {"robot": "cart1", "paused": True, "goal_id": g["id"], "goal_state": "waiting"}
        held = app.goal(g["id"])
        assert held["state"] == "waiting" and held["reason"] == "PAUSED", held
        standing = _sent(app, g["id"])[-1]
        assert standing.rev == 1, _sent(app, g["id"])  # the cart is stopped where it stands
        assert app.client.get("/v1/robots/cart1", headers=AUTH).json()["paused"] is True
        assert _pause(app, "cart1", True).json()["goal_state"] == "waiting"  # idempotent
        later = app.post("cart1", (1.0, -1.0, 0.0)).json()  # posted while paused
        assert later["state"] == "waiting" and app.goal(later["id"])["reason"] == "PAUSED", later
        assert app.goal(g["id"])["state"] == "preempted"
        r = _pause(app, "cart1", False)
        assert r.status_code == 200 and r.json()["paused"] is False, r.text
        # positive control of "never sent while paused": resumed, it is scheduled and sent
        wait_until(lambda: _sent(app, later["id"]), DEADLINE, 0.05, "the goal posted while paused sent")
        assert app.goal(later["id"])["state"] in ("accepted", "executing"), app.goal(later["id"])
        assert app.client.get("/v1/robots/cart1", headers=AUTH).json()["paused"] is False


def test_a_pause_that_cannot_hold_changes_nothing(tmp_path):
    with in_process(tmp_path) as app:
        _tracked(app, ("cart2",))
        g = app.post("cart2", (1.0, 1.5, 0.0), mode="park").json()
        assert g["state"] == "accepted", g
        r = _pause(app, "cart2", True)
        assert r.status_code == 409 and r.json()["code"] == "NOT_PAUSABLE", r.text
        assert app.goal(g["id"])["state"] == "accepted"
        assert app.client.get("/v1/robots/cart2", headers=AUTH).json()["paused"] is False
        r = _pause(app, "nobody", True)
        assert r.status_code == 404 and r.json()["code"] == "ROBOT_UNKNOWN", r.text
        r = app.client.put("/v1/robots/cart2/paused", json={"paused": "yes"}, headers=AUTH)
        assert r.status_code == 422 and "paused" in r.text, r.text
        r = app.client.put("/v1/robots/cart2/paused", json={"paused": True})
        assert r.status_code == 401, r.text


def test_a_waiting_goal_whose_start_aged_while_it_was_encoded_waits_on_and_is_published_fresh(tmp_path):
    """On an overloaded machine the encoding of a waiting goal's admitted reference once took longer than
    the trackers' window (a start 11.2 s in the past): the goal failed INVALID_REFERENCE.  Now it waits on,
    its reservation released, and the next admission publishes it with a fresh start."""
    late = T0_PAST_MAX + 0.5  # [s] the first encoding of the waiting goal takes this long
    on_path = (1.5, 1.5, 0.0)  # halfway along cart2's way (as in the test above)
    with in_process(tmp_path, horizon=0.2) as app:
        pipeline = app.runtime.goals
        real = pipeline.encode
        slowed: list[str] = []

        def encode(goal, plan, t0, goal_id=None, rev=0):
            if goal_id is not None and not slowed:  # the waiting goal's publication (a POST's has no id)
                slowed.append(goal_id)
                time.sleep(late)
            return real(goal, plan, t0, goal_id, rev)

        pipeline.encode = encode
        first = app.post("cart2", GOALS["cart2"], limits={"v_max": 0.1}).json()
        w = app.post("cart3", on_path).json()
        assert w["state"] == "waiting", w
        x, y, th = GOALS["cart2"]
        app.transport.announce("cart2", Pose(t=time.time(), x=x, y=y, theta=th))
        app.transport.announce_tracker("trk")  # a tracker that speaks for cart2 (goals.owners)
        app.transport.claim("cart2", "trk")
        app.runtime.events.on_event("status", "cart2", {"t": time.time(), "robot": "cart2", "tracker": "trk",
                                                        "goal_id": first["id"], "state": "succeeded",
                                                        "reason": None, "detail": None})
        sent = wait_until(lambda: app.references().get(w["id"]), DEADLINE + late, 0.05,
                          "the waiting goal published after the late encoding")
        assert slowed == [w["id"]]  # positive control: its first publication was the late one
        g = app.goal(w["id"])
        assert g["state"] == "accepted" and g["started_at"] == sent.t0, g
        assert time.time() - sent.t0 < T0_PAST_MAX  # a start the trackers take
