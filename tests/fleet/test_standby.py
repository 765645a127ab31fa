"""Owner and one standby: with K = 3 fleet trackers each keeps hot only the carts it ranks first or
second for, and when owner and standby of a cart both die the third catches up from the reference it
retained and drives the same goal on.

Real processes on loopback (router, ``refcart sim --robots 12``, three ``refcart tracker --fleet``); the
carts evaluated by each tracker are the ``active`` count of its own stats (``P/tracker/<id>/stats``).
"""

from __future__ import annotations

import json
import signal
import threading
import time

import pytest

from harness import Observer, wait_until
from harness.fleet import make_stack
from robots.sim import default_poses
from tracker.fleet.claims import rendezvous_ranking
from tracker.fleet.standby import HotSet

pytestmark = [pytest.mark.system, pytest.mark.slow]

N = 12
ROBOTS = [f"cart{i}" for i in range(1, N + 1)]
TRACKERS = ["sb-a", "sb-b", "sb-c"]


def test_hot_set_is_the_top_two() -> None:
    hs = HotSet("a")
    assert all(hs.is_hot(r) for r in ROBOTS)  # alone: everything
    assert hs.set_live(["a", "b"]) and not hs.set_live(["b", "a"])
    assert all(hs.is_hot(r) for r in ROBOTS)  # two: both keep everything hot
    hs.set_live(["a", "b", "c"])
    robots = [f"r{i}" for i in range(3000)]
    hot = [r for r in robots if hs.is_hot(r)]
    assert hot == [r for r in robots if "a" in rendezvous_ranking(r, ["a", "b", "c"], 2)]
    assert 1800 <= len(hot) <= 2200  # 2N/K
    assert hs.rank(hot[0]) in (1, 2)


def _park(robot: str, start) -> dict:
    return {"type": "reference", "goal_id": f"sb-{robot}", "robot": robot, "mode": "park", "t0": time.time(),
            "goal": [float(start[0] + 0.3), float(start[1]), 0.0], "tolerance": [1e-4, 1e-4], "law": None,
            "trajectory": None, "park": None, "d": None}


def test_each_tracker_evaluates_its_share_and_the_third_catches_up(procs) -> None:
    st = make_stack(procs, "sby")
    st.start_router()
    obs = Observer(st.endpoint, "sby")
    stats: dict[str, dict] = {}
    lock = threading.Lock()

    def on_stats(s) -> None:
        d = json.loads(s.payload.to_bytes())
        with lock:
            stats[d["tracker"]] = d

    sub = obs.session.declare_subscriber(obs.keys.all_stats(), on_stats)
    try:
        st.start_sims(N)
        for tid in TRACKERS:
            st.start_tracker(tid, "--no-progress-timeout", "600", wait=False)
        for tid in TRACKERS:
            st.trackers[tid].wait_ready(f"tracker {tid} at")
        wait_until(lambda: all(obs.get("pose", r) for r in ROBOTS), 30, message="poses of every cart")
        t_sent = time.time()
        for robot, start in zip(ROBOTS, default_poses(N), strict=True):
            obs.send(robot, _park(robot, start))
        ranking = {r: rendezvous_ranking(r, TRACKERS) for r in ROBOTS}
        want = {t: sum(1 for r in ROBOTS if t in ranking[r][:2]) for t in TRACKERS}

        def evaluated() -> dict:
            with lock:
                return {t: stats.get(t, {}).get("active") for t in TRACKERS}

        wait_until(lambda: evaluated() == want, 30, 0.2, lambda: f"evaluated {evaluated()} != {want}")
        assert sum(want.values()) == 2 * N and max(want.values()) < N  # 2N in all, less than N each
        wait_until(lambda: all(obs.get("cmd", r) and obs.get("cmd", r)[-1].data["tracker"] == ranking[r][0]
                               for r in ROBOTS), 30, 0.1, "every cart driven by its owner")
        # kill the owner and the standby of one cart: the third (which had it cold) takes it, with a
        # reference whose t0 is further back than a new goal may start (ref_past_max, 5 s)
        time.sleep(max(0.0, t_sent + 6.0 - time.time()))
        robot = ROBOTS[0]
        owner, standby, third = ranking[robot]
        t_kill = time.time()
        for tid in (owner, standby):
            st.trackers[tid].signal(signal.SIGKILL)

        def third_drives() -> list:
            return [c for c in obs.get("cmd", robot, since=t_kill) if c.data["tracker"] == third]

        wait_until(third_drives, 10, 0.05, f"{third} drives {robot}")
        first = third_drives()[0]
        assert first.data["goal_id"] == f"sb-{robot}" and first.t_rx - t_kill < 2.0, first
        wait_until(lambda: evaluated()[third] == N, 10, 0.2, lambda: f"{third} evaluates all: {evaluated()}")
        assert not any(s in ("failed", "aborted") for s in obs.states(robot, f"sb-{robot}")), obs.states(
            robot, f"sb-{robot}")
    finally:
        sub.undeclare()
        obs.close()
