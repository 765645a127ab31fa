"""Only the owner speaks for a goal (service.goals.owners), in process: the real app and runtime with a
:class:`~service.robots.transport.LocalTransport` whose trackers and fleet claims the test declares, and the
tracker's messages handed to the runtime on its event loop, as the Zenoh bridge does.

Each refusal has its positive control: the owner's own message, or the tracker the claim moved to,
is taken."""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.api.dependencies import get_runtime
from service.goals.owners import CONTRADICTION_GRACE, WIRE_FRESH
from service.planning import InlinePlanner
from service.robots.transport import LocalTransport
from service.runtime import Runtime
from service.settings import Settings
from wire.payloads import Cancel, Pose, Status

pytestmark = pytest.mark.unit

TOKEN = "test-token-owners"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


class Clock:
    """A monotonic clock the test moves (the owners' grace periods without sleeping)."""

    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


@dataclass
class App:
    client: TestClient
    runtime: Runtime
    transport: LocalTransport
    clock: Clock

    def status(self, robot: str, gid: str | None, state: str, tracker: str) -> None:
        d = Status(t=time.time(), robot=robot, tracker=tracker, goal_id=gid, state=state).to_dict()
        self.client.portal.call(self.runtime.events.on_event, "status", robot, d)

    def telemetry(self, robot: str, gid: str | None, state: str, tracker: str, progress=None) -> None:
        d = {"t": time.time(), "robot": robot, "tracker": tracker, "goal_id": gid, "state": state,
             "pose": [0.0, 0.0, 0.0], "reference": None, "error": None, "cmd": [0.0, 0.0],
             "progress": progress}
        self.client.portal.call(self.runtime.events.on_event, "telemetry", robot, d)

    def goal(self, robot: str) -> str:
        r = self.client.post(f"/v1/robots/{robot}/goals", json={"pose": [1.0, 1.0, 0.0], "mode": "point"},
                             headers=AUTH)
        assert r.status_code == 202, r.text
        return r.json()["id"]

    def state(self, gid: str) -> str:
        return self.client.get(f"/v1/goals/{gid}", headers=AUTH).json()["state"]

    def metric(self, line: str) -> float:
        for row in self.client.get("/metrics").text.splitlines():
            if row.startswith(line + " "):
                return float(row.split()[-1])
        return 0.0

    def cancels(self, gid: str) -> int:
        return sum(isinstance(m, Cancel) and m.goal_id == gid for _, m in self.transport.sent)


@contextmanager
def in_process(tmp: Path) -> Iterator[App]:
    settings = Settings(token=TOKEN, db_path=tmp / "g.sqlite3", map_store=tmp / "map",
                        pose_stale_after=3600.0)
    transport = LocalTransport()
    runtime = Runtime(settings, planner=InlinePlanner(), transport=transport)
    clock = Clock()
    runtime.owners.clock = clock
    for robot in ("b1", "b2"):
        transport.announce(robot, Pose(t=time.time(), x=0.0, y=0.0, theta=0.0))
    app = create_app(settings)
    app.dependency_overrides[get_runtime] = lambda: runtime
    with TestClient(app) as client:
        yield App(client, runtime, transport, clock)


@pytest.fixture
def app(tmp_path: Path) -> Iterator[App]:
    with in_process(tmp_path) as a:
        a.transport.announce_tracker("trk")
        yield a


def test_a_forged_terminal_status_from_a_stranger_is_ignored_and_counted(app: App):
    gid = app.goal("b1")
    app.status("b1", gid, "accepted", "trk")
    app.status("b1", gid, "executing", "trk")
    assert app.state(gid) == "executing"
    app.status("b1", gid, "succeeded", "evil-tracker")  # no token, no claim
    assert app.state(gid) == "executing"
    assert app.metric('refcart_status_rejected_total{reason="not_owner"}') == 1
    app.transport.announce_tracker("evil-tracker")  # a stranger alive is still not the goal's owner
    app.status("b1", gid, "failed", "evil-tracker")
    assert app.state(gid) == "executing"
    assert app.metric('refcart_status_rejected_total{reason="not_owner"}') == 2
    app.status("b1", gid, "succeeded", "trk")  # positive control: the owner's word
    assert app.state(gid) == "succeeded"


def test_statuses_of_goals_the_service_did_not_publish_are_ignored(app: App):
    gid = app.goal("b1")
    app.status("b1", uuid.uuid4().hex, "succeeded", "trk")
    app.status("b2", gid, "succeeded", "trk")  # b1's goal reported on b2
    app.status("b1", None, "failed", "trk")
    assert app.metric('refcart_status_rejected_total{reason="unknown_goal"}') == 3
    assert app.state(gid) == "accepted"
    app.status("b1", gid, "executing", "trk")
    assert app.state(gid) == "executing"


