"""Deadlocks of waiting goals in process (the real app and runtime, OMPL/Ruckig in this process, a
:class:`~service.robots.transport.LocalTransport` for the robots' side).

- two carts swapping ends of a dead-end corridor: each goal's way passes the other cart, so each waits
  for the other; the cycle is detected, one cart steps aside, the other goes first, then the first one's
  goal is published too, and the carts' reference tracks (the step aside included) never overlap;
- a ring of four carts in the arms of a cross, each heading for the end of the next arm, behind the cart
  standing there: resolved the same way, every goal published;
- GET /v1/traffic shows the wait-for edges and the deadlock counters, GET /v1/goals/{id} says whom a goal
  waits for;
- fairness: a goal that has waited long is not overtaken on its way by a newer goal that fits now; the
  newer one waits behind it and follows it.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from test_traffic_admission import AUTH, RADIUS, App, in_process

from harness import wait_until
from planner.reference.codec import from_json as decode_reference
from service.traffic import fairness
from wire.payloads import Pose, Reference

pytestmark = pytest.mark.unit

#: an open bay (x < 3 m) and a corridor 1.2 m wide from it to a dead end at x = 8 m
BAY_AND_CORRIDOR = {"bounds": [0.0, 0.0, 8.0, 5.0], "obstacles": [
    {"polygon": [[3.0, 0.0], [8.0, 0.0], [8.0, 1.9], [3.0, 1.9]]},
    {"polygon": [[3.0, 3.1], [8.0, 3.1], [8.0, 5.0], [3.0, 5.0]]}]}


def _cross() -> dict:
    """A 4 m square room at the centre of a 12 m square, an arm 1.2 m wide and 4 m long on each side."""
    lo, hi, a, b = 4.0, 8.0, 5.4, 6.6
    corners = [  # the four L-shaped blocks between the arms
        [[0.0, 0.0], [a, 0.0], [a, lo], [lo, lo], [lo, a], [0.0, a]],
        [[b, 0.0], [12.0, 0.0], [12.0, a], [hi, a], [hi, lo], [b, lo]],
        [[hi, b], [12.0, b], [12.0, 12.0], [b, 12.0], [b, hi], [hi, hi]],
        [[0.0, b], [lo, b], [lo, hi], [a, hi], [a, 12.0], [0.0, 12.0]],
    ]
    return {"bounds": [0.0, 0.0, 12.0, 12.0], "obstacles": [{"polygon": c} for c in corners]}


#: no tracker confirms the references here: they stay accepted (not TRACKER_UNCONFIRMED) while checked
UNCONFIRMED_OK = {"reference_confirm_timeout": 600.0}
#: the carts may not make way while idle (the fleet's setting, as for carts being loaded): an idle cart in
#: the first goal's way would otherwise be sent aside (service.traffic.yielding) before the second goal
#: came, and no cycle would form; here only the deadlock's resolution can free them
NO_YIELD = {"yield_idle": False}
RESOLVE_WITHIN = 5.0  # [s] a deadlock is resolved within this of its detection
FAST = {"v_max": 1.0, "a_max": 1.0}  # [m/s, m/s^2] the trackers' bounds: the carts step aside quickly
DEADLINE = 30.0  # [s] a loaded machine plans slowly; resolved in a few seconds here


def _setup(app: App, floor: dict, carts: dict) -> None:
    assert app.client.put("/v1/map", json={"format": "json", "map": floor}, headers=AUTH).status_code == 200
    for robot in ("cart1", "cart2", "cart3", "cart4"):
        if robot not in carts:
            app.transport.announce(robot, None, online=False)  # the module's carts, out of the way
    for robot, (x, y, th) in carts.items():
        app.transport.announce(robot, Pose(t=time.time(), x=x, y=y, theta=th))


def _move(app: App, robot: str, pose) -> None:
    """``robot`` stands at ``pose`` now: its pose as the robots' side and the live events give it."""
    x, y, th = pose
    app.transport.announce(robot, Pose(t=time.time(), x=x, y=y, theta=th))
    app.runtime.events.on_event("pose", robot, {"t": time.time(), "x": x, "y": y, "theta": th})


def _messages(app: App, gid: str) -> list[Reference]:
    return [m for _, m in app.transport.sent if isinstance(m, Reference) and m.goal_id == gid]


