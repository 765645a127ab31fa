"""Departed robots give their slot back (a tracker node in this process over real Zenoh, ticked by hand).

Waves of robots come (liveliness, pose batches of a sim of their own), some run a goal, and go: half of
each wave withdraws its token, the other half just falls silent.  The slots in use never exceed one
wave, the telemetry stops naming the departed, their goal-board entries stay, and a robot that comes
back gets a slot again (a reused one, last held by a robot that ran a goal) and is driven to its goal:
the commands the core computes for it move it (ideal kinematics) until the goal succeeds.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

import tracker.node as tracker_node
from control import kinematics as kin
from harness import Recorder, wait_until
from session.zconf import build_config
from tracker.node import TrackerNode
from tracker.params import TrackerParams
from wire import batch as B
from wire.keys import Keys
from wire.payloads import Cancel, Reference

pytestmark = pytest.mark.process

KEYS = Keys("deptest")
WAVE = 12  # [-] robots of one wave
WAVES = 5  # [-]
DEPARTURE = 0.3  # [s] departure_time of the node
TIMEOUT = 15.0  # [s]


class Fleet:
    """The node and the waves' pose feeds (each robot's pose integrated from its commands)."""

    def __init__(self, hub):
        import zenoh

        self.other = zenoh.open(build_config(connect=[hub.endpoint], mode="client", env={}))
        p = TrackerParams(tracker_id="dep", pose_timeout=1.0, stop_hold=0.1, departure_time=DEPARTURE)
        self.node = TrackerNode(hub.session, p, KEYS)
        self.poses: dict[str, np.ndarray] = {}  # robot -> [x, y, theta] of the robots posing
        self.sims: dict[str, tuple[list[str], B.BatchEncoder]] = {}

    def come(self, sim: str, robots: list[str], y0: float) -> None:
        for k, r in enumerate(robots):
            self.node.intake.on_alive(KEYS.alive_robot(r), True)
            self.poses[r] = np.array([0.0, y0 + k, 0.0])
        self.sims[sim] = (robots, B.BatchEncoder("pose", sim, robots))

    def silent(self, sim: str) -> list[str]:
        robots, _ = self.sims.pop(sim)
        for r in robots:
            self.poses.pop(r)
        return robots

    def feed(self, dt: float) -> None:
        core = self.node.core
        for r, q in self.poses.items():  # each cart obeys its last command (ideal kinematics)
            i = core.index.get(r)
            if i is not None:
                v, w = float(core.slots.cmd_v[i]), float(core.slots.cmd_w[i])
                q[:] = [float(a) for a in kin.integrate_exact(q[0], q[1], q[2], v, w, dt)]
        now = time.time()
        for sim, (robots, enc) in self.sims.items():
            rec = np.zeros(len(robots), B.POSE_DTYPE)
            rec["t"] = now
            for j, r in enumerate(robots):
                rec["x"][j], rec["y"][j], rec["theta"][j] = self.poses[r]
            self.node.intake.ingest_batch(KEYS.batch(sim, "pose"), enc.encode(rec), time.monotonic())

    def ticks(self, k: int = 1) -> None:
        dt = 1.0 / self.node.p.rate
        for _ in range(k):
            self.feed(dt)
            self.node.tick()
            time.sleep(dt)

    def close(self) -> None:
        self.node.close()
        self.other.close()


@pytest.fixture
def fleet(zenoh_hub, monkeypatch):
    monkeypatch.setattr(tracker_node, "DEPARTURE_SCAN_PERIOD", 0.1)  # look every 0.1 s, not every 1 s
    f = Fleet(zenoh_hub)
    yield f
    f.close()


def test_departed_robots_free_their_slots_and_a_returning_robot_is_driven_again(fleet, zenoh_hub):
    node, core = fleet.node, fleet.node.core
    status = Recorder(zenoh_hub.session, KEYS.all("status"))
    tel_rows: list[str] = []
    sub = fleet.other.declare_subscriber(KEYS.all_batches("telemetry"),
                                         lambda s: tel_rows.extend(B.decode_telemetry_batch(
                                             s.payload.to_bytes()).robots))
    try:
        wait_until(lambda: node.telemetry.batch_wanted(), TIMEOUT, message="the telemetry batch subscriber")
        most = 0
        for w in range(WAVES):
            robots = [f"w{w}-{k}" for k in range(WAVE)]
            fleet.come(f"sim{w}", robots, 3.0 * WAVE * w)
            fleet.ticks(3)
            assert all(r in core.index for r in robots)  # the wave has slots
            t0 = time.time()
            for k in range(3):  # a few of them run a goal, canceled: stopping, holding, then idle
                core.submit(robots[k], Reference(goal_id=f"g{w}-{k}", robot=robots[k], mode="point", t0=t0,
                                                 goal=(1.0, 3.0 * WAVE * w + k, 0.0)))
            fleet.ticks(5)
            assert all(int(core.slots.phase[core.index[r]]) != 0 for r in robots[:3])  # driving
            for k in range(3):
                core.submit(robots[k], Cancel(goal_id=f"g{w}-{k}", t=time.time()))
            fleet.ticks(2)
            for r in robots[: WAVE // 2]:  # half withdraw their token; all stop posing
                node.intake.on_alive(KEYS.alive_robot(r), False)
            fleet.silent(f"sim{w}")
            wait_until(lambda: (fleet.ticks(), core.slots.live == 0)[1], TIMEOUT,
                       message=lambda w=w: f"wave {w} departed: {sorted(core.index)}")
            most = max(most, len(core.robots))
            assert len(core.robots) <= WAVE  # the slot table never grew past one wave
        assert node.departed == WAVES * WAVE
        assert core.slots.size <= 16  # the columns were never grown for the 60 robots seen
        assert most <= WAVE
        # positive control of "never grew": the robots were all seen and driven
        ended = {s.data["goal_id"] for s in status.where(state="canceled")}
        assert {f"g{w}-{k}" for w in range(WAVES) for k in range(3)} <= ended
        # the departed are no longer reported; their goals stay on the board
        tel_rows.clear()
        fleet.ticks(2 * round(node.p.rate / node.p.telemetry_rate))
        assert not tel_rows  # nobody left to report (the batch is not sent empty)
        assert {d["goal_id"] for d in node.goals.snapshot(robot="w0-0")} == {"g0-0"}

        # w0-0 comes back: a slot again (one a robot with a goal held), and a goal driven to success
        fleet.come("simback", ["w0-0", "fresh"], 100.0)
        fleet.ticks(3)
        i = core.index["w0-0"]
        assert i in (0, 1) and core.robots[i] == "w0-0"
        cmd_batches = Recorder(zenoh_hub.session, KEYS.batch("simback", "cmd"))
        core.submit("w0-0", Reference(goal_id="back", robot="w0-0", mode="point", t0=time.time(),
                                      goal=(0.4, 100.0, 0.0)))
        wait_until(lambda: (fleet.ticks(), status.where(goal_id="back", state="succeeded"))[1], 30.0,
                   message=lambda: f"the returning robot's goal: {status.where(goal_id='back')}")
        x, y, th = fleet.poses["w0-0"]
        d = float(core.slots.d[core.index["w0-0"]])  # [m] a point goal brings the point N, d ahead of M
        assert 0.0 < x < 0.4 and np.hypot(x + d * np.cos(th) - 0.4, y + d * np.sin(th) - 100.0) < 0.05
        sent = [B.decode_cmd_batch(s.data["_raw"]) for s in cmd_batches.snapshot()]
        assert any(b.robots == ("w0-0",) or "w0-0" in b.robots for b in sent)  # to its new sim, by name
        assert float(core.slots.cmd_v[core.index["fresh"]]) == 0.0  # the other newcomer: no goal, no motion
        cmd_batches.close()
    finally:
        sub.undeclare()
        status.close()