def test_the_owners_telemetry_reopens_a_goal_a_forged_terminal_status_ended(app: App):
    """A forger using the owner's own id gets its status taken, then the owner contradicts it."""
    gid = app.goal("b1")
    app.status("b1", gid, "executing", "trk")
    app.status("b1", gid, "succeeded", "trk")  # forged with the real tracker id
    assert app.state(gid) == "succeeded"
    app.telemetry("b1", gid, "executing", "trk")  # within the grace: a late sample, not a contradiction
    assert app.state(gid) == "succeeded"
    app.telemetry("b1", gid, "executing", "someone-else")  # not the owner: no say
    app.clock.t += CONTRADICTION_GRACE + 0.1
    app.telemetry("b1", gid, "executing", "someone-else")
    assert app.state(gid) == "succeeded" and app.metric("refcart_telemetry_rejected_total") == 2
    app.telemetry("b1", gid, "executing", "trk")
    g = app.client.get(f"/v1/goals/{gid}", headers=AUTH).json()
    assert g["state"] == "executing" and g["finished_at"] is None
    assert app.metric("refcart_goals_reopened_total") == 1
    # a goal that truly ended is not reopened: the owner's telemetry says idle after its terminal status
    app.status("b1", gid, "succeeded", "trk")
    app.clock.t += CONTRADICTION_GRACE + 0.1
    app.telemetry("b1", None, "idle", "trk")
    assert app.state(gid) == "succeeded" and app.metric("refcart_goals_reopened_total") == 1


def test_delete_always_publishes_a_cancel_and_stops_a_goal_the_owner_still_runs(app: App):
    gid = app.goal("b1")
    app.status("b1", gid, "executing", "trk")
    app.status("b1", gid, "succeeded", "trk")  # forged, not yet contradicted
    app.telemetry("b1", gid, "executing", "trk")  # the owner's wire: still running it
    r = app.client.delete(f"/v1/goals/{gid}", headers=AUTH)
    assert r.status_code == 202, r.text  # the owner has not confirmed the stop (yet)
    assert r.json()["state"] == "canceled" and r.json()["reason"] == "CANCELED", r.text
    assert r.json()["cancel_pending"] is True and app.cancels(gid) >= 1
    app.status("b1", gid, "canceled", "trk")  # it does now
    assert app.client.get(f"/v1/goals/{gid}", headers=AUTH).json()["cancel_pending"] is False
    # a goal that truly ended per its owner: 409, and the cancel goes out anyway
    gid2 = app.goal("b1")
    app.status("b1", gid2, "executing", "trk")
    app.status("b1", gid2, "succeeded", "trk")
    app.telemetry("b1", None, "idle", "trk")
    r = app.client.delete(f"/v1/goals/{gid2}", headers=AUTH)
    assert r.status_code == 409 and r.json()["code"] == "GOAL_NOT_ACTIVE", r.text
    assert app.cancels(gid2) == 1
    # stale wire: the owner's telemetry of a running goal older than WIRE_FRESH no longer counts
    gid3 = app.goal("b1")
    app.status("b1", gid3, "executing", "trk")
    app.telemetry("b1", gid3, "executing", "trk")
    app.status("b1", gid3, "failed", "trk")
    app.clock.t += WIRE_FRESH + 0.1
    assert app.client.delete(f"/v1/goals/{gid3}", headers=AUTH).status_code == 409


def test_fleet_claims_decide_who_speaks_and_follow_a_failover(app: App):
    t = app.transport
    for tid in ("fa", "fb"):
        t.announce_tracker(tid)
    t.claim("b2", "fa")
    gid = app.goal("b2")
    app.status("b2", gid, "executing", "fb")  # alive, but b2 is fa's
    assert app.state(gid) == "accepted"
    app.status("b2", gid, "executing", "fa")
    assert app.state(gid) == "executing" and app.runtime.owners.owner(gid) == "fa"
    t.announce_tracker("evil")
    t.claim("b2", "evil")  # a second claimant while fa still holds b2
    app.status("b2", gid, "succeeded", "evil")
    assert app.state(gid) == "executing"
    t.claim("b2", "evil", held=False)
    # failover: fa's claim goes, fb takes it and reports the goal
    t.claim("b2", "fa", held=False)
    t.claim("b2", "fb")
    app.status("b2", gid, "parking", "fb")
    assert app.state(gid) == "parking" and app.runtime.owners.owner(gid) == "fb"
    app.status("b2", gid, "failed", "fa")  # the former owner no longer speaks
    assert app.state(gid) == "parking"
    app.status("b2", gid, "succeeded", "fb")
    assert app.state(gid) == "succeeded"


def test_a_claim_does_not_take_over_a_goal_of_a_single_tracker(app: App):
    gid = app.goal("b1")
    app.status("b1", gid, "executing", "trk")  # bound through its token: trk is not a fleet member
    app.transport.announce_tracker("evil")
    app.transport.claim("b1", "evil")
    app.status("b1", gid, "succeeded", "evil")
    assert app.state(gid) == "executing"
    app.telemetry("b1", gid, "executing", "trk", {"fraction": 0.5, "distance_left": 1.0, "time_left": 2.0})
    g = app.client.get(f"/v1/goals/{gid}", headers=AUTH).json()
    assert g["progress"]["fraction"] == 0.5  # the owner's telemetry still counts
    app.status("b1", gid, "succeeded", "trk")
    assert app.state(gid) == "succeeded"