def _track(app: App, gid: str, t: np.ndarray, start) -> np.ndarray:
    """(len(t), 2) [m] where a goal's reference cart is at UNIX times ``t``: each revision sent takes over
    at its t0; before the first, the cart stands at ``start``."""
    xy = np.tile(np.asarray(start[:2], dtype=float), (len(t), 1))
    for m in sorted(_messages(app, gid), key=lambda m: m.t0):
        r = decode_reference(m.trajectory)
        s = r.sample(np.clip(t - m.t0, 0.0, r.duration))
        on = t >= m.t0
        xy[on] = np.column_stack([s.x, s.y])[on]
    return xy


def _least_clearance(app: App, goals: dict, starts: dict) -> float:
    """Least footprint clearance [m] between every pair of the goals' carts, every 10 ms."""
    msgs = [m for g in goals.values() for m in _messages(app, g)]
    t_end = max(m.t0 + decode_reference(m.trajectory).duration for m in msgs)
    t_end = min(t_end, max(m.t0 for m in msgs) + 120.0)  # a step aside stands long after its run
    t = np.arange(min(m.t0 for m in msgs), t_end, 0.01)
    tracks = {r: _track(app, g, t, starts[r]) for r, g in goals.items()}
    names = list(tracks)
    return min(float(np.hypot(*(tracks[a] - tracks[b]).T).min()) - 2 * RADIUS
               for i, a in enumerate(names) for b in names[i + 1:])


def _post_waiting(app: App, robot: str, pose) -> str:
    r = app.post(robot, pose, limits=FAST)
    assert r.status_code == 202, r.text
    assert r.json()["state"] == "waiting", r.json()
    return r.json()["id"]


def _resolve(app: App, goals: dict, starts: dict, members: int) -> dict:
    """Wait until every goal is published; move each cart that stepped aside to where its step aside ends
    (the LocalTransport's carts do not drive).  Returns GET /v1/traffic's wait-for graph."""
    def aside_done() -> bool:
        for robot, gid in goals.items():
            msgs = _messages(app, gid)
            if len(msgs) == 1 and (msgs[0].trajectory.get("traffic") or {}).get("aside_for"):
                _move(app, robot, decode_reference(msgs[0].trajectory).goal)
        return all(app.goal(g)["state"] == "accepted" for g in goals.values())

    wait_until(aside_done, DEADLINE, 0.1, "every goal of the deadlock to be published")
    doc = app.client.get("/v1/traffic", headers=AUTH).json()["waitfor"]
    assert doc["detected"] >= 1 and doc["resolved"] >= 1, doc
    first = doc["recent"][0]
    assert first["resolution"] == "STEP_ASIDE" and len(first["members"]) == members, doc
    assert first["seconds"] < RESOLVE_WITHIN, first
    assert doc["edges"] == [] and doc["cycles"] == []
    clearance = _least_clearance(app, goals, starts)
    print(f"deadlock of {members} resolved in {first['seconds']:.2f} s; least footprint clearance "
          f"{clearance:.3f} m")
    assert clearance > 0.0
    return doc


@pytest.mark.solo  # resolved within RESOLVE_WITHIN of its detection: a latency bound
def test_two_carts_swapping_ends_of_a_dead_end_corridor(tmp_path):
    starts = {"a": (6.5, 2.5, 0.0), "b": (4.0, 2.5, 0.0)}  # a deep in the corridor, b nearer its mouth
    with in_process(tmp_path, **UNCONFIRMED_OK, **NO_YIELD) as app:
        _setup(app, BAY_AND_CORRIDOR, starts)
        ga = _post_waiting(app, "a", (1.5, 2.5, math.pi))  # out into the bay: past b
        g = app.goal(ga)
        assert g["waiting_for"] == ["b"] and "blocked by b" in g["detail"], g
        gb = _post_waiting(app, "b", (7.4, 2.5, 0.0))  # to the dead end: past a
        doc = _resolve(app, {"a": ga, "b": gb}, starts, 2)
        assert doc["recent"][0]["members"] in (["a", "b"], ["b", "a"])
        # positive control: a's reference drives through where b stood, so b had to step aside
        ref_a = decode_reference(_messages(app, ga)[-1].trajectory)
        s = ref_a.sample(np.linspace(0.0, ref_a.duration, 2000))
        assert float(np.hypot(np.asarray(s.x) - 4.0, np.asarray(s.y) - 2.5).min()) < 2 * RADIUS
        asides = [m for g in (ga, gb) for m in _messages(app, g) if m.trajectory["traffic"].get("aside_for")]
        assert len(asides) == 1 and len(_messages(app, gb)) + len(_messages(app, ga)) == 3


