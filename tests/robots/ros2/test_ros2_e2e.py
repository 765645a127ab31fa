"""End to end against real ROS 2: an rclpy diff-drive robot (``robots/ros2/diffdrive_node.py``: integrates
``cmd_vel``, publishes Odometry at 50 Hz) on Fast DDS in a loopback-only network namespace, behind the
real ``zenoh-bridge-ros2dds``; ``refcart ros2`` makes it ``cart7``; a router, ``refcart tracker`` and
``refcart serve`` complete the system.  REST goals (path, park) end ``succeeded`` within 1 cm / 1°;
stopping the adapter puts a zero command on the robot within 0.6 s; stopping the robot fails the goal.

Topology: the namespace has only ``lo``; the bridge in it reaches the router over a Unix socket
(``unixsock-stream/...``, a file: it crosses namespaces), everything else is on the host's loopback.
Measured figures (discovery time, command rate seen by the robot, final errors) are written to
``tests/artifacts/test_ros2_e2e/metrics.json``.
"""

from __future__ import annotations

import contextlib
import json
import math
import signal
import time
from pathlib import Path

import httpx
import pytest

from harness import ROOT, Procs, free_endpoint, wait_until
from harness.service import start_service

# a cold bridge build (~25 min) happens inside the first fixture
pytestmark = [pytest.mark.system, pytest.mark.timeout(2700)]

ARTIFACTS = ROOT / "tests" / "artifacts" / "test_ros2_e2e"
START = 60.0  # [s] process start-up on two loaded cores
DISCOVERY = 15.0  # [s] DDS discovery + bridge routes + Zenoh, polled
GOAL_TIMEOUT = 90.0  # [s] a goal to its end
TOL_XY, TOL_THETA = 0.01, math.radians(1.0)  # [m], [rad] the goals' tolerance (the service's default)
ZERO_WITHIN = 0.6  # [s] stopping the adapter -> zero command on the robot
MIN_CMD_RATE = 25.0  # [Hz] commands seen by the robot while a goal runs (the tracker sends 50 Hz)
METRICS: dict[str, object] = {}


class Robot:
    """The diff-drive node's process and its cmd_vel log."""

    def __init__(self, procs: Procs, netns, ros_python: Path, ros_env: dict, log: Path) -> None:
        self.log = log
        log.write_text("")
        node = ROOT / "robots" / "ros2" / "diffdrive_node.py"
        self.proc = procs.spawn("robot", netns.argv(ros_python, node, "--namespace", "/robot7", "--cmd-type",
                                                    "twist_stamped", "--cmd-log", log), env=ros_env)
        self.proc.wait_ready("ready", START)
        self.t_ready = time.time()

    def cmds(self, since: float = -math.inf) -> list[dict]:
        out = []
        for line in self.log.read_text().splitlines():
            with contextlib.suppress(ValueError):
                rec = json.loads(line)
                if rec["t"] >= since:
                    out.append(rec)
        return out


class Stack:
    def __init__(self, procs: Procs, netns, tmp: Path, bridge: Path, ros_python: Path, ros_env: dict) -> None:
        self.procs = procs
        self.netns = netns
        self.tmp = tmp
        self.ros_python = ros_python
        self.ros_env = ros_env
        self.endpoint = free_endpoint()
        sock = f"unixsock-stream/{tmp / 'hub.sock'}"
        router = procs.python("router", "-m", "session.router", "--listen", self.endpoint, "--listen", sock)
        router.wait_ready("ready ")
        self.bridge = procs.spawn("bridge", netns.argv(bridge, "-m", "router", "-e", sock),
                                  env={**ros_env, "RUST_LOG": "z=info"})
        self.tracker = procs.refcart("tracker", "tracker", "--id", "trk-ros2", "--connect", self.endpoint)
        self.svc = start_service("service", self.endpoint, tmp / "goals.sqlite3", procs=procs)
        self.tracker.wait_ready("tracker trk-ros2 at", START)
        self.adapter = self.start_adapter()
        self.robot = Robot(procs, netns, ros_python, ros_env, tmp / "cmd_vel.jsonl")
        t0 = self.robot.t_ready
        self.wait_online()
        METRICS["discovery_s"] = round(time.time() - t0, 2)  # robot node up -> cart7 online over REST

    def start_adapter(self, name: str = "adapter"):
        p = self.procs.refcart(name, "ros2", "--robot", "cart7=/robot7", "--cmd-type", "twist_stamped",
                               "--transport", "bridge", "--connect", self.endpoint, "--stats-log-period", "5")
        p.wait_ready("serving 1 ROS 2 robot(s)", START)
        return p

    def robot_state(self) -> dict:
        return httpx.get(f"{self.svc.base}/v1/robots/cart7", headers=self.svc.auth, timeout=10).json()

    def wait_online(self) -> dict:
        def online():
            with contextlib.suppress(httpx.HTTPError, KeyError):
                r = self.robot_state()
                return r if r.get("online") and r.get("pose") else None

        return wait_until(online, DISCOVERY, 0.1, lambda: f"cart7 online; adapter:\n{self.adapter.tail(10)}\n"
                                                          f"bridge:\n{self.bridge.tail(10)}")

    def goal(self, body: dict) -> dict:
        r = httpx.post(f"{self.svc.base}/v1/robots/cart7/goals", json=body, headers=self.svc.auth, timeout=60)
        assert r.status_code == 202, r.text
        return r.json()

    def get_goal(self, gid: str) -> dict:
        return httpx.get(f"{self.svc.base}/v1/goals/{gid}", headers=self.svc.auth, timeout=10).json()

    def wait_goal(self, gid: str, states: set[str], timeout: float = GOAL_TIMEOUT) -> dict:
        return wait_until(lambda: (g := self.get_goal(gid))["state"] in states and g, timeout, 0.2,
                          lambda: f"goal {gid} in {states}: {self.get_goal(gid)}\n{self.tracker.tail(5)}")


