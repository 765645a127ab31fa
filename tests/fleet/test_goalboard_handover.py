"""A fleet hand-over keeps both trackers answering for the goal (tracker.goalboard, pure bookkeeping):
the tracker that took a goal over records its state without publishing it, the one that handed it over
answers with the newest status another tracker published of it, never repeated by itself."""

from __future__ import annotations

import time

import pytest

from tracker.goalboard import REPEAT_PERIOD, GoalBoard
from wire.keys import Keys
from wire.payloads import Status

pytestmark = pytest.mark.system


def _st(tracker: str, goal: str, state: str, t: float, robot: str = "c1",
        reason: str | None = None) -> Status:
    return Status(t=t, robot=robot, tracker=tracker, goal_id=goal, state=state, reason=reason)


def test_the_tracker_that_took_a_goal_over_answers_for_it_and_repeats_it() -> None:
    b = GoalBoard(None, Keys("gb"), "trkb")
    assert b.snapshot(now=0.0) == []  # before: the goal the wire says running is not on this board
    st = b.record_state("c1", "g1", "executing", t=50.0)
    assert st.tracker == "trkb" and b.snapshot(now=0.0) == [st.to_dict()]
    assert b.due(now=time.monotonic() + REPEAT_PERIOD) == [("c1", st.encode())]  # its repeats publish it


def test_the_tracker_that_handed_a_goal_over_answers_with_the_newest_status_seen() -> None:
    a = GoalBoard(None, Keys("gb"), "trka", may_report=lambda _r: False)  # c1 handed over to trkb
    mine = _st("trka", "g1", "executing", 10.0)
    a.record(mine, mine.encode(), now=0.0)
    assert a.snapshot(now=1.0) == [mine.to_dict()]  # still answered while nothing newer is known
    stranger = _st("trkb", "g9", "succeeded", 11.0, robot="c7")
    assert not a.observe(stranger, stranger.encode(), now=1.0)  # a robot this board never recorded
    older = _st("trkb", "g1", "executing", 9.0)
    assert not a.observe(older, older.encode(), now=1.0)
    done = _st("trkb", "g1", "succeeded", 12.0)
    assert a.observe(done, done.encode(), now=1.0)
    assert a.snapshot(now=2.0) == [done.to_dict()]  # the sender named: trkb
    assert a.due(now=2.0 + REPEAT_PERIOD) == []  # another tracker's status is not repeated here
    own = _st("trka", "g1", "failed", 13.0)
    assert not a.observe(own, own.encode(), now=2.0)  # its own statuses are recorded, not observed


def test_an_older_active_goal_of_a_robot_is_superseded_by_a_newer_one() -> None:
    a = GoalBoard(None, Keys("gb"), "trka")
    g1 = _st("trka", "g1", "executing", 10.0)
    a.record(g1, g1.encode(), now=0.0)
    g2 = _st("trkb", "g2", "executing", 12.0)  # trkb preempted g1 with g2: trka did not see g1 end
    assert a.observe(g2, g2.encode(), now=1.0)
    assert a.snapshot(now=1.0) == [g2.to_dict()]
    end = _st("trkb", "g1", "preempted", 11.5, reason="PREEMPTED")
    assert a.observe(end, end.encode(), now=1.0)
    assert {d["goal_id"]: d["state"] for d in a.snapshot(now=1.0)} == {"g1": "preempted", "g2": "executing"}
