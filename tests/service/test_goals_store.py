"""The goal log on its own (a real SQLite file): transitions, terminal states, listing, restart."""

from __future__ import annotations

from pathlib import Path

import pytest
from goal_rows import goal_row

from service.goals.store import GoalStore

pytestmark = pytest.mark.unit


def goal(i: int, robot: str = "r1", state: str = "accepted") -> dict:
    return goal_row(i, robot, state, mode="path")


def test_transitions_only_move_active_goals(tmp_path: Path):
    db = GoalStore(tmp_path / "g.sqlite3")
    db.insert(goal(1), '{"kind": "trajectory"}')
    assert db.get(goal(1)["id"])["state"] == "accepted"
    assert db.transition(goal(1)["id"], "executing")["state"] == "executing"
    db.set_progress(goal(1)["id"], {"fraction": 0.5, "distance_left": 1.0, "time_left": 2.0})
    row = db.transition(goal(1)["id"], "succeeded", None, "done")
    assert row["state"] == "succeeded" and row["finished_at"] is not None
    assert row["progress"]["fraction"] == 0.5
    # terminal is final: later (late or duplicated) status messages change nothing
    assert db.transition(goal(1)["id"], "failed", "POSE_STALE") is None
    db.set_progress(goal(1)["id"], {"fraction": 0.9, "distance_left": 0.1, "time_left": 0.1})
    assert db.get(goal(1)["id"])["state"] == "succeeded"
    assert db.get(goal(1)["id"])["progress"]["fraction"] == 0.5
    assert db.transition("f" * 32, "executing") is None
    assert db.reference(goal(1)["id"]) == '{"kind": "trajectory"}'


def test_list_filters_pagination_and_counts(tmp_path: Path):
    db = GoalStore(tmp_path / "g.sqlite3")
    for i in range(7):
        db.insert(goal(i, robot="a" if i % 2 else "b"), None)
    db.transition(goal(3)["id"], "canceled", "CANCELED")
    rows, total = db.list(limit=3)
    assert total == 7 and [r["id"] for r in rows] == [goal(i)["id"] for i in (6, 5, 4)]
    rows, total = db.list(robot="a", limit=2, offset=1)
    assert total == 3 and [r["id"] for r in rows] == [goal(3)["id"], goal(1)["id"]]
    rows, total = db.list(state="canceled")
    assert total == 1 and rows[0]["reason"] == "CANCELED"
    assert db.counts_by_state() == {"accepted": 6, "canceled": 1}
    assert db.active_for("a")["id"] == goal(5)["id"]
    assert sorted(db.robots()) == ["a", "b"]


def test_restart_aborts_active_goals_and_keeps_the_rest(tmp_path: Path):
    path = tmp_path / "g.sqlite3"
    db = GoalStore(path)
    db.insert(goal(1), None)
    db.insert(goal(2), None)
    db.transition(goal(2)["id"], "parking")
    db.insert(goal(3), None)
    db.transition(goal(3)["id"], "succeeded")
    db.close()
    db = GoalStore(path)
    assert db.abort_active("SERVICE_RESTART") == 2
    states = {r["id"]: (r["state"], r["reason"]) for r in db.list()[0]}
    assert states == {
        goal(1)["id"]: ("aborted", "SERVICE_RESTART"),
        goal(2)["id"]: ("aborted", "SERVICE_RESTART"),
        goal(3)["id"]: ("succeeded", None),
    }
    assert db.abort_active() == 0
    assert db.get(goal(1)["id"])["limits"] == {"v_max": 0.3}
