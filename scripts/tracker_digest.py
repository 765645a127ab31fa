"""A digest of the tracker core's output on a fixed offline multi-cart run.

Twelve ideal carts are driven by one :class:`TrackerCore` for 2000 ticks at the tracker's rate: path,
park and point goals, a cancel, a preemption, a higher revision, missed poses (a hold and its resume)
and a pose jump.  Every command sent, every event and each cart's progress/telemetry state are hashed.
A refactoring of the tracker must leave the digest unchanged::

    .venv/bin/python scripts/tracker_digest.py          # prints the sha256 and writes nothing
"""

from __future__ import annotations

import hashlib
import math
import struct

import numpy as np

from control import kinematics as kin
from planner.api import plan
from tracker.core import TrackerCore
from tracker.params import TrackerParams
from wire.payloads import Cancel, Reference

T0 = 1_000_000.0  # [s] time origin of the run
TICKS = 2000  # [-]
CARTS = 12  # [-]


def _ref(robot: str, goal_id: str, mode: str, goal, t0: float = T0, **kw) -> Reference:
    return Reference(goal_id=goal_id, robot=robot, mode=mode, t0=t0, goal=tuple(goal), **kw)


def run() -> str:
    core = TrackerCore(TrackerParams(tracker_id="digest"))
    dt = 1.0 / core.p.rate
    h = hashlib.sha256()
    robots = [f"c{i}" for i in range(CARTS)]
    state = {r: [0.1 * math.cos(i), 3.0 * i + 0.1 * math.sin(i), 0.2 * math.sin(2 * i), 0.0, 0.0]
             for i, r in enumerate(robots)}
    a = plan((0.0, 0.0, 0.0), (3.0, 1.0, 0.8))
    b = plan((0.0, 0.0, 0.0), (-2.0, 0.5, 0.0))
    goals = {}
    for i, r in enumerate(robots):
        y0 = 3.0 * i
        kind = i % 3
        if kind == 0:
            ref = a if i % 2 == 0 else b
            shifted = plan(tuple(ref.start[:2] + np.array([0.0, y0])) + (ref.start[2],),
                           (ref.goal[0], ref.goal[1] + y0, ref.goal[2]))
            goals[r] = _ref(r, f"g{i}", "path", shifted.goal, trajectory=shifted.to_json(dt=0.1))
        elif kind == 1:
            goals[r] = _ref(r, f"g{i}", "park", (0.4, y0 + 0.2, 0.5))
        else:
            goals[r] = _ref(r, f"g{i}", "point", (1.5, y0 - 0.5, 0.0))
    for r, g in goals.items():
        core.submit(r, g)
    for k in range(TICKS):
        now = T0 + k * dt
        if k == 300:
            core.submit("c1", Cancel(goal_id="g1", t=now))
        if k == 400:
            core.submit("c2", _ref("c2", "g2b", "point", (-1.0, 6.5, 1.0), t0=now))  # preempts
        if k == 500:
            g = goals["c0"]
            core.submit("c0", _ref("c0", "g0", "path", g.goal, t0=now - 2.0, trajectory=g.trajectory, rev=1))
        for r in robots:
            missed = r == "c3" and 100 <= k < 140 or r == "c6" and 60 <= k < 400
            if missed:
                continue
            s = state[r]
            x = s[0] + (0.8 if r == "c9" and k == 120 else 0.0)  # one implausible jump
            core.set_pose(r, now, x, s[1], s[2], s[3], s[4])
        send, events = core.tick(now)
        for e in events:
            h.update(repr((k, e.robot, e.goal_id, e.state.value, e.reason, e.detail)).encode())
        sent = set(send.tolist())
        for r in robots:
            i = core.index[r]
            v, w = (float(core.slots.cmd_v[i]), float(core.slots.cmd_w[i])) if i in sent else (0.0, 0.0)
            if i in sent:
                h.update(struct.pack("<idd", i, v, w))
            s = state[r]
            s[0], s[1], s[2] = (float(q) for q in kin.integrate_exact(s[0], s[1], s[2], v, w, dt))
            s[3], s[4] = v, w
            if k % 50 == 0:
                report = (core.telemetry_state(i), core.progress(i, now), core.hold_info(i, now))
                h.update(repr(report).encode())
    return h.hexdigest()


if __name__ == "__main__":
    print(run())
