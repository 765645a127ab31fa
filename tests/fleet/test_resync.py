"""A fleet tracker frozen past its lease re-syncs before it claims again: it never drives the goal it held
when it froze once the fleet has moved on, and continues the robot's current goal instead.

Real processes on loopback: a router, ``refcart sim --robots 2`` and two ``refcart tracker --fleet``
trackers with a 500 ms Zenoh lease.  The owner of cart1 is SIGSTOPped mid-goal; the other tracker takes
cart1 over and, during the outage, is given a new goal for it (which preempts the old one).  On SIGCONT the
frozen tracker (cart1's desired owner) takes cart1 back.  While the new goal still runs, it must continue
it and never command the stale one; when the new goal already succeeded, it must leave cart1 where it
stands.  The test's own session records every command, status, telemetry and pose.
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
    start_together,
    tracker_ids_splitting,
)
from tracker.fleet.claims import rendezvous_owner

pytestmark = [pytest.mark.system, pytest.mark.slow]

ROBOTS = ["cart1", "cart2"]
LEASE_CONFIG = ROOT / "examples" / "zenoh" / "fleet-client.json5"  # 500 ms lease
STALL_LIMIT = 0.3  # [s] below the lease
FINAL_POS_TOL = 0.05  # [m] observed final position error (goal tolerance is 0.02 m)
TERMINAL = ("succeeded", "failed", "canceled", "preempted")
#: idle telemetry samples (1 Hz) of the frozen tracker after SIGCONT: it has owned cart1 for 2 s or more
IDLE_TELEMETRY_SEEN = 3


def _cmds(obs: Observer, robot: str, tracker: str, goal_id: str, since: float) -> list:
    """Commands of ``tracker`` for ``goal_id`` on ``robot`` computed (stamp ``t``) after ``since``."""
    return [c for c in obs.get("cmd", robot) if c.data["tracker"] == tracker
            and c.data.get("goal_id") == goal_id and c.data["t"] > since]


def _ended(obs: Observer, robot: str, goal_id: str) -> bool:
    return any(s in TERMINAL for s in obs.states(robot, goal_id))


class _Outage:
    """cart1's owner frozen mid-goal past its lease, a new goal given to cart1 meanwhile (taken by the
    other tracker); :meth:`resume` sends SIGCONT."""

    def __init__(self, procs, prefix: str):
        a, b = tracker_ids_splitting(ROBOTS)
        self.victim = rendezvous_owner("cart1", [a, b])
        self.survivor = b if self.victim == a else a
        self.st = make_stack(procs, prefix)
        self.st.start_router()
        self.obs = Observer(self.st.endpoint, prefix)

    def freeze_and_post(self, wait_new_end: bool) -> None:
        st, obs, victim, survivor = self.st, self.obs, self.victim, self.survivor
        st.start_sims(len(ROBOTS))
        for tid in sorted((victim, survivor)):
            st.start_tracker(tid, "--zenoh-config", str(LEASE_CONFIG), "--stall-limit", str(STALL_LIMIT))
        wait_until(lambda: all(obs.get("pose", r) for r in ROBOTS), 20, message="poses of the carts")
        (start, goal1), _ = goals_for(len(ROBOTS), dx=3.0)
        self.old = path_reference("cart1", "stale-cart1", start, goal1)
        start_together([self.old])  # after planning: t0 is not in the past when it arrives
        obs.send("cart1", self.old)
        wait_until(lambda: _cmds(obs, "cart1", victim, self.old["goal_id"], 0.0), 20,
                   message="the owner drives the first goal")
        self.t_stop = time.time()
        st.trackers[victim].signal(signal.SIGSTOP)
        wait_until(lambda: [c for c in obs.get("cmd", "cart1", since=self.t_stop)
                            if c.data["tracker"] == survivor], 10,
                   message="the other tracker took cart1 over after the lease")
        # a new goal during the outage, from where cart1 stands to near its start
        here = obs.last_pose("cart1")
        self.goal2 = (float(start[0]) + 0.3, float(start[1]) - 0.6, 0.0)
        self.new = path_reference("cart1", "new-cart1", (here["x"], here["y"], here["theta"]), self.goal2)
        obs.send("cart1", self.new)
        wait_until(lambda: _cmds(obs, "cart1", survivor, self.new["goal_id"], 0.0), 10,
                   message="the other tracker drives the new goal")
        wait_until(lambda: "preempted" in obs.states("cart1", self.old["goal_id"]), 10,
                   message="the first goal preempted by the new one")
        if wait_new_end:
            wait_until(lambda: _ended(obs, "cart1", self.new["goal_id"]),
                       self.new["trajectory"]["duration"] + 30, message="the new goal ended (outage)")

    def resume(self) -> None:
        self.t_cont = time.time()
        self.st.trackers[self.victim].signal(signal.SIGCONT)

    def stale(self) -> list:
        """The frozen tracker's commands of the stale goal since SIGCONT."""
        return _cmds(self.obs, "cart1", self.victim, self.old["goal_id"], self.t_cont)

    def stale_status(self) -> list[dict]:
        """The frozen tracker's statuses of the stale goal stamped since SIGCONT (one stamped before the
        freeze may still arrive after SIGCONT: it left the frozen process late, it was not said after it)."""
        return [s.data for s in self.obs.get("status", "cart1", since=self.t_cont)
                if s.data.get("goal_id") == self.old["goal_id"] and s.data["tracker"] == self.victim
                and float(s.data.get("t", s.t_rx)) >= self.t_cont]

    def record(self, name: str, **extra) -> dict:
        obs = self.obs
        rs = runs(obs.get("cmd", "cart1", since=self.t_stop - 0.5))
        d, ang = pose_error(obs.last_pose("cart1"), self.goal2)
        result = {"victim": self.victim, "frozen_s": round(self.t_cont - self.t_stop, 3),
                  "new_duration": self.new["trajectory"]["duration"],
                  "states_new": obs.states("cart1", self.new["goal_id"]),
                  "states_old": obs.states("cart1", self.old["goal_id"]),
                  "stale_cmds_after_cont": len(self.stale()), "stale_status_after_cont": self.stale_status(),
                  "runs": [(x[0], round(x[1] - self.t_stop, 3), round(x[2] - self.t_stop, 3), x[3])
                           for x in rs],
                  "final_error": [round(d, 4), round(ang, 4)],
                  "resynced": "re-synced with the fleet" in self.st.trackers[self.victim].text(), **extra}
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        (ARTIFACTS / f"{name}.json").write_text(json.dumps(result, indent=2))
        print(name, json.dumps(result))
        result["_runs"] = rs
        result["_d"] = d
        return result


