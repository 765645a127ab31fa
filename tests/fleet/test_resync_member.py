"""A fleet member's re-sync on real Zenoh sessions (in process, a hub and two client sessions): after a
stall it claims nothing until every other member's answers have reached it, then adopts the fleet's
newer reference and the goals that ended elsewhere."""

from __future__ import annotations

import json
import time

import pytest

from harness import ZenohHub, wait_until
from harness.fleet import tracker_ids_splitting
from session.zconf import build_config
from tracker.fleet.claims import rendezvous_owner
from tracker.fleet.member import FleetMember
from tracker.goalboard import GoalBoard
from wire.keys import Keys
from wire.payloads import Reference, Status

pytestmark = pytest.mark.process

KEYS = Keys("rsm")
T = time.time()


def _ref(goal_id: str, t0: float) -> bytes:
    return Reference(goal_id=goal_id, robot="cart1", mode="point", t0=t0, goal=(1.0, 0.0, 0.0)).encode()


class _Clock:
    """Monotonic time of the member's updates: a tick every 20 ms, or a jump (a stall)."""

    def __init__(self) -> None:
        self.now = 0.0

    def tick(self, member: FleetMember, dt: float = 0.02) -> list[str]:
        self.now += dt
        return member.update(["cart1"], now=self.now)


def test_re_sync_waits_for_every_member_then_adopts_the_fleet_view() -> None:
    import zenoh

    ids = tracker_ids_splitting(["cart1", "cart2"])
    a = next(t for t in ids if rendezvous_owner("cart1", ids) == t)  # cart1's desired owner re-syncs
    b = next(t for t in ids if t != a)
    with ZenohHub() as hub:
        sa = zenoh.open(build_config(connect=[hub.endpoint], mode="client", env={}))
        sb = zenoh.open(build_config(connect=[hub.endpoint], mode="client", env={}))
        ma = mb = None
        boards = []
        try:
            boards = [GoalBoard(sa, KEYS, a), GoalBoard(sb, KEYS, b)]
            ma = FleetMember(sa, KEYS, a, settle=0.0, stall_limit=0.3)
            mb = FleetMember(sb, KEYS, b, settle=0.0, stall_limit=0.3)
            seen_by_a = []
            ma.status_listener = seen_by_a.append
            ma.announce()
            mb.announce()
            clock = _Clock()
            pub = hub.session.declare_publisher(KEYS.reference("cart1"))
            pub.put(_ref("stale", T))
            wait_until(lambda: ma.reference("cart1") and mb.reference("cart1"), 5, message="both hold it")
            wait_until(lambda: clock.tick(ma) is not None and len(ma.arbiter.live_trackers) == 2
                       and ma.owns("cart1"), 5, message="a drives cart1")
            # while a is stalled, b ends the stale goal and is given a new one that a never receives
            ended = Status(t=T + 1.0, robot="cart1", tracker=b, goal_id="stale", state="preempted")
            boards[1].record(ended, ended.encode())
            mb.references["cart1"] = (time.time(), _ref("new", T + 1.0))
            mb.wire_status["cart1"] = ("new", "executing")
            mb._queryable.undeclare()  # b's catch-up answer cannot reach a for now
            clock.tick(ma, dt=1.0)  # the stall: every claim dropped, the re-sync starts
            assert not ma.owns("cart1") and ma.resyncing
            wait_until(lambda: clock.tick(ma) is not None and ma.resync_attempts >= 2, 10,
                       message="two re-sync attempts came back")
            assert ma.resyncs == 0 and ma.resyncing and not ma.arbiter.held  # incomplete: nothing claimed
            assert ma.take_resync() is None
            mb._queryable = sb.declare_queryable(KEYS.fleet_reference(), mb._on_query)
            views = {}

            def resynced() -> bool:
                clock.tick(ma)
                views.update(ma.take_resync() or {})
                return ma.resyncs == 1

            wait_until(resynced, 10, message="the re-sync completed once b answers")
            v = views["cart1"]
            assert v.current is not None and v.current.goal_id == "new" and v.ended == {"stale": "preempted"}
            assert json.loads(ma.reference("cart1")[1])["goal_id"] == "new"  # retained for the hot set
            assert ma.wire_status["cart1"] == ("new", "executing")
            assert [Status.decode(p).goal_id for p in seen_by_a] == ["stale"]  # to a's goal board
            wait_until(lambda: clock.tick(ma) is not None and ma.owns("cart1"), 5,
                       message="a claims cart1 again after the re-sync")
        finally:
            for m in (ma, mb):
                if m is not None:
                    m.close()
            for board in boards:
                board.close()
            sa.close()
            sb.close()