@pytest.mark.solo  # resolved within RESOLVE_WITHIN of its detection: a latency bound
def test_a_ring_of_four_carts_each_heading_behind_the_next(tmp_path):
    starts = {"east": (9.5, 6.0, math.pi), "north": (6.0, 9.5, -math.pi / 2),
              "west": (2.5, 6.0, 0.0), "south": (6.0, 2.5, math.pi / 2)}
    ends = {"east": (11.2, 6.0, 0.0), "north": (6.0, 11.2, math.pi / 2), "west": (0.8, 6.0, math.pi),
            "south": (6.0, 0.8, -math.pi / 2)}
    nxt = {"east": "north", "north": "west", "west": "south", "south": "east"}
    with in_process(tmp_path, **UNCONFIRMED_OK, **NO_YIELD) as app:
        _setup(app, _cross(), starts)
        goals = {}
        for robot in starts:
            goals[robot] = _post_waiting(app, robot, ends[nxt[robot]])
            assert app.goal(goals[robot])["waiting_for"] == [nxt[robot]]
        _resolve(app, goals, starts, 4)


def test_a_goal_that_waited_long_is_not_overtaken_on_its_way(tmp_path, monkeypatch):
    monkeypatch.setattr(fairness, "FAIR_AFTER", 0.5)  # [s] aged at once (10 s in service)
    with in_process(tmp_path, horizon=0.2, **UNCONFIRMED_OK) as app:
        slow = app.post("cart2", (3.0, 2.0, 0.0), limits={"v_max": 0.1}).json()  # long in the way
        aged = app.post("cart3", (1.5, 1.5, 0.0)).json()  # halfway along cart2's way: waits for it
        assert aged["state"] == "waiting" and app.goal(aged["id"])["waiting_for"] == ["cart2"], aged
        since = app.client.get("/v1/traffic", headers=AUTH).json()["waiting"][0]["since"]
        wait_until(lambda: time.time() - since > 0.6, DEADLINE, 0.05, "cart3's goal to age")
        # cart1's goal crosses cart3's way and fits now (ahead of cart2, which is still far from there)
        _move(app, "cart4", (-3.0, -3.0, 0.0))  # out of the way
        _move(app, "cart1", (1.4, 3.6, -math.pi / 2))
        r = app.post("cart1", (1.4, 0.2, -math.pi / 2))  # straight south, across the end of cart3's way
        assert r.status_code == 202, r.text
        newer = r.json()
        assert newer["state"] == "waiting", newer  # first come, first served would have sent it now
        g = app.goal(newer["id"])
        assert g["waiting_for"] == ["cart3"] and f"behind goal {aged['id']}" in g["detail"], g
        edges = app.client.get("/v1/traffic", headers=AUTH).json()["waitfor"]["edges"]
        assert {(e["robot"], e["waits_for"]) for e in edges} == {("cart3", "cart2"), ("cart1", "cart3")}
        # cart2 arrives: cart3's goal goes first, then cart1's behind it
        x, y, th = 3.0, 2.0, 0.0
        app.transport.announce("cart2", Pose(t=time.time(), x=x, y=y, theta=th))
        app.transport.announce_tracker("trk")  # a tracker that speaks for cart2 (goals.owners)
        app.transport.claim("cart2", "trk")
        app.runtime.events.on_event("status", "cart2", {
            "t": time.time(), "robot": "cart2", "tracker": "trk", "goal_id": slow["id"], "state": "succeeded",
            "reason": None, "detail": None})
        assert app.goal(slow["id"])["state"] == "succeeded"
        wait_until(lambda: app.goal(newer["id"])["state"] == "accepted", DEADLINE, 0.05,
                   "cart1's goal to be published behind cart3's")
        a, n = app.goal(aged["id"]), app.goal(newer["id"])
        assert a["state"] == "accepted" and a["started_at"] <= n["started_at"], (a, n)
        clearance = _least_clearance(app, {"cart3": aged["id"], "cart1": newer["id"]},
                                     {"cart3": (0.0, 2.0, 0.0), "cart1": (1.4, 3.6, 0.0)})
        assert clearance > 0.0


