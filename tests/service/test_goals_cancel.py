"""A cancel is never lost, in process: the real app and runtime (OMPL/Ruckig in this process), a
:class:`~service.robots.transport.LocalTransport` whose trackers the test declares and whose goal boards it
answers, the tracker's statuses handed to the runtime on its event loop as the Zenoh bridge does.

- the cancel/replan race: a cancel that lands while a waiting goal is admitted, or while its reference is
  being published, never leaves that goal published after it (hooks hold the retry at each point);
- DELETE answers 200 once the goal's owner confirms the stop, else 202 ``cancel_pending``, and the cancel
  is sent again (with a backoff) until the owner confirms it; the cart's reservation is kept until then;
- a goal the log holds ended that a tracker still runs is canceled again (a live status, reconciliation);
- a reference no tracker confirms is published again, then the goal fails TRACKER_UNCONFIRMED, its
  reservation kept until a tracker says it does not run it.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from harness import wait_until
from service.api.app import create_app
from service.api.dependencies import get_runtime
from service.goals.delivery import (
    CANCEL_RETRY_FIRST,
    CANCEL_RETRY_MAX,
    REFERENCE_RETRY_FIRST,
    REFERENCE_RETRY_MAX,
    TICK,
)
from service.planning import InlinePlanner
from service.robots.transport import LocalTransport
from service.runtime import Runtime
from service.settings import Settings
from traffic.reservations import ReservationKind
from traffic.schedule import TrafficSchedule, TrafficSettings
from wire.payloads import Cancel, Pose, Reference, Status

pytestmark = pytest.mark.unit

TOKEN = "test-token-cancel"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
CARTS = {"cart1": (0.0, 0.0, 0.0), "cart2": (0.0, 1.0, 0.0), "cart3": (0.0, 2.0, 0.0)}
CART2_GOAL = (3.0, 2.0, 0.0)
ON_PATH = (1.5, 1.5, 0.0)  # halfway along cart2's way: cart3's goal there waits for cart2
DEADLINE = 10.0  # [s] any wait on the loop
CONFIRM_WAIT = 0.3  # [s] DELETE waits this long for the owner's word
TRK = "trk"
CONFIRM_TIMEOUT = 5.0  # [s] of the delivery's clock: a reference unconfirmed this long fails


class Clock:
    """The delivery's monotonic clock, moved by the test (its backoff and deadlines without sleeping)."""

    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


class Transport(LocalTransport):
    """A LocalTransport whose reference sends a test can hold, and whose goal boards it answers."""

    def __init__(self) -> None:
        super().__init__()
        self.hold_reference: str | None = None  # the robot whose next reference send waits for ``gate``
        self.entered = threading.Event()
        self.gate = threading.Event()
        self.board: list[Status] | None = None  # None: no tracker answers

    def send_reference(self, robot: str, payload: bytes) -> None:
        if robot == self.hold_reference:
            self.hold_reference = None
            self.entered.set()
            assert self.gate.wait(DEADLINE)
        super().send_reference(robot, payload)

    def goal_reports(self) -> list[Status] | None:
        return None if self.board is None else list(self.board)


@dataclass
class App:
    client: TestClient
    runtime: Runtime
    transport: Transport
    clock: Clock

    def advance(self, dt: float) -> None:
        """Move the delivery's clock by ``dt`` [s] and wait until its loop has looked twice since."""
        self.clock.t += dt
        n = self.runtime.delivery.counters.steps
        wait_until(lambda: self.runtime.delivery.counters.steps >= n + 2, DEADLINE, 0.01, "a delivery step")

    def cancels(self, gid: str) -> int:
        return sum(isinstance(m, Cancel) for m in self.sent(gid))

    def post(self, robot: str, pose, **body) -> dict:
        r = self.client.post(f"/v1/robots/{robot}/goals", json={"pose": list(pose), **body}, headers=AUTH)
        assert r.status_code == 202, r.text
        return r.json()

    def goal(self, gid: str) -> dict:
        return self.client.get(f"/v1/goals/{gid}", headers=AUTH).json()

    def sent(self, gid: str) -> list[Reference | Cancel]:
        return [m for _, m in list(self.transport.sent) if m.goal_id == gid]

    def status(self, robot: str, gid: str, state: str, tracker: str = TRK) -> None:
        d = Status(t=time.time(), robot=robot, tracker=tracker, goal_id=gid, state=state).to_dict()
        self.client.portal.call(self.runtime.events.on_event, "status", robot, d)

    def report(self, robot: str, gid: str, state: str, tracker: str = TRK) -> Status:
        return Status(t=time.time(), robot=robot, tracker=tracker, goal_id=gid, state=state)

    def idle(self, robot: str) -> bool:
        return not self.runtime.goals._lock(robot).locked()


