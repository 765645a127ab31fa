"""A frozen sim (SIGSTOP) mid-goal, through a real tracker and sim over Zenoh on loopback.

1.0 s frozen: the goal is held (zero commands during the freeze, telemetry ``held`` POSE_STALE) and
ends ``succeeded``, the commands smooth after the freeze.  5 s frozen: the goal fails ``POSE_STALE``
past the hold grace (3 s).  Measured figures go to ``tests/artifacts/test_frozen_sim_hold/<test>.json``.
"""

from __future__ import annotations

import json
import math
import signal
import time

import numpy as np
import pytest

from harness import Recorder, artifact_dir, wait_until
from planner.api import plan
from session.zconf import declare_publisher
from tracker.params import TrackerParams
from wire.keys import Keys

pytestmark = pytest.mark.process

KEYS = Keys()
RATE = 50.0  # [Hz]
PERIOD = 1.0 / RATE  # [s]
START_TIMEOUT = 60.0  # [s] process start on two shared cores
P = TrackerParams(tracker_id="t-hold")
#: [s] a command stamped later than this after the last pose before the freeze must be zero
ZERO_BY = P.pose_timeout + PERIOD + 0.05
#: relative slack on the rate limits of consecutive commands (float rounding only)
EPS = 1e-6


@pytest.fixture
def stack(procs, zenoh_hub):
    recs = {k: Recorder(zenoh_hub.session, KEYS.all(k)) for k in ("status", "cmd", "pose", "telemetry")}
    tracker = procs.refcart("tracker", "tracker", "--rate", str(RATE), "--id", "t-hold", "--robot", "hold*")
    sim = procs.refcart("sim", "sim", "--robot", "hold1", "--pose", "0,0,0")
    tracker.wait_ready("tracker t-hold at", START_TIMEOUT)
    sim.wait_ready("simulating 1 cart(s)", START_TIMEOUT)
    wait_until(lambda: recs["pose"].snapshot(KEYS.pose("hold1")), 20, message="hold1 poses")
    pub = declare_publisher(zenoh_hub.session, KEYS.reference("hold1"), "reference")
    wait_until(lambda: pub.matching_status.matching, 20, message="tracker subscribed to references")
    yield {"sim": sim, "pub": pub, **recs}
    pub.undeclare()
    for r in recs.values():
        r.close()


def states(stack, goal_id):
    return [s.data for s in stack["status"].where(goal_id=goal_id)]


def wait_state(stack, goal_id, want, timeout):
    def hit():
        return next((s for s in states(stack, goal_id) if s["state"] in want), None)

    def seen():
        return f"{goal_id} in {want}: seen {[s['state'] for s in states(stack, goal_id)]}"

    return wait_until(hit, timeout, message=seen)


def send_path(stack, goal_id):
    ref = plan((0.0, 0.0, 0.0), (3.0, 0.0, 0.0))
    msg = {"type": "reference", "goal_id": goal_id, "robot": "hold1", "mode": "path", "t0": time.time() + 0.3,
           "goal": list(ref.goal), "tolerance": [0.01, math.radians(1.0)], "law": None,
           "trajectory": ref.to_json(dt=0.05), "park": None}
    stack["pub"].put(json.dumps(msg).encode())
    wait_state(stack, goal_id, {"executing"}, 10)
    return ref


def freeze(stack, seconds):
    """SIGSTOP the sim once it cruises; returns (stamp of its last pose before, time of SIGCONT)."""
    wait_until(lambda: abs(stack["pose"].latest(KEYS.pose("hold1")).data["v"]) > 0.3, 15,
               message="cart cruising")
    stack["sim"].signal(signal.SIGSTOP)
    t_stop = time.time()
    try:
        time.sleep(seconds)  # the fault itself lasts this long (not a wait for a result)
    finally:
        stack["sim"].signal(signal.SIGCONT)
    t_cont = time.time()
    last = max(s.data["t"] for s in stack["pose"].snapshot(KEYS.pose("hold1")) if s.t_rx <= t_stop + 0.05)
    return last, t_stop, t_cont


def rates(cmds):
    """Max |dv|/dt [m/s^2] and |domega|/dt [rad/s^2] over consecutive commands (seq + 1) but those to an
    exact zero, dt the tick period (the limiter's step; the stamps carry the loop's scheduling jitter)."""
    cmds = sorted(cmds, key=lambda c: c["seq"])
    q = np.array([c["seq"] for c in cmds])
    v = np.array([c["v"] for c in cmds])
    w = np.array([c["omega"] for c in cmds])
    # a step to an exact zero is the immediate stop of a stale pose (by design, not rate-limited): under
    # heavy load a pose gap over pose_timeout can recur after the freeze; every other step is limited
    ok = (np.diff(q) == 1) & ~((v[1:] == 0.0) & (w[1:] == 0.0))
    assert ok.sum() > 10, "consecutive commands recorded"
    return (float(np.max(np.abs(np.diff(v))[ok]) / PERIOD), float(np.max(np.abs(np.diff(w))[ok]) / PERIOD))


