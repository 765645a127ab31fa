"""The chaos run's invariant checks catch what they are for (the positive controls of test_chaos)."""

from __future__ import annotations

import json
import math

import pytest

from bench import chaos_check as check

pytestmark = pytest.mark.unit

P = "chaos"


def _cmd(t: float, tracker: str, epoch: int | None = None, robot: str = "cart1") -> tuple:
    return (t, robot, {"t": t, "tracker": tracker, "v": 0.1, "omega": 0.0, "epoch": epoch})


def _pose(t: float, x: float, v: float = 0.0, robot: str = "cart1") -> tuple:
    return (t, robot, {"t": t, "x": x, "y": 0.0, "theta": 0.0, "v": v, "omega": 0.0})


def test_nan_and_undecodable_payloads_are_violations():
    ok = json.dumps({"t": 1.0, "x": 0.0}).encode()
    samples = [(1.0, f"{P}/cart1/pose", ok), (1.1, f"{P}/cart1/pose", b'{"t": 1.1, "x": NaN}'),
               (1.2, f"{P}/cart1/cmd", b'{"t": 1e999}'), (1.3, f"{P}/cart1/status", b"not json"),
               (1.4, f"{P}/alive/robot/cart1", b"")]
    msgs, bad = check.decode(samples, P)
    assert len(msgs["pose"]) == 1 and len(bad) == 3
    assert {b["key"] for b in bad} == {f"{P}/cart1/pose", f"{P}/cart1/cmd", f"{P}/cart1/status"}
    assert check._non_finite({"a": [1.0, {"b": math.inf}]}) == ".a[1].b"


def test_two_commanders_within_100_ms_unless_fenced():
    clean = [_cmd(0.00, "a"), _cmd(0.02, "a"), _cmd(0.20, "b"), _cmd(0.22, "b")]
    assert check.double_commands(clean) == ([], 0)
    double = [_cmd(0.00, "a"), _cmd(0.05, "b")]
    v, _ = check.double_commands(double)
    assert len(v) == 1 and v[0]["trackers"] == ["a", "b"]
    # a stale tracker's command with an older epoch is dropped by the robot: fenced, not a violation
    fenced = [_cmd(0.00, "b", epoch=5), _cmd(0.05, "a", epoch=3)]
    assert check.double_commands(fenced) == ([], 1)
    assert len(check.double_commands(fenced, fence=False)[0]) == 1


def test_motion_after_the_command_timeout():
    cmds = [_cmd(1.0, "a")]
    assert check.moving_without_command([_pose(1.5, 0.0, v=0.2), _pose(3.0, 0.0)], cmds) == []
    v = check.moving_without_command([_pose(1.7, 0.0, v=0.2)], cmds)
    assert len(v) == 1 and abs(v[0]["since_last_cmd"] - 0.7) < 1e-9
    # a command counts from its stamp, not its arrival (the cart times it out so, wire.stamps)
    late = [(1.3, "cart1", {"t": 1.0, "tracker": "a", "v": 0.1, "omega": 0.0})]
    assert len(check.moving_without_command([_pose(1.7, 0.0, v=0.2)], late)) == 1
    assert check.moving_without_command([_pose(1.55, 0.0, v=0.2)], late) == []
    assert len(check.stale_commands(late)) == 0
    assert len(check.stale_commands([(1.6, "cart1", {"t": 1.0, "tracker": "a"})])) == 1


def _at(t: float, robot: str, x: float, y: float) -> tuple:
    return (t, robot, {"t": t, "x": x, "y": y, "theta": 0.0, "v": 0.0, "omega": 0.0})


def test_footprints_overlapping_are_a_collision():
    apart = [_at(0.01 * k, r, 0.01 * k, y) for k in range(100) for r, y in (("cart1", 0.0), ("cart2", 0.6))]
    assert check.collisions(apart) == []
    # cart2 comes within 0.4 m of cart1 for 0.2 s: one episode, its closest distance
    near = [_at(0.01 * k, "cart1", 0.0, 0.0) for k in range(100)]
    near += [_at(0.01 * k, "cart2", 0.0, 0.4 if 40 <= k < 60 else 1.0) for k in range(100)]
    v = check.collisions(near)
    assert len(v) == 1 and v[0]["robots"] == ["cart1", "cart2"] and abs(v[0]["distance"] - 0.4) < 1e-9
    assert 0.15 < v[0]["duration"] < 0.25
    # a cart with no pose for longer than POSE_HOLD is nowhere (a sim down), not at its last pose
    gap = [_at(0.0, "cart1", 0.0, 0.0), _at(1.0, "cart1", 0.0, 0.0), _at(0.5, "cart2", 0.1, 0.0)]
    assert check.collisions(gap) == []


