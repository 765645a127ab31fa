"""A fleet tracker frozen past its lease re-syncs before it claims again: it never drives the goal it held
when it froze once the fleet has moved on, and continues the robot's current goal instead.

Real processes on loopback: a router, ``refcart sim --robots 2`` and two ``refcart tracker --fleet``
trackers with a 500 ms Zenoh lease.  The owner of cart1 is SIGSTOPped mid-goal; the other tracker takes
cart1 over and, during the outage, is given a new goal for it (which preempts the old one).  On SIGCONT the
frozen tracker (cart1's desired owner) takes cart1 back: it must continue the new goal and never command the
stale one.  The test's own session records every command, status and pose.
"""

from __future__ import annotations

import json
import signal
import time

import pytest

from harness import ARTIFACTS, ROOT, Observer, wait_until
from harness.fleet import (
    assert_exclusive,
    goals_for,
    make_stack,
    path_reference,
    pose_error,
    runs,
    tracker_ids_splitting,
)
from tracker.fleet.claims import rendezvous_owner

pytestmark = [pytest.mark.system, pytest.mark.slow]

ROBOTS = ["cart1", "cart2"]
LEASE_CONFIG = ROOT / "examples" / "zenoh" / "fleet-client.json5"  # 500 ms lease
STALL_LIMIT = 0.3  # [s] below the lease
FINAL_POS_TOL = 0.05  # [m] observed final position error (goal tolerance is 0.02 m)
TERMINAL = ("succeeded", "failed", "canceled", "preempted")


def _cmds(obs: Observer, robot: str, tracker: str, goal_id: str, since: float) -> list:
    """Commands of ``tracker`` for ``goal_id`` on ``robot`` computed (stamp ``t``) after ``since``."""
    return [c for c in obs.get("cmd", robot) if c.data["tracker"] == tracker
            and c.data.get("goal_id") == goal_id and c.data["t"] > since]


def test_frozen_owner_continues_the_goal_given_meanwhile_never_the_stale_one(procs) -> None:
    a, b = tracker_ids_splitting(ROBOTS)
    owner = {r: rendezvous_owner(r, [a, b]) for r in ROBOTS}
    victim = owner["cart1"]
    survivor = b if victim == a else a
    st = make_stack(procs, "rs1")
    st.start_router()
    obs = Observer(st.endpoint, "rs1")
    try:
        st.start_sims(len(ROBOTS))
        for tid in (a, b):
            st.start_tracker(tid, "--zenoh-config", str(LEASE_CONFIG), "--stall-limit", str(STALL_LIMIT))
        wait_until(lambda: all(obs.get("pose", r) for r in ROBOTS), 20, message="poses of the carts")
        (start, goal1), _ = goals_for(len(ROBOTS), dx=3.0)
        old = path_reference("cart1", "stale-cart1", start, goal1, t0=time.time() + 0.5)
        obs.send("cart1", old)
        wait_until(lambda: _cmds(obs, "cart1", victim, old["goal_id"], 0.0), 20,
                   message="the owner drives the first goal")
        t_stop = time.time()
        st.trackers[victim].signal(signal.SIGSTOP)
        wait_until(lambda: [c for c in obs.get("cmd", "cart1", since=t_stop)
                            if c.data["tracker"] == survivor], 10,
                   message="the other tracker took cart1 over after the lease")
        # a new goal during the outage, from where cart1 stands back to near its start
        here = obs.last_pose("cart1")
        goal2 = (float(start[0]) + 0.3, float(start[1]) - 0.6, 0.0)
        new = path_reference("cart1", "new-cart1", (here["x"], here["y"], here["theta"]), goal2)
        obs.send("cart1", new)
        wait_until(lambda: _cmds(obs, "cart1", survivor, new["goal_id"], 0.0), 10,
                   message="the other tracker drives the new goal")
        wait_until(lambda: "preempted" in obs.states("cart1", old["goal_id"]), 10,
                   message="the first goal preempted by the new one")
        t_cont = time.time()
        st.trackers[victim].signal(signal.SIGCONT)
        duration = new["trajectory"]["duration"]
        wait_until(lambda: any(s in TERMINAL for s in obs.states("cart1", new["goal_id"])), duration + 30,
                   message="the new goal ended")
        states_new = obs.states("cart1", new["goal_id"])
        stale = _cmds(obs, "cart1", victim, old["goal_id"], t_cont)
        back = _cmds(obs, "cart1", victim, new["goal_id"], t_cont)
        stale_status = [s.data for s in obs.get("status", "cart1", since=t_cont)
                        if s.data.get("goal_id") == old["goal_id"] and s.data["tracker"] == victim]
        rs = runs(obs.get("cmd", "cart1", since=t_stop - 0.5))
        d, ang = pose_error(obs.last_pose("cart1"), goal2)
        result = {"victim": victim, "frozen_s": round(t_cont - t_stop, 3), "new_duration": duration,
                  "states_new": states_new, "states_old": obs.states("cart1", old["goal_id"]),
                  "stale_cmds_after_cont": len(stale), "new_cmds_by_victim": len(back),
                  "runs": [(x[0], round(x[1] - t_stop, 3), round(x[2] - t_stop, 3), x[3]) for x in rs],
                  "final_error": [round(d, 4), round(ang, 4)],
                  "resynced": "re-synced with the fleet" in st.trackers[victim].text()}
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        (ARTIFACTS / "resync_frozen_owner.json").write_text(json.dumps(result, indent=2))
        print("resync_frozen_owner", json.dumps(result))
        assert not stale, f"the resumed tracker drove the stale goal: {len(stale)} command(s), {result}"
        assert not stale_status, f"the resumed tracker spoke for the stale goal: {stale_status}"
        assert states_new[-1] == "succeeded", result
        assert d <= FINAL_POS_TOL, result
        # positive control: the frozen tracker did take cart1 back, and continued the new goal
        assert back, f"the resumed tracker never drove the current goal: {result}"
        assert_exclusive(rs, "cart1")
        assert [x[0] for x in rs][:2] == [victim, survivor] and rs[-1][0] == victim, result
    finally:
        obs.close()