@contextmanager
def in_process(tmp: Path, **settings) -> Iterator[App]:
    settings = Settings(token=TOKEN, open_reads=False, db_path=tmp / "goals.sqlite3", map_store=tmp / "map",
                        pose_stale_after=3600.0, plan_time_budget=1.0,
                        **{"cancel_confirm_wait": CONFIRM_WAIT, **settings})
    transport = Transport()
    runtime = Runtime(settings, planner=InlinePlanner(), transport=transport)
    runtime.traffic.schedule = TrafficSchedule(TrafficSettings(horizon=0.2), origin=math.floor(time.time()))
    for robot, (x, y, th) in CARTS.items():
        transport.announce(robot, Pose(t=time.time(), x=x, y=y, theta=th))
    transport.announce_tracker(TRK)
    clock = Clock()
    runtime.delivery.clock = clock
    app = create_app(settings)
    app.dependency_overrides[get_runtime] = lambda: runtime
    with TestClient(app) as client:
        yield App(client, runtime, transport, clock)


def _waiting_goal(app: App) -> tuple[str, str]:
    """cart3 given a goal on cart2's slow way: it waits.  Returns (cart2's goal, cart3's goal)."""
    first = app.post("cart2", CART2_GOAL, limits={"v_max": 0.1})
    app.status("cart2", first["id"], "executing")
    w = app.post("cart3", ON_PATH)
    assert w["state"] == "waiting" and "cart2" in w["detail"], w
    assert app.sent(w["id"]) == []
    return first["id"], w["id"]


def _clear_the_way(app: App, blocker: str) -> None:
    """cart2 arrives: its pose at its goal, its owner's status succeeded; the waiting goal is retried."""
    app.transport.announce("cart2", Pose(t=time.time(), x=CART2_GOAL[0], y=CART2_GOAL[1], theta=0.0))
    app.status("cart2", blocker, "succeeded")


def _hold_admission(app: App, robot: str) -> tuple[threading.Event, threading.Event, threading.Event]:
    """Hold ``robot``'s next admission (inside the retry, after its replan) until ``gate`` is set."""
    entered, gate, left = threading.Event(), threading.Event(), threading.Event()
    traffic = app.runtime.traffic
    real = traffic.admit

    async def admit(goal, plan):
        if goal.robot == robot and not entered.is_set():
            entered.set()
            while not gate.is_set():
                await asyncio.sleep(0.01)
            try:
                return await real(goal, plan)
            finally:
                left.set()
        return await real(goal, plan)

    traffic.admit = admit
    return entered, gate, left


def test_control_a_waiting_goal_held_in_its_admission_is_published_once_let_go(tmp_path):
    """Positive control of the race below: the same hold, no cancel, and the goal is published."""
    with in_process(tmp_path) as app:
        blocker, gid = _waiting_goal(app)
        entered, gate, left = _hold_admission(app, "cart3")
        _clear_the_way(app, blocker)
        wait_until(entered.is_set, DEADLINE, 0.01, "the retry in the admission")
        gate.set()
        wait_until(lambda: left.is_set() and app.idle("cart3"), DEADLINE, 0.01, "the retry done")
        assert [type(m) for m in app.sent(gid)] == [Reference]
        assert app.goal(gid)["state"] == "accepted"