def test_a_one_second_freeze_holds_the_goal_and_it_succeeds(stack):
    ref = send_path(stack, "freeze-1")
    last, t_stop, t_cont = freeze(stack, 1.0)
    done = wait_state(stack, "freeze-1", {"succeeded", "failed"}, ref.duration + 30)
    assert done["state"] == "succeeded", done
    cmds = [s.data for s in stack["cmd"].snapshot(KEYS.cmd("hold1")) if s.data["goal_id"] == "freeze-1"]
    during = [c for c in cmds if last + ZERO_BY < c["t"] <= t_cont]
    assert len(during) > 0.5 * (t_cont - last - ZERO_BY) * RATE, "zero commands sent during the freeze"
    assert all(c["v"] == 0.0 and c["omega"] == 0.0 for c in during), during[:3]
    held = [s.data["held"] for s in stack["telemetry"].snapshot(KEYS.telemetry("hold1"))
            if s.data.get("held") and s.data["goal_id"] == "freeze-1"]
    assert held and {h["reason"] for h in held} == {"POSE_STALE"}
    # after the freeze: smooth (rate-limited from the zero), no jump
    after = [c for c in cmds if c["t"] > t_cont]
    av, aw = rates(after)
    assert av <= P.a_max * (1 + EPS) and aw <= P.alpha_max * (1 + EPS), (av, aw)
    moving = [c["t"] for c in after if abs(c["v"]) > 1e-3]
    fresh = min(s.data["t"] for s in stack["pose"].snapshot(KEYS.pose("hold1")) if s.data["t"] > last + 0.5)
    resume_latency = moving[0] - fresh
    assert resume_latency < 0.2, resume_latency
    time.sleep(0.6)  # the sim settles after the last zero command (its own timeout)
    pose = stack["pose"].latest(KEYS.pose("hold1")).data
    err = math.hypot(pose["x"] - ref.goal[0], pose["y"] - ref.goal[1])
    assert err <= 0.01 + 1e-3, pose
    figures = {"freeze_s": t_cont - t_stop, "held_max_s": max(h["duration"] for h in held),
               "resume_latency_s": resume_latency, "max_dv_dt_after": av, "max_domega_dt_after": aw,
               "final_position_error_m": err, "final_heading_error_rad":
                   abs(math.remainder(pose["theta"] - ref.goal[2], 2 * math.pi))}
    (artifact_dir("test_frozen_sim_hold") / "freeze_1s.json").write_text(json.dumps(figures, indent=2))
    print(figures)


def test_a_five_second_freeze_fails_pose_stale_past_the_grace(stack):
    send_path(stack, "freeze-5")
    last, _, _ = freeze(stack, 5.0)
    done = wait_state(stack, "freeze-5", {"succeeded", "failed"}, 10)
    assert (done["state"], done["reason"]) == ("failed", "POSE_STALE"), done
    assert last + P.pose_timeout + P.hold_grace - 0.1 <= done["t"] <= last + ZERO_BY + P.hold_grace + 0.3
    cmds = [s.data for s in stack["cmd"].snapshot(KEYS.cmd("hold1")) if s.data["t"] > last + ZERO_BY]
    assert cmds and all(c["v"] == 0.0 and c["omega"] == 0.0 for c in cmds[:50])


def test_preempt_and_cancel_at_cruise_keep_every_command_pair_within_the_limits(stack):
    ref = send_path(stack, "pre-1")
    wait_until(lambda: abs(stack["pose"].latest(KEYS.pose("hold1")).data["v"]) > 0.3, 15,
               message="cart cruising")
    back = plan((1.0, 0.0, 0.0), (0.0, 0.5, 0.0))
    msg = {"type": "reference", "goal_id": "pre-2", "robot": "hold1", "mode": "park", "t0": time.time(),
           "goal": list(back.goal), "tolerance": [0.01, math.radians(1.0)], "law": None, "trajectory": None,
           "park": None}
    stack["pub"].put(json.dumps(msg).encode())
    wait_state(stack, "pre-1", {"preempted"}, 5)
    time.sleep(1.0)  # the park goal runs a while before the cancel (the scenario, not a wait for a result)
    stack["pub"].put(json.dumps({"type": "cancel", "goal_id": "pre-2", "t": time.time()}).encode())
    wait_state(stack, "pre-2", {"canceled"}, 5)
    wait_until(lambda: stack["pose"].latest(KEYS.pose("hold1")).data["v"] == 0.0, 10, message="cart at rest")
    cmds = [s.data for s in stack["cmd"].snapshot(KEYS.cmd("hold1"))]
    assert max(abs(c["v"]) for c in cmds) > 0.3 and ref.duration > 0
    av, aw = rates(cmds)
    assert av <= P.a_max * (1 + EPS) and aw <= P.alpha_max * (1 + EPS), (av, aw)
    (artifact_dir("test_frozen_sim_hold") / "preempt_cancel.json").write_text(
        json.dumps({"max_dv_dt": av, "max_domega_dt": aw, "commands": len(cmds)}, indent=2))
    print({"max_dv_dt": av, "max_domega_dt": aw})