@pytest.fixture(scope="module")
def stack(netns, short_tmp, bridge_bin, ros_python, ros_env):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    assert netns.interfaces() == ["lo"]  # the robot's DDS sees nothing but loopback
    with Procs(ARTIFACTS) as procs:
        yield Stack(procs, netns, short_tmp, bridge_bin, ros_python, ros_env)
    (ARTIFACTS / "metrics.json").write_text(json.dumps(METRICS, indent=2) + "\n")


def pose_error(pose: dict, goal: list[float]) -> tuple[float, float]:
    d = math.hypot(pose["x"] - goal[0], pose["y"] - goal[1])
    return d, abs(math.atan2(math.sin(pose["theta"] - goal[2]), math.cos(pose["theta"] - goal[2])))


def run_goal(stack: Stack, name: str, body: dict) -> None:
    t0 = time.time()
    g = stack.goal(body)
    done = stack.wait_goal(g["id"], {"succeeded", "failed", "canceled", "preempted"})
    t1 = time.time()
    assert done["state"] == "succeeded", done
    pose = stack.robot_state()["pose"]
    err = pose_error(pose, body["pose"])
    assert err[0] <= TOL_XY and err[1] <= TOL_THETA, (err, pose)
    cmds = [c for c in stack.robot.cmds(t0) if c["t"] <= t1]
    moving = [c for c in cmds if c["v"] or c["omega"]]
    assert moving, "the robot received no motion command"
    span = moving[-1]["t"] - moving[0]["t"]
    rate = (len(moving) - 1) / span
    assert rate >= MIN_CMD_RATE, rate
    for c in cmds:  # TwistStamped from the adapter: its frame, stamped just before the robot got it
        assert c["frame"] == "base_link" and c["t"] - 0.5 <= c["stamp"] <= c["t"] + 0.01, c
    METRICS[name] = {"error_m": round(err[0], 5), "error_deg": round(math.degrees(err[1]), 4),
                     "duration_s": round(t1 - t0, 2), "cmd_rate_hz": round(rate, 1), "cmds": len(cmds)}


def test_path_goal_succeeds_within_1cm_1deg(stack):
    start = stack.robot_state()["pose"]
    run_goal(stack, "path", {"pose": [start["x"] + 1.0, start["y"] + 0.4, 0.0]})


def test_park_goal_succeeds_within_1cm_1deg(stack):
    start = stack.robot_state()["pose"]
    run_goal(stack, "park", {"pose": [start["x"] + 0.3, start["y"] + 0.2, 0.4], "mode": "park"})


def moving_now(stack: Stack) -> bool:
    recent = stack.robot.cmds(time.time() - 0.2)
    return bool(recent) and any(c["v"] for c in recent)


def test_stopping_the_adapter_gives_the_robot_a_zero_command(stack):
    start = stack.robot_state()["pose"]
    g = stack.goal({"pose": [start["x"] + 2.5, start["y"], 0.0]})
    stack.wait_goal(g["id"], {"executing"}, 30)
    wait_until(lambda: moving_now(stack), 15, 0.05, "the robot receiving motion commands")
    t_stop = time.time()
    stack.adapter.signal(signal.SIGTERM)
    assert stack.adapter.wait(20) == 0
    after = stack.robot.cmds(t_stop)
    zeros = [c for c in after if c["v"] == 0.0 and c["omega"] == 0.0]
    assert zeros, after
    delay = zeros[0]["t"] - t_stop
    assert delay <= ZERO_WITHIN, after
    assert not [c for c in after if c["t"] > zeros[0]["t"] and (c["v"] or c["omega"])]  # nothing after it
    METRICS["adapter_stop_to_zero_cmd_s"] = round(delay, 3)
    # the goal fails cleanly (no more poses), and a new adapter brings cart7 back
    done = stack.wait_goal(g["id"], {"failed", "succeeded", "canceled"}, 30)
    assert done["state"] == "failed" and done["reason"] == "POSE_STALE", done
    stack.adapter = stack.start_adapter("adapter-2")
    stack.wait_online()


def test_stopping_the_robot_fails_the_goal_cleanly(stack):
    start = stack.robot_state()["pose"]
    g = stack.goal({"pose": [start["x"] + 2.5, start["y"], 0.0]})
    stack.wait_goal(g["id"], {"executing"}, 30)
    wait_until(lambda: moving_now(stack), 15, 0.05, "the robot receiving motion commands")
    t_stop = time.time()
    stack.robot.proc.stop()
    done = stack.wait_goal(g["id"], {"failed", "succeeded", "canceled"}, 30)
    assert done["state"] == "failed" and done["reason"] == "POSE_STALE", done
    wait_until(lambda: not stack.robot_state()["online"], 10, 0.1, "cart7 offline")
    METRICS["robot_stop_to_goal_failed_s"] = round(time.time() - t_stop, 2)
    stack.adapter.wait_ready("cart7: offline", 10)
    stack.adapter.wait_ready("cart7: zero command sent (no command", 10)  # and then silence
    assert stack.adapter.alive()