def test_frozen_owner_continues_the_goal_given_meanwhile_never_the_stale_one(procs) -> None:
    o = _Outage(procs, "rs1")
    try:
        o.freeze_and_post(wait_new_end=False)
        o.resume()
        # until the new goal ends, or the frozen tracker drives the stale one (the failure, seen at once)
        wait_until(lambda: _ended(o.obs, "cart1", o.new["goal_id"]) or o.stale(),
                   o.new["trajectory"]["duration"] + 30, message="the new goal ended")
        back = _cmds(o.obs, "cart1", o.victim, o.new["goal_id"], o.t_cont)
        result = o.record("resync_frozen_owner_running", new_cmds_by_victim=len(back))
        assert not o.stale(), f"the resumed tracker drove the stale goal: {result}"
        assert not o.stale_status(), f"the resumed tracker spoke for the stale goal: {result}"
        assert result["states_new"][-1] == "succeeded", result
        assert result["_d"] <= FINAL_POS_TOL, result
        # positive control: the frozen tracker did take cart1 back, and continued the new goal
        assert back, f"the resumed tracker never drove the current goal: {result}"
        rs = result["_runs"]
        assert_exclusive(rs, "cart1")
        assert [x[0] for x in rs][:2] == [o.victim, o.survivor] and rs[-1][0] == o.victim, result
    finally:
        o.obs.close()


def test_frozen_owner_leaves_alone_a_robot_whose_goals_all_ended_meanwhile(procs) -> None:
    o = _Outage(procs, "rs2")
    try:
        o.freeze_and_post(wait_new_end=True)
        assert o.obs.states("cart1", o.new["goal_id"])[-1] == "succeeded"
        o.resume()

        def spoken() -> list:  # the frozen tracker speaks for cart1 again: it owns it (idle telemetry 1 Hz)
            return [t for t in o.obs.get("telemetry", "cart1", since=o.t_cont)
                    if t.data["tracker"] == o.victim]

        # positive control: it has owned cart1 for a few seconds, or it drove the stale goal (the failure)
        wait_until(lambda: len(spoken()) >= IDLE_TELEMETRY_SEEN or o.stale(), 30,
                   message="the frozen tracker owning cart1 again")
        result = o.record("resync_frozen_owner_ended", telemetry=[(t.data["goal_id"], t.data["state"])
                                                                 for t in spoken()])
        assert not o.stale(), f"the resumed tracker drove the stale goal: {result}"
        assert not o.stale_status(), f"the resumed tracker spoke for the stale goal: {result}"
        assert all(t.data["state"] == "idle" for t in spoken()), result
        assert result["_d"] <= FINAL_POS_TOL, result  # cart1 stays where the new goal left it
    finally:
        o.obs.close()
