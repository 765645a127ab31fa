"""Process-level tests of the tracker and the simulated carts over real Zenoh on loopback.

One tracker (50 Hz) and one ``refcart sim --robots 4`` process are shared by the module (each test
drives its own cart); the staleness and kill tests start their own processes.  Every process
connects to a Zenoh router opened by the test process on a free port.
"""

from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest

from harness import Procs, Recorder, wait_until
from planner.api import plan
from session.zconf import declare_publisher
from tracker.params import TrackerParams
from wire.keys import Keys

pytestmark = pytest.mark.process

RATE = 50.0  # [Hz] tracker rate under test
PERIOD = 1.0 / RATE
START_TIMEOUT = 60.0  # [s] process start-up on two shared cores (numpy, scipy, planner imports)
KEYS = Keys()


@pytest.fixture(scope="module")
def fleet(zenoh_hub):
    group = Procs("test_tracker_with_sims/shared", zenoh_hub)
    status = Recorder(zenoh_hub.session, KEYS.all("status"))
    cmds = Recorder(zenoh_hub.session, KEYS.all("cmd"))
    poses = Recorder(zenoh_hub.session, KEYS.all("pose"))
    telemetry = Recorder(zenoh_hub.session, KEYS.all("telemetry"))
    tracker = group.refcart("tracker", "tracker", "--rate", str(RATE), "--id", "t-shared",
                            "--robot", "cart*", "--robot", "stale*", "--stats-log-period", "2")
    sim = group.refcart("sim", "sim", "--robots", "4")
    tracker.wait_ready("tracker t-shared at", START_TIMEOUT)
    sim.wait_ready("simulating 4 cart(s)", START_TIMEOUT)
    wait_until(lambda: len({s.key for s in poses.snapshot()}) >= 4, 20, message="poses of the 4 carts")
    pubs: dict[str, object] = {}

    def send(robot: str, msg: dict) -> None:
        import json

        if robot not in pubs:
            pubs[robot] = declare_publisher(zenoh_hub.session, KEYS.reference(robot), "reference")
            wait_until(lambda: pubs[robot].matching_status.matching, 10,
                       message="tracker subscribed to references")
        pubs[robot].put(json.dumps(msg).encode())

    yield {"group": group, "status": status, "cmds": cmds, "poses": poses, "telemetry": telemetry,
           "send": send, "tracker": tracker, "sim": sim, "hub": zenoh_hub}
    for rec in (status, cmds, poses, telemetry):
        rec.close()
    for pub in pubs.values():
        pub.undeclare()
    group.close()


def statuses(fleet, robot: str, goal_id: str) -> list[str]:
    return [s.data["state"] for s in fleet["status"].where(robot=robot, goal_id=goal_id)]


def wait_state(fleet, robot: str, goal_id: str, state: str, timeout: float) -> dict:
    def hit():
        for s in fleet["status"].where(robot=robot, goal_id=goal_id):
            if s.data["state"] == state:
                return s.data
        return None

    return wait_until(hit, timeout,
                      message=lambda: f"{robot} {goal_id} {state}: seen {statuses(fleet, robot, goal_id)}")


def last_pose(fleet, robot: str) -> dict:
    return fleet["poses"].snapshot(KEYS.pose(robot))[-1].data


def reference(robot: str, goal_id: str, mode: str, goal, **kw) -> dict:
    msg = {"type": "reference", "goal_id": goal_id, "robot": robot, "mode": mode, "t0": time.time(),
           "goal": list(goal), "tolerance": [0.01, math.radians(1.0)], "law": None, "trajectory": None,
           "park": None}
    msg.update(kw)
    return msg