def test_least_clearance_is_the_closest_approach_of_any_pair():
    track = [_at(0.01 * k, "cart1", 0.0, 0.0) for k in range(100)]
    track += [_at(0.01 * k, "cart2", 0.0, 0.7 if k != 50 else 0.6) for k in range(100)]
    track += [_at(0.01 * k, "cart3", 5.0, 0.0) for k in range(100)]
    best = check.least_clearance(track)
    assert best["robots"] == ["cart1", "cart2"]
    assert abs(best["clearance"] - (0.6 - check.COLLISION_DISTANCE)) < 1e-9
    # overlapping footprints give a negative clearance; a lone cart gives none
    near = track + [_at(0.5, "cart4", 0.0, 0.3)]
    assert check.least_clearance(near)["clearance"] < 0
    assert check.least_clearance(track[:100]) is None


def _goal_cmd(t: float, goal: str | None, v: float = 0.2, epoch: int | None = None,
              tracker: str = "a") -> tuple:
    return (t, "cart1", {"t": t, "tracker": tracker, "goal_id": goal, "v": v, "omega": 0.0, "epoch": epoch})


def test_a_cancel_is_honoured_unless_the_goal_drives_on_after_the_outage():
    cancel = {"robot": "cart1", "goal": "g", "t_cont": 10.0}
    reaction = check.CANCEL_REACTION
    # the tracker resumes, drives g for a moment, then stops (goal_id None) and goes on idle
    honoured = [_goal_cmd(10.0 + 0.02 * k, "g") for k in range(int(reaction / 0.02))]
    honoured += [_goal_cmd(10.0 + reaction + 0.02 * k, None, v=0.0) for k in range(100)]
    assert check.cancels_honoured([cancel], honoured) == []
    # the lost cancel: g is driven on long after the tracker came back
    lost = [_goal_cmd(10.0 + 0.02 * k, "g") for k in range(int(2 * reaction / 0.02))]
    v = check.cancels_honoured([cancel], lost)
    assert len(v) == 1 and v[0]["goal"] == "g" and v[0]["last_after_cont"] > reaction
    # stopping commands of g (zero speed), and a stale tracker's fenced-off commands, are no motion
    assert check.cancels_honoured([cancel], [_goal_cmd(10.0 + reaction + 1, "g", v=0.0)]) == []
    fenced = [_goal_cmd(11.0, None, v=0.0, epoch=7, tracker="b"),
              _goal_cmd(10.0 + reaction + 1, "g", epoch=6)]
    assert check.cancels_honoured([cancel], fenced) == []


def test_outcomes_against_poses_and_log_against_truth():
    goal = {"id": "g", "robot": "cart1", "mode": "path", "state": "succeeded", "reason": None,
            "pose": [1.0, 0.0, 0.0], "tolerance": [0.01, 0.02], "finished_at": 10.0}
    assert check.outcomes_match_poses([goal], [_pose(9.9, 1.005)]) == []
    assert len(check.outcomes_match_poses([goal], [_pose(9.9, 0.5)])) == 1  # not where it succeeded
    assert len(check.outcomes_match_poses([goal], [])) == 1  # nothing recorded at its end
    assert len(check.outcomes_match_poses([{**goal, "state": "executing"}], [])) == 1  # never ended
    truth = {"g": {"state": "succeeded", "reason": None, "tracker": "a"}}
    assert check.log_equals_truth([goal], truth) == ([], {})
    bad, _ = check.log_equals_truth([{**goal, "state": "aborted", "reason": "SERVICE_RESTART"}], truth)
    assert len(bad) == 1
    assert check.log_equals_truth([goal], {}) == ([], {"succeeded": 1})
    # a YIELD goal keeps its label in the log where the tracker brings no reason; any other reason differs
    assert check.log_equals_truth([{**goal, "reason": "YIELD"}], truth) == ([], {})
    assert len(check.log_equals_truth([{**goal, "reason": "PREEMPTED"}], truth)[0]) == 1
    failed = {"g": {"state": "failed", "reason": "NO_PROGRESS", "tracker": "a"}}
    assert len(check.log_equals_truth([{**goal, "state": "failed", "reason": "YIELD"}], failed)[0]) == 1
