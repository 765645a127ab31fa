"""The fleet's word a member adopts when it re-syncs (``tracker.fleet.resync``): which reference is newer,
which goals ended elsewhere, and what a malformed answer does (nothing)."""

from __future__ import annotations

import json

import pytest

from tracker.fleet.resync import (
    MAX_BOARD_GOALS,
    Reply,
    end_marker,
    merge,
    newest,
    parse_board,
    parse_end_marker,
    parse_reply,
)
from wire.payloads import Cancel, Reference, Status

pytestmark = pytest.mark.unit

T = 1_800_000_000.0  # [s] UNIX time of the first goal


def _ref(goal_id: str, t0: float, rev: int = 0, robot: str = "cart1") -> Reference:
    return Reference(goal_id=goal_id, robot=robot, mode="point", t0=t0, goal=(1.0, 0.0, 0.0), rev=rev)


def _status(goal_id: str, state: str, t: float, tracker: str = "trkb", robot: str = "cart1") -> Status:
    return Status(t=t, robot=robot, tracker=tracker, goal_id=goal_id, state=state)


def test_newer_is_the_higher_revision_of_a_goal_then_the_later_goal() -> None:
    a0, a1 = _ref("a", T), _ref("a", T - 5.0, rev=1)  # a revision may start earlier: rev decides
    b = _ref("b", T + 1.0)
    assert newest([a0, a1]) is a1 and newest([a1, a0]) is a1
    assert newest([a0, b]) is b and newest([b, a1, a0]) is b
    assert newest([_ref("z", T), _ref("y", T)]).goal_id == "z"  # a tie: the same choice everywhere
    assert newest([]) is None


def test_the_fleet_newer_goal_replaces_the_stale_local_one() -> None:
    stale, new = _ref("stale", T), _ref("new", T + 3.0)
    views = merge([Reply("cart1", new, ("new", "executing"))], [_status("stale", "preempted", T + 3.0)],
                  {"cart1": stale.encode()}, {"cart1": ("stale", "executing")})
    v = views["cart1"]
    assert v.current == new and not v.local and v.raw is not None
    assert Reference.decode(v.raw) == new
    assert v.status == ("new", "executing") and v.ended == {"stale": "preempted"}


def test_a_goal_ended_elsewhere_is_never_current_even_if_newest() -> None:
    stale, done = _ref("stale", T), _ref("done", T + 3.0)
    boards = [_status("stale", "preempted", T + 3.0), _status("done", "succeeded", T + 9.0),
              _status("done", "executing", T + 3.0), _status("other", "succeeded", T, robot="cart2")]
    # a member that missed the end of "done" still answers it as running: the boards' word wins
    views = merge([Reply("cart1", done, ("done", "executing"))], boards, {"cart1": stale.encode()},
                  {"cart1": ("stale", "executing")})
    assert views["cart1"].current is None
    assert views["cart1"].ended == {"stale": "preempted", "done": "succeeded"}
    assert views["cart1"].status == ("stale", "preempted")  # the wire's last word corrected
    assert set(views["cart1"].final) == {"stale", "done"} and views["cart2"].ended == {"other": "succeeded"}
    # positive control: without the boards the stale goal would be current
    assert merge([], [], {"cart1": stale.encode()}, {})["cart1"].current == stale


def test_what_the_member_holds_wins_when_it_is_newer() -> None:
    mine, theirs = _ref("g", T, rev=2), _ref("g", T, rev=1)
    v = merge([Reply("cart1", theirs, ("g", "parking"))], [], {"cart1": mine.encode()},
              {"cart1": ("g", "executing")})
    assert v["cart1"].current == mine and v["cart1"].local
    assert v["cart1"].status == ("g", "parking")  # the most advanced state known of that goal
    later = _ref("later", T + 10.0)
    v = merge([Reply("cart1", theirs)], [], {"cart1": later.encode()}, {})
    assert v["cart1"].current == later and v["cart1"].local
    # a cancel retained is no candidate; a reply for another robot is not mixed in
    cancel = Cancel(goal_id="g", t=T + 20.0).encode()
    v = merge([Reply("cart1", theirs), Reply("cart2", _ref("c2", T + 30.0, robot="cart2"))], [],
              {"cart1": cancel}, {})
    assert v["cart1"].current == theirs and v["cart2"].current.goal_id == "c2"


def test_malformed_answers_are_void() -> None:
    good = {"tracker": "trkb", "received": T, "message": _ref("g", T).to_dict(), "status": ["g", "executing"]}
    assert parse_reply("cart1", good).message.goal_id == "g"
    assert parse_reply("cart1", {**good, "status": ["g", "bogus"]}).status is None
    for bad in ("not a dict", [], {**good, "message": None},
                {**good, "message": {**good["message"], "t0": "x"}},
                {**good, "message": Cancel(goal_id="g", t=T).to_dict()}):
        assert parse_reply("cart1", bad) is None, bad
    assert parse_reply("cart2", good) is None  # another robot's reference
    st = _status("g", "succeeded", T).to_dict()
    doc = {"t": T, "tracker": "trkb", "goals": [st, {"state": "succeeded"}, 7]}
    assert parse_board(json.dumps(doc).encode()) == ("trkb", [Status.from_dict(st)])
    for bad in (b"{", b"[]", json.dumps({"tracker": 3, "goals": []}).encode(),
                json.dumps({"tracker": "t", "goals": {}}).encode()):
        assert parse_board(bad) is None
    many = {"t": T, "tracker": "trkb", "goals": [st] * (MAX_BOARD_GOALS + 5)}
    assert len(parse_board(json.dumps(many).encode())[1]) == MAX_BOARD_GOALS


def test_end_marker_round_trips_and_nothing_else_is_one() -> None:
    assert parse_end_marker(json.loads(end_marker("trk-a", 3))) == ("trk-a", 3)
    ref = {"tracker": "trk-a", "received": T, "message": _ref("g", T).to_dict(), "status": None}
    for other in (ref, {}, "nope", {"tracker": "t", "end": 1, "sent": 0}, {"tracker": "t", "end": True},
                  {"tracker": "t", "end": True, "sent": -1}, {"tracker": "t", "end": True, "sent": True}):
        assert parse_end_marker(other) is None, other
    assert parse_reply("trk-a", json.loads(end_marker("trk-a", 0))) is None  # never taken for a reference