def test_a_cancel_landing_while_a_waiting_goal_is_admitted_never_sees_it_published(tmp_path):
    with in_process(tmp_path) as app:
        blocker, gid = _waiting_goal(app)
        entered, gate, left = _hold_admission(app, "cart3")
        _clear_the_way(app, blocker)
        wait_until(entered.is_set, DEADLINE, 0.01, "the retry in the admission")
        done = app.client.portal.start_task_soon(app.runtime.cancel_goal, gid)
        wait_until(lambda: app.goal(gid)["state"] == "canceled", DEADLINE, 0.01, "the cancel in the log")
        gate.set()  # the retry goes on: it must see the cancel
        out = done.result(DEADLINE)
        wait_until(lambda: left.is_set() and app.idle("cart3"), DEADLINE, 0.01, "the retry done")
        assert not any(isinstance(m, Reference) for m in app.sent(gid)), app.sent(gid)
        assert app.goal(gid)["state"] == "canceled"
        res = app.runtime.traffic.reservation("cart3")
        assert res is None or res.kind == ReservationKind.IDLE, res  # what the admission reserved is gone
        assert out.state == "canceled" and not out.cancel_pending  # never published: nothing to stop


def test_a_cancel_landing_while_a_waiting_goals_reference_is_sent_follows_it(tmp_path):
    """The retry already published when the cancel lands: the cancel reaches the tracker after the
    reference (the robot's lock orders them), never before it only."""
    with in_process(tmp_path) as app:
        blocker, gid = _waiting_goal(app)
        app.transport.hold_reference = "cart3"
        _clear_the_way(app, blocker)
        wait_until(app.transport.entered.is_set, DEADLINE, 0.01, "the retry sending the reference")
        done = app.client.portal.start_task_soon(app.runtime.cancel_goal, gid)
        wait_until(lambda: app.goal(gid)["state"] == "canceled", DEADLINE, 0.01, "the cancel in the log")
        app.transport.gate.set()
        done.result(DEADLINE)
        wait_until(lambda: app.idle("cart3"), DEADLINE, 0.01, "the retry done")
        kinds = [type(m) for m in app.sent(gid)]
        assert Reference in kinds and kinds[-1] is Cancel, kinds  # the tracker's last word is the cancel


def test_delete_answers_202_cancel_pending_until_the_owner_confirms_and_the_cancel_is_sent_again(tmp_path):
    with in_process(tmp_path) as app:
        gid = app.post("cart1", (2.0, -1.0, 0.0))["id"]
        app.status("cart1", gid, "executing")
        r = app.client.delete(f"/v1/goals/{gid}", headers=AUTH)
        assert r.status_code == 202, r.text  # the owner said nothing: not confirmed
        assert r.json()["state"] == "canceled" and r.json()["cancel_pending"] is True
        assert app.cancels(gid) == 1
        # sent again while the owner says nothing, the gaps doubling up to CANCEL_RETRY_MAX
        gaps = [CANCEL_RETRY_FIRST * 2 ** k for k in range(6)]
        assert min(gaps[-1], CANCEL_RETRY_MAX) == CANCEL_RETRY_MAX < gaps[-1]
        for k, gap in enumerate(min(g, CANCEL_RETRY_MAX) for g in gaps):
            app.advance(0.9 * gap)
            assert app.cancels(gid) == k + 1  # not yet
            app.advance(0.1 * gap)
            wait_until(lambda k=k: app.cancels(gid) == k + 2, DEADLINE, 0.01, "the cancel sent again")
        res = app.runtime.traffic.reservation("cart1")
        assert res.goal_id == gid and res.kind == ReservationKind.MOTION  # kept: the cart may still drive
        assert app.goal(gid)["cancel_pending"] is True
        app.status("cart1", gid, "canceled")  # the owner's word
        g = app.goal(gid)
        assert g["state"] == "canceled" and g["cancel_pending"] is False
        assert app.runtime.traffic.reservation("cart1").kind != ReservationKind.MOTION  # released
        n = app.cancels(gid)
        app.advance(10 * CANCEL_RETRY_MAX)  # no more sends once confirmed (they came before: above)
        assert app.cancels(gid) == n
        # the same goal once more: it ended per its owner, 409
        assert app.client.delete(f"/v1/goals/{gid}", headers=AUTH).status_code == 409


