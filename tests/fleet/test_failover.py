"""Two fleet trackers share four simulated carts: exclusive command, takeover, hand-over.

Real processes on loopback: a router (``python -m session.router``), ``refcart sim --robots 4`` and
``refcart tracker --fleet`` trackers; the test's own Zenoh session records every command with its
receive time.  The ``tracker`` field of every command shows who drove each cart.
"""

from __future__ import annotations

import json
import signal
import time

import pytest

from harness import ARTIFACTS, ROOT, Observer, wait_until
from harness.fleet import (
    Stack,
    assert_exclusive,
    goals_for,
    make_stack,
    path_reference,
    pose_error,
    runs,
    start_together,
    tracker_ids_splitting,
)
from tracker.fleet.claims import rendezvous_owner

pytestmark = [pytest.mark.system, pytest.mark.slow]

ROBOTS = [f"cart{i}" for i in range(1, 5)]
TAKEOVER_BOUND = 1.0  # [s] kill -> first command of the new owner (target of docs/deploy.md)
HANDOVER_GAP = 0.5  # [s] graceful hand-over: below the carts' command timeout, they never stop
FINAL_POS_TOL = 0.05  # [m] observed final position error (goal tolerance is 0.02 m)


def _record(name: str, data: dict) -> None:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    (ARTIFACTS / f"{name}.json").write_text(json.dumps(data, indent=2))
    print(name, json.dumps(data))


def _send_goals(obs: Observer, tag: str, dx: float = 2.0) -> tuple[dict, float, float]:
    goals, msgs = {}, {}
    duration = 0.0
    for robot, (start, goal) in zip(ROBOTS, goals_for(len(ROBOTS), dx), strict=True):
        msgs[robot] = msg = path_reference(robot, f"{tag}-{robot}", start, goal)
        duration = max(duration, msg["trajectory"]["duration"])
        goals[robot] = (msg["goal_id"], goal)
    t0 = start_together(list(msgs.values()))  # after planning: not in the past when they arrive
    for robot, msg in msgs.items():
        obs.send(robot, msg)
    return goals, t0, duration


def _wait_done(obs: Observer, goals: dict, timeout: float) -> dict[str, list[str]]:
    def done():
        return all(any(s in ("succeeded", "failed", "canceled", "preempted") for s in obs.states(r, g))
                   for r, (g, _) in goals.items())
    wait_until(done, timeout, message="every goal ended")
    return {r: obs.states(r, g) for r, (g, _) in goals.items()}


def _start(procs, prefix: str, trackers: list[str], *tracker_args: str) -> tuple[Stack, Observer]:
    st = make_stack(procs, prefix)
    st.start_router()
    obs = Observer(st.endpoint, prefix)
    st.start_sims(len(ROBOTS))
    for tid in trackers:
        st.start_tracker(tid, *tracker_args)
    wait_until(lambda: all(obs.get("pose", r) for r in ROBOTS), 20, message="poses of the 4 carts")
    return st, obs


def test_killed_tracker_is_taken_over(procs) -> None:
    a, b = tracker_ids_splitting(ROBOTS)
    st, obs = _start(procs, "fo1", [a, b])
    try:
        goals, t0, duration = _send_goals(obs, "kill")
        owner = {r: rendezvous_owner(r, [a, b]) for r in ROBOTS}
        victim = owner["cart1"]
        survivor = b if victim == a else a
        t_kill = t0 + 0.4 * duration
        time.sleep(max(0.0, t_kill - time.time()))
        t_kill = time.time()
        st.trackers[victim].kill()
        states = _wait_done(obs, goals, duration + 30)
        result = {"duration": duration, "t_kill_after_t0": t_kill - t0, "takeover": {}, "gap": {},
                  "final_error": {}, "states": states}
        for r in ROBOTS:
            assert states[r][0] == "accepted" and states[r][-1] == "succeeded", (r, states[r])
            assert states[r].count("accepted") == 1, (r, states[r])
            cmds = obs.get("cmd", r, since=t0 - 0.5)
            rs = runs(cmds)
            assert_exclusive(rs, r)
            if owner[r] == victim:
                assert [x[0] for x in rs] == [victim, survivor], (r, rs)
                # the stamp says when the victim made its last command; receive times lag under load
                last_by_victim = max(c.data["t"] for c in cmds if c.data["tracker"] == victim)
                assert last_by_victim <= t_kill + 0.05, "the killed tracker commanded after its death"
                assert any(c.data["t"] > t_kill for c in cmds), "positive control: commands after the kill"
                takeover = rs[1][1] - t_kill
                result["takeover"][r] = round(takeover, 4)
                result["gap"][r] = round(rs[1][1] - rs[0][2], 4)
                assert takeover <= TAKEOVER_BOUND, (r, takeover)
            else:
                assert [x[0] for x in rs] == [survivor], (r, rs)
            d, ang = pose_error(obs.last_pose(r), goals[r][1])
            result["final_error"][r] = [round(d, 4), round(ang, 4)]
            assert d <= FINAL_POS_TOL, (r, d)
        _record("failover_kill", result)
    finally:
        obs.close()


