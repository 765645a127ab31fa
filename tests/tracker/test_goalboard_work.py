"""The goal board's steps do work proportional to what changed, not to every goal it holds.

Counted, not timed: :attr:`tracker.goalboard.GoalBoard.examined` is the number of entries a step looked
at.  A board holding ten thousand recorded goals (a thousand kept as history, the rest forgotten) and a
few active ones examines only the few at each step; the repeats it hands out are the same as before.
"""

from __future__ import annotations

import pytest

from tracker.goalboard import DUE_SCAN_PERIOD, HISTORY_LEN, REPEAT_LINGER, REPEAT_PERIOD, GoalBoard
from wire.keys import Keys
from wire.payloads import Status

pytestmark = pytest.mark.unit

FINISHED = 10_000  # [-] goals recorded and finished long before the steps counted
ACTIVE = 5  # [-] goals running during the steps


def _rec(b: GoalBoard, robot: str, goal: str, state: str, now: float) -> bytes:
    st = Status(t=now, robot=robot, tracker="trk", goal_id=goal, state=state)
    raw = st.encode()
    b.record(st, raw, now=now)
    return raw


def _board() -> tuple[GoalBoard, float]:
    b = GoalBoard(None, Keys("gw"), "trk")
    for k in range(FINISHED):  # each goal runs and ends; 200 robots
        _rec(b, f"c{k % 200}", f"old-{k}", "executing", float(k) * 1e-3)
        _rec(b, f"c{k % 200}", f"old-{k}", "succeeded", float(k) * 1e-3)
    t = FINISHED * 1e-3 + REPEAT_LINGER + REPEAT_PERIOD  # every finished goal past its linger
    b.due(now=t)  # the lingering repeats are over
    return b, t + DUE_SCAN_PERIOD


def test_idle_finished_goals_cost_a_step_nothing() -> None:
    b, t = _board()
    assert len(b) == HISTORY_LEN  # the history kept, the rest forgotten
    raws = {_rec(b, f"a{j}", f"live-{j}", "executing", t) for j in range(ACTIVE)}
    before = b.examined
    steps, repeats = 0, []
    now = t
    while now < t + 10 * REPEAT_PERIOD:  # a step every control tick for 20 s
        now += 0.02
        repeats += b.due(now=now)
        steps += 1
    work = b.examined - before
    # positive control: the active goals are repeated every period, byte for byte
    assert {raw for _, raw in repeats} == raws
    assert ACTIVE * 8 <= len(repeats) <= ACTIVE * 10  # every period, a scan (0.25 s) late at most
    # each repeat examined once (and the stale heap items of the records): not 1000 goals per scan
    assert work <= 2 * len(repeats) + ACTIVE, (work, steps)
    # a record (and its pruning) examines a few entries, not the history
    before = b.examined
    for k in range(100):
        _rec(b, "c1", f"new-{k}", "succeeded", now)
    assert b.examined - before <= 3 * 100
    assert len(b) == HISTORY_LEN + ACTIVE


def test_observe_and_a_narrowed_query_look_at_one_robot() -> None:
    b, t = _board()
    other = Status(t=t + 1e6, robot="c7", tracker="trkb", goal_id="old-9807", state="failed")
    assert b.observe(other, other.encode(), now=t)  # a robot on the board: kept
    stranger = Status(t=t, robot="zz", tracker="trkb", goal_id="g", state="failed")
    assert not b.observe(stranger, stranger.encode(), now=t)
    mine = b.snapshot(robot="c7", now=t)
    kept = [k for k in range(FINISHED - HISTORY_LEN, FINISHED) if k % 200 == 7]
    assert [d["robot"] for d in mine] == ["c7"] * len(kept) and len(kept) >= 5
    assert mine[-1] == other.to_dict()  # in the order of the last change
    assert {d["goal_id"] for d in mine} == {d["goal_id"] for d in b.snapshot(now=t) if d["robot"] == "c7"}


def test_the_whole_board_is_encoded_once_per_change(monkeypatch):
    import json
    import types

    import tracker.goalboard as gb

    b = GoalBoard(None, Keys("gw"), "trk")
    for k in range(HISTORY_LEN + 100):  # on the real clock: the history kept
        st = Status(t=float(k), robot=f"c{k % 200}", tracker="trk", goal_id=f"old-{k}", state="succeeded")
        b.record(st, st.encode())
    first = b.answer()
    assert json.loads(first) == b.snapshot() and len(json.loads(first)) == HISTORY_LEN
    encoded = []
    monkeypatch.setattr(gb, "json", types.SimpleNamespace(
        dumps=lambda obj: (encoded.append(len(obj)), json.dumps(obj))[1]))
    for _ in range(20):  # queries of an unchanged board: no encoding
        assert b.answer() == first
    assert not encoded
    st = Status(t=1e6, robot="c1", tracker="trk", goal_id="newer", state="executing")
    b.record(st, st.encode())
    again = b.answer()
    assert encoded == [HISTORY_LEN + 1]  # a change: the board encoded once more
    assert json.loads(again)[-1]["goal_id"] == "newer" and b.answer() == again
    assert json.loads(b.answer(robot="c1")) == b.snapshot(robot="c1")  # a narrowed one: its own
