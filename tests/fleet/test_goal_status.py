"""Recoverable goal status (tracker side): the goals queryable and the periodic repeat.

The bookkeeping of :class:`tracker.goalboard.GoalBoard` is tested with explicit clocks; then a real
tracker process (router, ``refcart sim``, ``refcart tracker --fleet``) over Zenoh: the query returns
what the status messages said, and a subscriber that missed the final status (it was not there when it
went out: a dropped message for it) gets it from the repeat.
"""

from __future__ import annotations

import json
import time

import pytest
import zenoh

from harness import Recorder, wait_until
from harness.fleet import goals_for, make_stack, path_reference, start_together
from session.zconf import build_config
from tracker.goalboard import HISTORY_LEN, REPEAT_LINGER, REPEAT_PERIOD, GoalBoard
from wire.keys import Keys
from wire.payloads import Status
from wire.schema import validate_schema

pytestmark = pytest.mark.system

TERMINAL = ("succeeded", "failed", "canceled", "preempted", "aborted")


def _status(robot: str, goal: str, state: str) -> tuple[Status, bytes]:
    st = Status(t=time.time(), robot=robot, tracker="trk", goal_id=goal, state=state)
    return st, st.encode()


def test_board_repeats_active_goals_and_finished_ones_for_a_while() -> None:
    b = GoalBoard(None, Keys("gb"), "trk")
    st, raw = _status("c1", "g1", "executing")
    b.record(st, raw, now=100.0)
    assert b.due(now=100.0 + REPEAT_PERIOD / 2) == []
    assert b.due(now=100.0 + REPEAT_PERIOD) == [("c1", raw)]  # the same bytes again
    assert b.due(now=100.0 + 1.5 * REPEAT_PERIOD) == []  # not before another period
    end, raw_end = _status("c1", "g1", "succeeded")
    b.record(end, raw_end, now=110.0)
    assert b.snapshot(now=110.0) == [end.to_dict()]  # one entry per goal: its latest status
    assert b.due(now=110.0 + REPEAT_PERIOD) == [("c1", raw_end)]
    t = 110.0 + REPEAT_LINGER + REPEAT_PERIOD
    assert b.due(now=t) == []  # past the linger: no more repeats
    assert b.snapshot(robot="c1", goal_id="g1", now=t) == [end.to_dict()]  # still answered
    assert b.snapshot(robot="c2", now=t) == [] and b.snapshot(goal_id="g2", now=t) == []
    assert b.snapshot(now=110.0 + 601.0) == []  # past HISTORY_TIME: forgotten


def test_board_forgets_active_goals_it_no_longer_speaks_for_and_bounds_its_history() -> None:
    speaks = {"c1": True, "c2": True}
    b = GoalBoard(None, Keys("gb"), "trk", may_report=lambda r: speaks[r])
    for r in ("c1", "c2"):
        b.record(*_status(r, f"g-{r}", "executing"), now=0.0)
    speaks["c2"] = False  # handed over to another tracker
    assert [r for r, _ in b.due(now=REPEAT_PERIOD)] == ["c1"]
    assert [d["robot"] for d in b.snapshot(now=1.0)] == ["c1", "c2"]  # handed over: answered, not repeated
    for k in range(HISTORY_LEN + 10):
        b.record(*_status("c1", f"done-{k}", "succeeded"), now=1.0)
    goals = [d["goal_id"] for d in b.snapshot(now=1.0)]
    # the newest finished ones and c2's active goal (c1's, older than c1's finished ones, is superseded)
    assert len(goals) == HISTORY_LEN + 1 and "g-c2" in goals and "g-c1" not in goals
    assert "done-0" not in goals and f"done-{HISTORY_LEN + 9}" in goals


def _query(session, keys: Keys, tid: str, params: str = "") -> dict:
    replies = [r.ok for r in session.get(keys.goals(tid) + params, timeout=5.0) if r.ok is not None]
    assert len(replies) == 1, replies
    return json.loads(replies[0].payload.to_bytes())


@pytest.mark.slow
def test_query_tells_the_truth_and_a_missed_status_comes_back(procs) -> None:
    st = make_stack(procs, "gstat")
    st.start_router()
    keys = Keys("gstat")
    session = zenoh.open(build_config(connect=[st.endpoint], env={}))
    try:
        early = Recorder(session, keys.all("status"))
        st.start_sims(1)
        st.start_tracker("trk-g")
        start, goal = goals_for(1, dx=1.0)[0]
        msg = path_reference("cart1", "gs-1", start, goal)
        pub = session.declare_publisher(keys.reference("cart1"))
        wait_until(lambda: pub.matching_status.matching, 20, message="the tracker subscribed")
        start_together([msg], lead=0.3)  # after planning and the wait: t0 is not in the past on arrival
        pub.put(json.dumps(msg).encode())
        wait_until(lambda: any(s.data.get("state") == "executing" for s in early.samples), 20,
                   message="executing")
        doc = _query(session, keys, "trk-g")
        assert doc["tracker"] == "trk-g"
        assert [(g["goal_id"], g["state"]) for g in doc["goals"]] == [("gs-1", "executing")]
        for g in doc["goals"]:
            validate_schema("status", g)
        wait_until(lambda: any(s.data.get("state") in TERMINAL for s in early.samples), 60,
                   message="the goal ended")
        final = [s for s in early.samples if s.data.get("state") in TERMINAL][0]
        assert final.data["state"] == "succeeded"
        doc = _query(session, keys, "trk-g", "?robot=cart1")
        assert doc["goals"] == [final.data]  # the query says what the status said, field for field
        assert _query(session, keys, "trk-g", "?robot=cart9")["goals"] == []
        # a subscriber that was not there when the final status went out (a message it lost)
        late = Recorder(session, keys.all("status"))
        t_late = time.time()
        wait_until(lambda: late.samples, REPEAT_PERIOD + 3.0, message="the repeated final status")
        assert late.samples[0].data == final.data
        assert late.samples[0].t_rx - t_late <= REPEAT_PERIOD + 1.0
        # the early subscriber got repeats too: the same final status, never an older state after it
        after = [s.data["state"] for s in early.samples if s.t_rx > final.t_rx]
        assert after and set(after) == {"succeeded"}
        early.close()
        late.close()
    finally:
        session.close()