@pytest.mark.solo  # receive gaps and rates of the commands: run alone (see the Makefile)
def test_moving_reference_converges_and_commands_arrive_at_the_rate(fleet):
    robot = "cart1"  # at (0, 0, 0)
    # the planned reference starts 13 cm and 0.15 rad away from the cart: the cart must catch it
    ref = plan((-0.1, 0.08, 0.15), (2.0, 0.6, 0.0))
    t_send = time.time()
    fleet["send"](robot, reference(robot, "conv-1", "path", ref.goal, trajectory=ref.to_json(dt=0.05)))
    wait_state(fleet, robot, "conv-1", "executing", 10)
    final = wait_state(fleet, robot, "conv-1", "succeeded", ref.duration + 60)
    tel = [s.data for s in fleet["telemetry"].where(robot=robot, goal_id="conv-1") if s.data["error"]]
    err = np.array([[s["t"], math.hypot(s["error"][0], s["error"][1]), abs(s["error"][2])] for s in tel])
    assert err[:3, 1].max() > 0.1, "the test needs an initial error to show convergence"
    t0 = err[0, 0]
    late = err[(err[:, 0] > t0 + 0.6 * ref.duration) & (err[:, 0] < t0 + ref.duration)]  # the last 40 %
    assert late.size and late[:, 1].max() < 0.02 and late[:, 2].max() < 0.05, late[:, 1:].max(axis=0)
    pose = last_pose(fleet, robot)
    assert math.hypot(pose["x"] - 2.0, pose["y"] - 0.6) < 0.01 + 1e-3, (pose, final)
    # command intervals while the goal ran (stamps and arrival times in this process)
    cmds = [s for s in fleet["cmds"].snapshot(KEYS.cmd(robot)) if s.data["goal_id"] == "conv-1"]
    assert cmds[0].t_rx - t_send < 2.0
    stamps = np.array([c.data["t"] for c in cmds])
    arrivals = np.array([c.t_rx for c in cmds])
    seqs = np.array([c.data["seq"] for c in cmds])
    d_stamp, d_rx = np.diff(stamps), np.diff(arrivals)
    span = stamps[-1] - stamps[0]
    print(f"cmd intervals [ms]: stamp median {1e3 * np.median(d_stamp):.2f} p99 "
          f"{1e3 * np.percentile(d_stamp, 99):.2f} max {1e3 * d_stamp.max():.2f}; arrival median "
          f"{1e3 * np.median(d_rx):.2f} p99 {1e3 * np.percentile(d_rx, 99):.2f}; "
          f"{len(cmds)} cmds in {span:.2f} s")
    assert abs(np.median(d_stamp) - PERIOD) < 0.002
    assert abs((len(cmds) - 1) / span - RATE) < 0.05 * RATE  # mean rate within 5 %
    assert np.percentile(d_rx, 99) < 3 * PERIOD and d_rx.max() < 0.25
    assert np.all(np.diff(seqs) >= 1) and (seqs[-1] - seqs[0]) <= 1.01 * (len(seqs) - 1)  # < 1 % lost


#: [s] the most a park from 0.3 m ahead, 0.1 m aside and 0.2 rad turned may take, from the tracker's
#: "parking" to its "succeeded": 9.4 s measured with the parking limits (PARK_LIMITS of
#: planner.reference.parking; 13.6 s at the planner's path limits, 24.4 s before the shrink's transitions
#: were as short as their bounds allow): two more crossings of the goal (2.35 s apart) for a loaded machine
PARK_TIME_BOUND = 15.0


def test_park_reaches_1cm_1deg_and_stops(fleet):
    robot, goal = "cart2", (0.3, 1.1, 0.2)  # cart2 starts at (0, 1, 0)
    start = last_pose(fleet, robot)
    assert math.hypot(start["x"] - goal[0], start["y"] - goal[1]) > 0.3  # positive control: far from it
    fleet["send"](robot, reference(robot, "park-1", "park", goal))
    parking = wait_state(fleet, robot, "park-1", "parking", 10)
    done = wait_state(fleet, robot, "park-1", "succeeded", 90)
    took = done["t"] - parking["t"]  # [s] the tracker's own clock, both
    print(f"parked to 1 cm / 1 deg in {took:.1f} s")
    assert 0.0 < took <= PARK_TIME_BOUND, took
    time.sleep(0.6)  # the sim has settled (zero commands, then its own timeout)
    pose = last_pose(fleet, robot)
    assert math.hypot(pose["x"] - goal[0], pose["y"] - goal[1]) <= 0.01, pose
    assert abs(math.remainder(pose["theta"] - goal[2], 2 * math.pi)) <= math.radians(1.0), pose
    assert pose["v"] == 0.0 and pose["omega"] == 0.0


def test_point_goal_brings_n_within_tolerance(fleet):
    robot, target, d = "cart4", (0.8, 3.5), 0.2  # cart4 starts at (0, 3, 0)
    fleet["send"](robot, reference(robot, "point-1", "point", (*target, 0.0), d=d))
    wait_state(fleet, robot, "point-1", "succeeded", 60)
    time.sleep(0.3)
    p = last_pose(fleet, robot)
    n = (p["x"] + d * math.cos(p["theta"]), p["y"] + d * math.sin(p["theta"]))
    assert math.hypot(n[0] - target[0], n[1] - target[1]) <= 0.01 + 1e-3, (p, n)


def test_preempt_then_cancel_stops_smoothly(fleet):
    robot = "cart3"  # at (0, 2, 0)
    ref = plan((0.0, 2.0, 0.0), (4.0, 2.0, 0.0))
    fleet["send"](robot, reference(robot, "pre-A", "path", ref.goal, trajectory=ref.to_json(dt=0.05)))
    wait_state(fleet, robot, "pre-A", "executing", 10)
    time.sleep(2.5)
    assert abs(last_pose(fleet, robot)["v"]) > 0.05, "cart should be moving before the preemption"
    # a park goal 0.5 m to the side: it takes longer than the second before the cancel (the new goal
    # starts from the last command, so a goal where the cart already is would succeed at once)
    fleet["send"](robot, reference(robot, "pre-B", "park", (1.0, 2.5, 0.0)))
    pre = wait_state(fleet, robot, "pre-A", "preempted", 5)
    assert "pre-B" in (pre["detail"] or "")
    wait_state(fleet, robot, "pre-B", "accepted", 5)
    time.sleep(1.0)
    t_cancel = time.time()
    fleet["send"](robot, {"type": "cancel", "goal_id": "pre-B", "t": t_cancel})
    wait_state(fleet, robot, "pre-B", "canceled", 5)
    assert statuses(fleet, robot, "pre-A")[-1] == "preempted"
    # smooth stop: |dv| per command within a_max * dt (1.5 m/s^2 default), then zeros, then silence
    time.sleep(2.5)
    after = [s.data for s in fleet["cmds"].snapshot(KEYS.cmd(robot)) if s.t_rx >= t_cancel - PERIOD]
    v = np.array([c["v"] for c in after])
    assert np.all(np.abs(np.diff(v)) <= 1.5 * PERIOD + 1e-9), np.abs(np.diff(v)).max()
    assert v[-1] == 0.0 and all(c["goal_id"] is None for c in after[-5:])
    n_before = len(fleet["cmds"].snapshot(KEYS.cmd(robot)))
    time.sleep(0.5)
    assert len(fleet["cmds"].snapshot(KEYS.cmd(robot))) == n_before, "commands go silent after the hold"
    assert last_pose(fleet, robot)["v"] == 0.0