def test_join_then_graceful_leave_hands_over_without_overlap(procs) -> None:
    a, b = tracker_ids_splitting(ROBOTS)
    st, obs = _start(procs, "fo2", [a])
    try:
        goals, t0, duration = _send_goals(obs, "join", dx=3.0)
        wait_until(lambda: all(obs.get("cmd", r, since=t0) for r in ROBOTS), 10, message="commands from A")
        time.sleep(max(0.0, t0 + 0.2 * duration - time.time()))  # mid-goal
        t_join = time.time()
        st.start_tracker(b)  # joins mid-goal: catches the references up, then robots move to it
        moved = [r for r in ROBOTS if rendezvous_owner(r, [a, b]) == b]
        wait_until(lambda: all(obs.get("cmd", r, since=t_join) and
                               obs.get("cmd", r, since=t_join)[-1].data["tracker"] == b for r in moved),
                   30, message="robots handed over to the joining tracker")
        t_leave = time.time()
        assert t_leave < t0 + duration - 1.0, "goal too short for the test: the join came too late"
        st.trackers[b].stop(signal.SIGTERM)  # graceful: hands its robots back
        states = _wait_done(obs, goals, duration + 30)
        result = {"duration": duration, "join_after_t0": t_join - t0, "leave_after_t0": t_leave - t0,
                  "join_gap": {}, "leave_gap": {}, "states": states}
        for r in ROBOTS:
            # one account of the goal, whoever published each step
            assert states[r][0] == "accepted" and states[r][-1] == "succeeded", (r, states[r])
            assert "failed" not in states[r] and states[r].count("accepted") == 1, (r, states[r])
            rs = runs(obs.get("cmd", r, since=t0 - 0.5))
            assert_exclusive(rs, r)
            if r in moved:
                assert [x[0] for x in rs] == [a, b, a], (r, rs)
                result["join_gap"][r] = round(rs[1][1] - rs[0][2], 4)
                result["leave_gap"][r] = round(rs[2][1] - rs[1][2], 4)
                assert 0 < rs[1][1] - rs[0][2] <= HANDOVER_GAP, (r, rs)
                assert 0 < rs[2][1] - rs[1][2] <= HANDOVER_GAP, (r, rs)
            else:
                assert [x[0] for x in rs] == [a], (r, rs)
        _record("failover_join_leave", result)
    finally:
        obs.close()


LEASE_CONFIG = ROOT / "examples" / "zenoh" / "fleet-client.json5"  # 500 ms lease


def test_frozen_tracker_is_taken_over_after_its_lease_and_fences_itself(procs) -> None:
    """SIGSTOP: the process falls silent with its TCP connection open (as a host that hangs), so only
    the Zenoh lease reveals it.  On SIGCONT it must not command before it has re-claimed."""
    a, b = tracker_ids_splitting(ROBOTS)
    st, obs = _start(procs, "fo3", [a, b], "--zenoh-config", str(LEASE_CONFIG), "--stall-limit", "0.3")
    try:
        goals, t0, duration = _send_goals(obs, "freeze", dx=2.5)
        owner = {r: rendezvous_owner(r, [a, b]) for r in ROBOTS}
        victim = owner["cart1"]
        survivor = b if victim == a else a
        time.sleep(max(0.0, t0 + 0.25 * duration - time.time()))
        t_stop = time.time()
        st.trackers[victim].signal(signal.SIGSTOP)
        time.sleep(2.0)
        t_cont = time.time()
        st.trackers[victim].signal(signal.SIGCONT)
        states = _wait_done(obs, goals, duration + 30)
        result = {"duration": duration, "lease_ms": 500, "frozen_s": t_cont - t_stop, "takeover": {},
                  "runs": {}, "states": states}
        for r in ROBOTS:
            assert states[r][-1] == "succeeded", (r, states[r])
            rs = runs(obs.get("cmd", r, since=t0 - 0.5))
            result["runs"][r] = [(x[0], round(x[1] - t0, 3), round(x[2] - t0, 3), x[3]) for x in rs]
            assert_exclusive(rs, r)
            if owner[r] != victim:
                assert [x[0] for x in rs] == [survivor], (r, rs)
                continue
            # victim, survivor, and (after it rejoined) possibly the victim again: never interleaved
            assert [x[0] for x in rs][:2] == [victim, survivor] and len(rs) <= 3, (r, rs)
            assert rs[0][2] <= t_stop + 0.05
            takeover = rs[1][1] - t_stop
            result["takeover"][r] = round(takeover, 4)
            assert takeover <= TAKEOVER_BOUND, (r, takeover)
            if len(rs) == 3:  # handed back: strictly after the survivor stopped
                assert rs[2][1] > rs[1][2] and rs[2][1] > t_cont, (r, rs)
        _record("failover_freeze", result)
    finally:
        obs.close()