def test_delete_answers_200_when_the_owner_confirms_within_the_wait(tmp_path):
    with in_process(tmp_path) as app:
        gid = app.post("cart1", (2.0, -1.0, 0.0))["id"]
        app.status("cart1", gid, "executing")
        # the owner's board answers: the goal is not running there any more (a cancel it applied)
        app.transport.board = [app.report("cart1", gid, "canceled")]
        r = app.client.delete(f"/v1/goals/{gid}", headers=AUTH)
        assert r.status_code == 200, r.text
        assert r.json()["state"] == "canceled" and r.json()["cancel_pending"] is False


def test_a_board_still_running_the_goal_keeps_the_cancel_pending(tmp_path):
    """A tracker that answers but still runs the goal does not confirm the stop; a board without the goal
    (the tracker never had it) does."""
    with in_process(tmp_path) as app:
        gid = app.post("cart1", (2.0, -1.0, 0.0))["id"]
        app.status("cart1", gid, "executing")
        app.transport.board = [app.report("cart1", gid, "executing")]
        r = app.client.delete(f"/v1/goals/{gid}", headers=AUTH)
        assert r.status_code == 202 and r.json()["cancel_pending"], r.text
        app.advance(CANCEL_RETRY_FIRST)  # asked again: still running there
        assert app.goal(gid)["cancel_pending"] is True
        app.transport.board = []  # it answers, without the goal
        app.advance(CANCEL_RETRY_MAX)  # the next send and look
        assert app.goal(gid)["cancel_pending"] is False


def test_a_goal_ended_in_the_log_that_its_owner_still_runs_is_canceled_again(tmp_path):
    """A lost cancel found later: a live status, then reconciliation's board, show the goal running."""
    with in_process(tmp_path) as app:
        gid = app.post("cart1", (2.0, -1.0, 0.0))["id"]
        app.status("cart1", gid, "executing")
        app.transport.board = []  # confirmed at once: the tracker (it seems) does not run it
        assert app.client.delete(f"/v1/goals/{gid}", headers=AUTH).status_code == 200
        n = len(app.sent(gid))
        app.transport.board = [app.report("cart1", gid, "parking")]
        app.status("cart1", gid, "parking")  # the tracker came back and drives on
        wait_until(lambda: len(app.sent(gid)) > n, DEADLINE, 0.02, "a cancel sent again")
        assert isinstance(app.sent(gid)[-1], Cancel) and app.goal(gid)["cancel_pending"] is True
        app.status("cart1", gid, "canceled")
        assert app.goal(gid)["cancel_pending"] is False
        # reconciliation: the board says it runs, with no status at all
        n = len(app.sent(gid))
        app.transport.board = [app.report("cart1", gid, "executing")]
        app.client.portal.call(app.runtime.reconciler.round, "period")
        assert app.runtime.reconciler.counters.recanceled == 1
        wait_until(lambda: len(app.sent(gid)) > n, DEADLINE, 0.02, "reconciliation's cancel")
        assert isinstance(app.sent(gid)[-1], Cancel)
        app.transport.board = [app.report("cart1", gid, "canceled")]
        app.advance(CANCEL_RETRY_MAX)  # the next send and look
        assert app.goal(gid)["cancel_pending"] is False