HOLD_GRACE = TrackerParams.__dataclass_fields__["hold_grace"].default  # [s]


def test_silenced_pose_gives_zero_commands_and_pose_stale(fleet, procs):
    robot = "stale1"
    sim = procs.refcart("sim-stale", "sim", "--robot", robot, "--pose", "0,-2,0")
    sim.wait_ready("simulating 1 cart(s)", START_TIMEOUT)
    wait_until(lambda: fleet["poses"].snapshot(KEYS.pose(robot)), 20, message="stale1 pose")
    fleet["send"](robot, reference(robot, "stale-1", "park", (0.4, -2.0, 0.0)))
    wait_state(fleet, robot, "stale-1", "parking", 10)
    wait_until(lambda: abs(last_pose(fleet, robot)["v"]) > 0.02, 10, message="cart moving")
    sim.signal(signal.SIGSTOP)  # the sim is frozen: no pose any more
    try:  # the goal is held (zero commands at once) and fails past the hold grace (3 s default)
        failed = wait_state(fleet, robot, "stale-1", "failed", 5 + HOLD_GRACE)
    finally:
        sim.signal(signal.SIGCONT)
    assert failed["reason"] == "POSE_STALE"
    time.sleep(0.7)  # the zero commands of the hold that follows
    last_t = max(s.data["t"] for s in fleet["poses"].snapshot(KEYS.pose(robot)) if s.t_rx < failed["t"])
    cmds = [s.data for s in fleet["cmds"].snapshot(KEYS.cmd(robot))]
    # zero command within one tick of the timeout (plus a scheduling margin on two shared cores)
    deadline = last_t + 0.2 + PERIOD + 0.05
    late = [c for c in cmds if c["t"] > deadline and c["t"] <= failed["t"] + 0.5]
    assert late, "zero commands are sent after the timeout"
    assert all(c["v"] == 0.0 and c["omega"] == 0.0 for c in late), late[:3]
    first_zero = min(c["t"] for c in cmds if c["t"] > last_t and c["v"] == 0.0)  # held: the goal's id
    assert first_zero <= deadline, (first_zero - last_t)
    assert deadline - 0.05 - PERIOD + HOLD_GRACE - 0.1 <= failed["t"] <= deadline + HOLD_GRACE


def test_killed_tracker_leaves_the_cart_stopped_within_half_a_second(fleet, procs):
    robot = "kill1"
    tracker = procs.refcart("tracker-kill", "tracker", "--id", "t-kill", "--robot", "kill*")
    sim = procs.refcart("sim-kill", "sim", "--robot", robot, "--pose", "0,-4,0")
    tracker.wait_ready("tracker t-kill at", START_TIMEOUT)
    sim.wait_ready("simulating 1 cart(s)", START_TIMEOUT)
    ref = plan((0.0, -4.0, 0.0), (4.0, -4.0, 0.0))
    fleet["send"](robot, reference(robot, "kill-1", "path", ref.goal, trajectory=ref.to_json(dt=0.05)))
    wait_state(fleet, robot, "kill-1", "executing", 10)
    wait_until(lambda: abs(last_pose(fleet, robot)["v"]) > 0.1, 15, message="cart moving")
    tracker.signal(signal.SIGKILL)
    tracker.popen.wait(5)
    time.sleep(1.2)
    last_cmd = max(s.t_rx for s in fleet["cmds"].snapshot(KEYS.cmd(robot)))
    poses = [s.data for s in fleet["poses"].snapshot(KEYS.pose(robot))]
    moving_after = [p for p in poses if p["t"] > last_cmd and (p["v"] != 0.0 or p["omega"] != 0.0)]
    assert moving_after, "the cart was still moving on its last command"
    stop_t = max(p["t"] for p in moving_after)
    print(f"cart stopped {stop_t - last_cmd:.3f} s after the last command")
    # the sim's timeout is 0.5 s; allow one pose period (10 ms) and 40 ms of scheduling
    assert stop_t - last_cmd <= 0.5 + 0.05
    still = [p for p in poses if p["t"] > last_cmd + 0.55]
    assert still and len({(p["x"], p["y"], p["theta"]) for p in still}) == 1
