"""Shared pieces of the fleet tests: a recording Zenoh observer, references, the process stack."""

from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from tests.fleet.conftest import Procs, free_port
from tracker.claims import rendezvous_owner
from wire.protocol import Keys
from wire.zconf import build_config, declare_publisher

START_TIMEOUT = 60.0  # [s] process start-up on two shared cores (numpy, scipy, OMPL imports)
POSE_TIMEOUT = 0.5  # [s] trackers' pose timeout in these tests (= the carts' command timeout)
SIM_RATE = 50.0  # [Hz] pose rate of the simulated carts in these tests (less CPU than the default 100)


@dataclass
class Rec:
    t: float  # [s] UNIX receive time
    key: str
    data: dict


class Observer:
    """A client session recording cmd, status, pose and telemetry with their receive times."""

    def __init__(self, endpoint: str, prefix: str):
        self.keys = Keys(prefix)
        self.session = zenoh.open(build_config(connect=[endpoint]))
        self._lock = threading.Lock()
        self.recs: dict[str, list[Rec]] = {leaf: [] for leaf in ("cmd", "status", "pose", "telemetry")}
        self._subs = [self.session.declare_subscriber(self.keys.all(leaf), self._cb(leaf))
                      for leaf in self.recs]
        self._pubs: dict[str, Any] = {}

    def _cb(self, leaf: str):
        def cb(sample: zenoh.Sample) -> None:
            try:
                d = json.loads(sample.payload.to_bytes())
            except ValueError:
                return
            with self._lock:
                self.recs[leaf].append(Rec(time.time(), str(sample.key_expr), d))
        return cb

    def get(self, leaf: str, robot: str | None = None, since: float = -math.inf) -> list[Rec]:
        key = None if robot is None else f"{self.keys.prefix}/{robot}/{leaf}"
        with self._lock:
            return [r for r in self.recs[leaf] if (key is None or r.key == key) and r.t >= since]

    def last_pose(self, robot: str) -> dict:
        poses = self.get("pose", robot)
        assert poses, f"no pose of {robot}"
        return poses[-1].data

    def states(self, robot: str, goal_id: str) -> list[str]:
        return [r.data["state"] for r in self.get("status", robot) if r.data.get("goal_id") == goal_id]

    def send(self, robot: str, msg: dict) -> None:
        if robot not in self._pubs:
            pub = declare_publisher(self.session, self.keys.reference(robot), "reference")
            wait_until(lambda: pub.matching_status.matching, 20, what="a tracker subscribed to references")
            self._pubs[robot] = pub
        self._pubs[robot].put(json.dumps(msg).encode())

    def close(self) -> None:
        for s in [*self._subs, *self._pubs.values()]:
            s.undeclare()
        self.session.close()


def wait_until(pred, timeout: float, what: str = "condition", period: float = 0.05):
    t_end = time.monotonic() + timeout
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > t_end:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(period)


def path_reference(robot: str, goal_id: str, start, goal, t0: float | None = None) -> dict:
    """A ``path`` reference planned by the real planner from ``start`` to ``goal``."""
    from planner.api import plan

    traj = plan(tuple(start), tuple(goal))
    return {"type": "reference", "goal_id": goal_id, "robot": robot, "mode": "path",
            "t0": time.time() if t0 is None else t0, "goal": [float(g) for g in goal],
            "tolerance": [0.02, math.radians(2.0)], "law": None, "trajectory": traj.to_json(),
            "park": None, "d": None}


def tracker_ids_splitting(robots: list[str], n: int = 2, base: str = "trk") -> list[str]:
    """Tracker ids such that each of the ``n`` trackers owns at least one robot (deterministic)."""
    for k in range(1000):
        ids = [f"{base}{chr(ord('a') + j)}{k}" for j in range(n)]
        owners = {rendezvous_owner(r, ids) for r in robots}
        if len(owners) == n:
            return ids
    raise AssertionError("no split found")


@dataclass
class Stack:
    procs: Procs
    prefix: str
    endpoint: str
    router: Any = None
    sims: Any = None
    trackers: dict[str, Any] = field(default_factory=dict)

    def start_router(self) -> None:
        self.router = self.procs.start("router", ["-m", "wire.router", "--listen", self.endpoint])
        self.procs.wait_log("router", "ready ", START_TIMEOUT)

    def start_sims(self, n: int, *extra: str, name: str = "sim") -> None:
        self.sims = self.procs.start(name, ["-m", "refcart.main", "sim", "--robots", str(n), "--rate",
                                            str(SIM_RATE), "--connect", self.endpoint,
                                            "--prefix", self.prefix, *extra])
        self.procs.wait_log(name, "simulating", START_TIMEOUT)

    def start_tracker(self, tid: str, *extra: str, wait: bool = True) -> Any:
        # pose timeout = POSE_TIMEOUT (default 0.2 s): on two shared cores a Python sim process can be
        # descheduled for a few hundred ms; the carts' own 0.5 s command timeout still bounds a silent link
        p = self.procs.start(tid, ["-m", "refcart.main", "tracker", "--fleet", "--id", tid,
                                   "--connect", self.endpoint,
                                   "--prefix", self.prefix, "--stats-log-period", "5",
                                   "--pose-timeout", str(POSE_TIMEOUT), *extra])
        self.trackers[tid] = p
        if wait:
            self.procs.wait_log(tid, f"tracker {tid} at", START_TIMEOUT)
        return p


def make_stack(procs: Procs, prefix: str) -> Stack:
    return Stack(procs, prefix, f"tcp/127.0.0.1:{free_port()}")


def runs(cmds: list[Rec]) -> list[tuple[str, float, float, int]]:
    """Consecutive runs of the same ``tracker`` field: (tracker, first t, last t, count)."""
    out: list[list[Any]] = []
    for c in cmds:
        tid = c.data["tracker"]
        if out and out[-1][0] == tid:
            out[-1][2] = c.t
            out[-1][3] += 1
        else:
            out.append([tid, c.t, c.t, 1])
    return [tuple(r) for r in out]  # type: ignore[misc]


def pose_error(pose: dict, goal) -> tuple[float, float]:
    d = math.hypot(pose["x"] - goal[0], pose["y"] - goal[1])
    a = abs(math.atan2(math.sin(pose["theta"] - goal[2]), math.cos(pose["theta"] - goal[2])))
    return d, a


def goals_for(n: int, dx: float = 2.5) -> list[tuple[np.ndarray, tuple[float, float, float]]]:
    """(start, goal) of cart1..cartN: from the sims' default poses, ``dx`` ahead and 0.5 m aside."""
    from robots.sim import default_poses

    starts = default_poses(n)
    return [(s, (float(s[0] + dx), float(s[1] + 0.5), 0.0)) for s in starts]


#: a hand-over leaves at least the settle time (0.1 s) without commands; interleaved commands of two
#: trackers would show as short runs separated by gaps of one tick (0.02 s) or less
MIN_HANDOVER_GAP = 0.05  # [s]


def assert_exclusive(rs: list[tuple[str, float, float, int]], robot: str) -> None:
    """Runs of commands by different trackers never overlap: each switch leaves a gap."""
    for prev, nxt in zip(rs, rs[1:], strict=False):
        gap = nxt[1] - prev[2]
        assert gap >= MIN_HANDOVER_GAP, f"{robot}: {prev[0]} -> {nxt[0]} only {gap:.3f} s apart: {rs}"