def test_a_deadlock_no_member_can_step_aside_from_is_broken_by_failing_its_youngest_goal(tmp_path):
    """Two carts in the corridor, each sent to park where the other stands: each park region meets the
    other's footprint, a cycle of park goals, which no step aside resolves (only path goals step aside).
    Once it has stayed open for ``give_up_after``, the younger goal fails DEADLOCK (its cart told so: the
    cancel says ``failed``), the cycle is recorded GAVE_UP and no cycle is left; the older goal waits on
    for the cart that now stands for good."""
    from wire.payloads import Cancel

    starts = {"a": (6.5, 2.5, 0.0), "b": (4.0, 2.5, 0.0)}
    with in_process(tmp_path, **UNCONFIRMED_OK, **NO_YIELD) as app:
        deadlocks = app.runtime.deadlocks
        deadlocks.give_up_after = 3.0  # [s] (20 s in service): the test's own clock is short
        _setup(app, BAY_AND_CORRIDOR, starts)
        ra = app.post("a", (4.75, 2.5, 0.0), mode="park")
        assert ra.status_code == 202 and ra.json()["state"] == "waiting", ra.text
        rb = app.post("b", (5.75, 2.5, 0.0), mode="park")
        assert rb.status_code == 202 and rb.json()["state"] == "waiting", rb.text
        ga, gb = ra.json()["id"], rb.json()["id"]

        def traffic() -> dict:
            return app.client.get("/v1/traffic", headers=AUTH).json()["waitfor"]

        # positive control: the cycle forms and stays open while it is retried
        wait_until(lambda: traffic()["cycles"], DEADLINE, 0.1, "the cycle of park goals to be detected")
        assert app.goal(ga)["state"] == app.goal(gb)["state"] == "waiting"
        wait_until(lambda: app.goal(gb)["state"] == "failed", DEADLINE, 0.1, "the younger goal to fail")
        g = app.goal(gb)
        assert g["reason"] == "DEADLOCK" and "deadlock" in g["detail"] and "b" in g["detail"], g
        doc = traffic()
        assert doc["cycles"] == [] and doc["given_up"] == 1, doc
        assert doc["recent"][0]["resolution"] == "GAVE_UP" and doc["recent"][0]["aside"] == "b", doc
        assert doc["recent"][0]["seconds"] >= deadlocks.give_up_after
        stops = [m for r, m in app.transport.sent if r == "b" and isinstance(m, Cancel) and m.goal_id == gb]
        assert stops and all(m.failed == "DEADLOCK" for m in stops), stops
        assert app.goal(ga)["state"] == "waiting" and app.goal(ga)["waiting_for"] == ["b"]


def test_a_step_aside_drives_at_the_least_of_its_goals_leg_caps(tmp_path):
    """A cart stepping aside drops its goal's vias and drives straight to the aside pose: at the least of its
    legs' speed caps (a slow edge of a VDA 5050 order stays slow), at v_max when the goal has none."""
    import asyncio
    import dataclasses

    from service.api.schemas import GoalIn
    from service.goals.checks import check_goal

    with in_process(tmp_path) as app:
        body = GoalIn.model_validate({"pose": [3.0, 0.0, 0.0], "via": [[1.5, 0.0, 0.0]],
                                      "leg_v_max": [None, 0.15]})
        goal = check_goal("cart1", body, (0.01, 0.02))
        deadlocks = app.runtime.deadlocks

        def top_speed(g) -> float:
            ref = asyncio.run(deadlocks._plan_aside(g, (0.0, 0.0, 0.0), (0.0, -2.0, 0.0)))  # noqa: SLF001
            return float(np.abs(ref.sample(np.linspace(0.0, float(ref.duration), 2001)).v).max())

        assert top_speed(goal) <= 0.15 * (1.0 + 1e-3)
        assert top_speed(dataclasses.replace(goal, leg_v_max=None)) > 0.3  # positive control: uncapped