def test_a_reference_no_tracker_confirms_is_sent_again_then_fails_tracker_unconfirmed(tmp_path):
    with in_process(tmp_path, reference_confirm_timeout=CONFIRM_TIMEOUT) as app:
        gid = app.post("cart1", (2.0, -1.0, 0.0))["id"]
        app.advance(REFERENCE_RETRY_FIRST)
        assert len(app.sent(gid)) == 1  # nobody answers: nothing tells it was lost
        app.transport.board = []  # its tracker answers, without the goal: the put was lost
        app.advance(REFERENCE_RETRY_MAX)
        wait_until(lambda: len(app.sent(gid)) == 2, DEADLINE, 0.01, "the reference published again")
        app.transport.board = None
        refs = app.sent(gid)
        assert all(isinstance(m, Reference) and m == refs[0] for m in refs)  # the same reference
        assert app.goal(gid)["state"] == "accepted"
        app.advance(CONFIRM_TIMEOUT)
        f = app.goal(gid)
        assert f["reason"] == "TRACKER_UNCONFIRMED" and f["cancel_pending"] is True, f
        assert isinstance(app.sent(gid)[-1], Cancel)
        res = app.runtime.traffic.reservation("cart1")
        assert res.goal_id == gid and res.kind == ReservationKind.MOTION  # a tracker may still have it
        app.advance(CANCEL_RETRY_FIRST)  # nobody answers: kept
        assert app.runtime.traffic.reservation("cart1").goal_id == gid and app.goal(gid)["cancel_pending"]
        app.transport.board = []  # the tracker answers: it does not have the goal
        app.advance(CANCEL_RETRY_MAX)  # the next send and look
        assert app.goal(gid)["cancel_pending"] is False
        assert app.runtime.traffic.reservation("cart1").kind != ReservationKind.MOTION


def test_a_reference_a_tracker_confirms_stays_accepted(tmp_path):
    """Positive control of the above: the owner's first status confirms the reference."""
    with in_process(tmp_path, reference_confirm_timeout=CONFIRM_TIMEOUT) as app:
        gid = app.post("cart1", (2.0, -1.0, 0.0))["id"]
        app.status("cart1", gid, "accepted")
        app.advance(2 * CONFIRM_TIMEOUT)  # past the deadline
        assert app.goal(gid)["state"] == "accepted"
        assert [type(m) for m in app.sent(gid)] == [Reference]


def test_a_goal_preempted_by_a_waiting_goal_is_stopped_by_cancels_that_name_the_new_goal(tmp_path):
    """The new goal waits for traffic, so no reference of it preempts the old one on its tracker: every
    cancel the service sends (at once, again until confirmed, again when a tracker still runs it) names
    the new goal, and the tracker ends the old one ``preempted`` as the log does."""
    with in_process(tmp_path) as app:
        first = app.post("cart2", CART2_GOAL, limits={"v_max": 0.1})
        app.status("cart2", first["id"], "executing")
        old = app.post("cart3", (-1.0, 2.0, 0.0))["id"]
        app.status("cart3", old, "executing")
        new = app.post("cart3", ON_PATH)
        assert new["state"] == "waiting", new
        g = app.goal(old)
        assert (g["state"], g["reason"]) == ("preempted", "PREEMPTED"), g
        cancels = [m for m in app.sent(old) if isinstance(m, Cancel)]
        assert [c.preempted_by for c in cancels] == [new["id"]], cancels
        # not confirmed: sent again, still naming the new goal (the retry of the waiting goal may hold the
        # robot's lock at a due time: the send then goes a loop tick later, so the clock moves on by ticks)
        app.advance(CANCEL_RETRY_FIRST)
        wait_until(lambda: app.cancels(old) >= 2 or app.advance(TICK), DEADLINE, 0.0, "the cancel sent again")
        assert {m.preempted_by for m in app.sent(old) if isinstance(m, Cancel)} == {new["id"]}
        app.status("cart3", old, "preempted")  # its owner's word: confirmed
        wait_until(lambda: not app.runtime.delivery.cancel_pending(old), DEADLINE, 0.01, "the stop confirmed")
        # a tracker found still running it later: canceled again, naming the new goal still
        n = app.cancels(old)
        app.status("cart3", old, "executing")
        wait_until(lambda: app.cancels(old) > n or app.advance(TICK), DEADLINE, 0.0, "a cancel sent again")
        assert app.sent(old)[-1].preempted_by == new["id"]
        # positive control: a plain cancel by request names no goal
        gid = app.post("cart1", (2.0, -1.0, 0.0))["id"]
        app.status("cart1", gid, "executing")
        app.client.delete(f"/v1/goals/{gid}", headers=AUTH)
        assert [m.preempted_by for m in app.sent(gid) if isinstance(m, Cancel)] == [None]
