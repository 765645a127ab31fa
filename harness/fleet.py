"""The process stack of the fleet tests and what they compute on its records.

:class:`Stack`: a router *process* (``python -m session.router``, so that a test can kill and restart it),
``refcart sim`` and ``refcart tracker --fleet`` processes on a free loopback endpoint, all in one
:class:`~harness.procs.Procs`.  Then references planned by the real planner, tracker ids that split a
fleet, and the runs of commands by tracker used to check that a cart is never commanded by two.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

from .ports import free_endpoint
from .procs import READY_TIMEOUT, Proc, Procs
from .recorders import Sample

START_TIMEOUT = READY_TIMEOUT  # [s] process start-up on two shared cores (numpy, scipy, OMPL imports)
POSE_TIMEOUT = 0.5  # [s] trackers' pose timeout in these tests (= the carts' command timeout)
SIM_RATE = 50.0  # [Hz] pose rate of the simulated carts in these tests (less CPU than the default 100)
GOAL_TOLERANCE = (0.02, math.radians(2.0))  # [m, rad] of the planned references

#: a hand-over leaves at least the settle time (0.1 s) without commands; interleaved commands of two
#: trackers would show as short runs separated by gaps of one tick (0.02 s) or less
MIN_HANDOVER_GAP = 0.05  # [s]


@dataclass
class Stack:
    """Router, sims and fleet trackers of one test on ``endpoint`` under key prefix ``prefix``."""

    procs: Procs
    prefix: str
    endpoint: str
    router: Proc | None = None
    sims: Proc | None = None
    trackers: dict[str, Proc] = field(default_factory=dict)

    def start_router(self, name: str = "router") -> Proc:
        """Start (or restart, under another ``name``) the router process and wait until it is ready."""
        self.router = self.procs.python(name, "-m", "session.router", "--listen", self.endpoint)
        self.router.wait_ready("ready ", START_TIMEOUT)
        return self.router

    def start_sims(self, n: int, *extra: str, name: str = "sim") -> Proc:
        """``refcart sim --robots n`` at :data:`SIM_RATE` (carts ``cart1..cartN``), waited for."""
        self.sims = self.procs.refcart(name, "sim", "--robots", str(n), "--rate", str(SIM_RATE),
                                       "--connect", self.endpoint, "--prefix", self.prefix, *extra)
        self.sims.wait_ready("simulating", START_TIMEOUT)
        return self.sims

    def start_tracker(self, tid: str, *extra: str, wait: bool = True) -> Proc:
        """``refcart tracker --fleet --id tid`` with the pose timeout :data:`POSE_TIMEOUT`."""
        # pose timeout = POSE_TIMEOUT (default 0.2 s): on two shared cores a Python sim process can be
        # descheduled for a few hundred ms; the carts' own 0.5 s command timeout still bounds a silent link
        p = self.procs.refcart(tid, "tracker", "--fleet", "--id", tid, "--connect", self.endpoint,
                               "--prefix", self.prefix, "--stats-log-period", "5",
                               "--pose-timeout", str(POSE_TIMEOUT), *extra)
        self.trackers[tid] = p
        if wait:
            p.wait_ready(f"tracker {tid} at", START_TIMEOUT)
        return p


def make_stack(procs: Procs, prefix: str) -> Stack:
    """A :class:`Stack` on a free loopback endpoint (nothing started yet)."""
    return Stack(procs, prefix, free_endpoint())


def path_reference(robot: str, goal_id: str, start, goal, t0: float | None = None) -> dict:
    """A ``path`` reference message planned by the real planner from ``start`` to ``goal``.

    Parameters
    ----------
    robot, goal_id : str
        Addressee and goal id.
    start, goal : sequence of 3 float
        Poses (x [m], y [m], theta [rad]).
    t0 : float, optional
        [s] UNIX start time of the trajectory (default: now).
    """
    from planner.api import plan

    traj = plan(tuple(start), tuple(goal))
    return {"type": "reference", "goal_id": goal_id, "robot": robot, "mode": "path",
            "t0": time.time() if t0 is None else t0, "goal": [float(g) for g in goal],
            "tolerance": list(GOAL_TOLERANCE), "law": None, "trajectory": traj.to_json(),
            "park": None, "d": None}


#: [s] a batch of references starts this long after it is stamped (:func:`start_together`): time to send it
START_LEAD = 0.5


def start_together(msgs: list[dict], lead: float = START_LEAD) -> float:
    """Stamp the planned references ``msgs`` with one start time ``t0`` = now + ``lead`` [s], in place.

    Call it after planning, right before sending: a t0 taken before the planning would be in the past when
    the references arrive on a loaded machine (planning four paths took 2.4 s on two busy cores), and the
    trackers, as the protocol says, start such a reference that far along its path, ahead of its cart.

    Returns
    -------
    float
        [s] the UNIX start time given to every message.
    """
    t0 = time.time() + lead
    for msg in msgs:
        msg["t0"] = t0
    return t0


def tracker_ids_splitting(robots: list[str], n: int = 2, base: str = "trk") -> list[str]:
    """Tracker ids such that each of the ``n`` trackers owns at least one robot (deterministic)."""
    from tracker.fleet.claims import rendezvous_owner

    for k in range(1000):
        ids = [f"{base}{chr(ord('a') + j)}{k}" for j in range(n)]
        owners = {rendezvous_owner(r, ids) for r in robots}
        if len(owners) == n:
            return ids
    raise AssertionError("no split found")


def runs(cmds: list[Sample]) -> list[tuple[str, float, float, int]]:
    """Consecutive runs of the same ``tracker`` field: (tracker, first t_rx [s], last t_rx [s], count)."""
    out: list[list[Any]] = []
    for c in cmds:
        tid = c.data["tracker"]
        if out and out[-1][0] == tid:
            out[-1][2] = c.t_rx
            out[-1][3] += 1
        else:
            out.append([tid, c.t_rx, c.t_rx, 1])
    return [tuple(r) for r in out]  # type: ignore[misc]


def assert_exclusive(rs: list[tuple[str, float, float, int]], robot: str) -> None:
    """Runs of commands by different trackers never overlap: each switch leaves a gap."""
    for prev, nxt in zip(rs, rs[1:], strict=False):
        gap = nxt[1] - prev[2]
        assert gap >= MIN_HANDOVER_GAP, f"{robot}: {prev[0]} -> {nxt[0]} only {gap:.3f} s apart: {rs}"


def pose_error(pose: dict, goal) -> tuple[float, float]:
    """(distance [m], |heading error| [rad] wrapped to [0, pi]) of a pose payload from ``goal``."""
    d = math.hypot(pose["x"] - goal[0], pose["y"] - goal[1])
    a = abs(math.atan2(math.sin(pose["theta"] - goal[2]), math.cos(pose["theta"] - goal[2])))
    return d, a


def goals_for(n: int, dx: float = 2.5) -> list[tuple[Any, tuple[float, float, float]]]:
    """(start, goal) of cart1..cartN: from the sims' default poses, ``dx`` [m] ahead and 0.5 m aside."""
    from robots.sim import default_poses

    starts = default_poses(n)
    return [(s, (float(s[0] + dx), float(s[1] + 0.5), 0.0)) for s in starts]
