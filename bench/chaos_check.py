"""Invariants of a chaos run (:mod:`bench.chaos`), computed on what was recorded over Zenoh and REST.

Every function takes plain records and returns a list of violations (dicts with ``invariant`` and the
facts), so a report can list them and a test can count them.

Records:

- ``samples``: ``(t_rx [s] UNIX, key, payload bytes)`` of every message under the prefix;
- ``goals``: the goal log at the end (``GET /v1/goals`` items);
- ``truth``: ``goal id -> status dict`` the trackers' goals queryables answered at the end.
"""

from __future__ import annotations

import bisect
import json
import math
from collections import defaultdict
from typing import Any

import numpy as np

from planner.maps.footprint import DEFAULT_RADIUS
from service.goals.states import YIELD

#: every invariant a chaos report counts, 0 violations included
INVARIANTS = ("single_commander", "stops_without_command", "no_nan", "goal_terminal", "outcome_matches_poses",
              "log_equals_truth", "no_collision", "cancel_honoured")
#: two trackers' commands to one robot closer than this are a double command [s]
DOUBLE_COMMAND_WINDOW = 0.1
#: a cart may move this long after its last command (the carts' command timeout) [s]
MOVE_AFTER_CMD = 0.5
#: one sim step and the pose's own delay on top of MOVE_AFTER_CMD [s]
MOVE_SLACK = 0.1
#: a command delivered this long after its stamp was computed long before it was sent [s]
STALE_COMMAND = 0.5
#: speeds below these are "not moving"
V_EPS = 1e-3  # [m/s]
OMEGA_EPS = 1e-3  # [rad/s]
#: a succeeded goal's recorded pose is within its tolerance plus this
POSE_SLACK_XY = 0.02  # [m]
POSE_SLACK_THETA = 0.05  # [rad]
#: a succeeded goal: one recorded pose within this window around its end is at the goal; the
#: tracker decides on the pose it has (a pose period or two old), the next goal may start right after
POSE_BEFORE_STATUS = 0.3  # [s] before the status
POSE_AFTER_STATUS = 0.05  # [s] after it
#: two carts' footprints (circles of the planner's default radius about M) overlap closer than this [m]
COLLISION_DISTANCE = 2.0 * DEFAULT_RADIUS
#: the carts' recorded poses are compared on a grid of this step [s]; a pose stands for its cart until
#: the next one, at most POSE_HOLD (a cart whose sim is down has no position to collide with)
COLLISION_GRID = 0.02  # [s]
POSE_HOLD = 0.25  # [s]
#: a goal canceled while its tracker was stopped has no moving command of its own stamped later than
#: this after the tracker is continued: the tracker's Zenoh session comes back (its lease expired
#: during the outage) and the service's next re-send of the cancel reaches it
CANCEL_REACTION = 3.0  # [s]
ACTIVE = frozenset({"accepted", "executing", "parking", "waiting"})
LEAVES = ("pose", "cmd", "telemetry", "status", "reference")


def _bad_constant(name: str) -> float:
    raise ValueError(f"non-finite JSON constant {name}")


def _non_finite(x: Any, path: str = "") -> str | None:
    """The path of the first non-finite number in ``x``, or None."""
    if isinstance(x, float):
        return None if math.isfinite(x) else path or "."
    if isinstance(x, dict):
        for k, v in x.items():
            if (p := _non_finite(v, f"{path}.{k}")) is not None:
                return p
    elif isinstance(x, list):
        for i, v in enumerate(x):
            if (p := _non_finite(v, f"{path}[{i}]")) is not None:
                return p
    return None


def decode(samples: list[tuple[float, str, bytes]], prefix: str) -> tuple[dict[str, list], list[dict]]:
    """Per-leaf decoded messages ``{leaf: [(t_rx, robot, dict)]}`` and the NaN/undecodable violations."""
    out: dict[str, list] = defaultdict(list)
    bad = []
    for t_rx, key, payload in samples:
        parts = key[len(prefix) + 1:].split("/")
        if len(parts) != 2 or parts[1] not in LEAVES:
            continue
        try:
            d = json.loads(payload, parse_constant=_bad_constant)
        except ValueError as exc:
            bad.append({"invariant": "no_nan", "key": key, "t_rx": t_rx, "error": str(exc)[:200]})
            continue
        if (p := _non_finite(d)) is not None:
            bad.append({"invariant": "no_nan", "key": key, "t_rx": t_rx, "path": p})
            continue
        out[parts[1]].append((t_rx, parts[0], d))
    return out, bad


def double_commands(cmds: list[tuple[float, str, dict]], fence: bool = True) -> tuple[list[dict], int]:
    """Commands of two trackers to one robot within :data:`DOUBLE_COMMAND_WINDOW` (by the command's t).

    A command whose claim epoch is older than the newest the robot has seen (from any tracker, earlier in
    time) is dropped by the robot (docs/deploy.md, "Fencing") and does not count (``fence=False``: it
    does, the raw figure).  Returns the violations and the number of such fenced-off commands.
    """
    by_robot: dict[str, list[dict]] = defaultdict(list)
    for _, robot, d in cmds:
        by_robot[robot].append(d)
    out = []
    fenced = 0
    for robot, cs in by_robot.items():
        cs.sort(key=lambda d: d["t"])
        newest = -1
        kept = []
        for d in cs:
            ep = d.get("epoch")
            if fence and ep is not None and ep < newest:
                fenced += 1
                continue
            if ep is not None:
                newest = max(newest, ep)
            kept.append(d)
        last_by: dict[str, float] = {}
        for d in kept:
            for other, t_other in last_by.items():
                if other != d["tracker"] and d["t"] - t_other < DOUBLE_COMMAND_WINDOW:
                    out.append({"invariant": "single_commander", "robot": robot, "t": d["t"],
                                "trackers": sorted({other, d["tracker"]}), "dt": d["t"] - t_other})
            last_by[d["tracker"]] = d["t"]
    return out, fenced


def moving_without_command(poses: list[tuple[float, str, dict]],
                           cmds: list[tuple[float, str, dict]]) -> list[dict]:
    """Poses showing motion more than MOVE_AFTER_CMD + MOVE_SLACK after the robot's last command.

    A command counts from its stamp, as a cart's command timeout does (:mod:`wire.stamps`: a command
    delivered late, by a tracker resumed from SIGSTOP or a router that held it, runs no longer than its
    stamp allows, and not at all if it arrives older than the timeout).  A pose counts at its stamp,
    the time its state refers to.
    """
    cmd_t: dict[str, list[float]] = defaultdict(list)
    for _, robot, d in cmds:
        cmd_t[robot].append(d["t"])
    for ts in cmd_t.values():
        ts.sort()
    out = []
    for _, robot, p in poses:
        if abs(p.get("v", 0.0)) <= V_EPS and abs(p.get("omega", 0.0)) <= OMEGA_EPS:
            continue
        ts = cmd_t.get(robot, [])
        i = bisect.bisect_right(ts, p["t"])
        last = ts[i - 1] if i else None
        if last is None or p["t"] - last > MOVE_AFTER_CMD + MOVE_SLACK:
            out.append({"invariant": "stops_without_command", "robot": robot, "t": p["t"],
                        "since_last_cmd": None if last is None else p["t"] - last,
                        "v": p.get("v"), "omega": p.get("omega")})
    return out


def _tracks(poses: list[tuple[float, str, dict]]) -> tuple[np.ndarray, dict[str, tuple[np.ndarray, ...]]]:
    """Every robot's recorded position on a :data:`COLLISION_GRID` grid: the grid (G,) [s UNIX] and
    ``robot -> (x (G,) [m], y (G,) [m], known (G,) bool)``; a pose stands for its cart until the next
    one, for at most :data:`POSE_HOLD`."""
    by_robot: dict[str, list[tuple[float, float, float]]] = defaultdict(list)
    for _, robot, p in poses:
        by_robot[robot].append((p["t"], p["x"], p["y"]))
    if not by_robot:
        return np.zeros(0), {}
    t_lo = min(min(r)[0] for r in by_robot.values())
    t_hi = max(max(r)[0] for r in by_robot.values())
    grid = np.arange(t_lo, t_hi + COLLISION_GRID, COLLISION_GRID)  # shape (G,) [s UNIX]
    where: dict[str, tuple[np.ndarray, ...]] = {}
    for robot, rows in by_robot.items():
        a = np.array(sorted(rows))  # shape (P, 3): t, x, y
        i = np.searchsorted(a[:, 0], grid, side="right") - 1
        known = (i >= 0) & (grid - a[np.maximum(i, 0), 0] <= POSE_HOLD)
        j = np.maximum(i, 0)
        where[robot] = (a[j, 1], a[j, 2], known)
    return grid, where


def _pairs(where: dict[str, tuple[np.ndarray, ...]]):
    """``(robot a, robot b, centre distance (G,) [m] where both are known, else inf)`` for every pair."""
    names = sorted(where)
    for k, ra in enumerate(names):
        for rb in names[k + 1:]:
            xa, ya, ka = where[ra]
            xb, yb, kb = where[rb]
            yield ra, rb, np.where(ka & kb, np.hypot(xa - xb, ya - yb), np.inf)


def collisions(poses: list[tuple[float, str, dict]], distance: float = COLLISION_DISTANCE) -> list[dict]:
    """Two carts' footprints overlapping: their recorded poses (by stamp, each held until the next for at
    most :data:`POSE_HOLD`) closer than ``distance`` [m] at some instant of a :data:`COLLISION_GRID`
    grid.  One violation per pair and contiguous episode, with its start, duration and closest distance."""
    grid, where = _tracks(poses)
    out = []
    for ra, rb, d in _pairs(where):
        hit = d < distance
        if not hit.any():
            continue
        edges = np.flatnonzero(np.diff(np.concatenate(([0], hit.astype(np.int8), [0]))))
        for s0, s1 in zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True):
            out.append({"invariant": "no_collision", "robots": [ra, rb], "t": float(grid[s0]),
                        "duration": float(grid[s1 - 1] - grid[s0]), "distance": float(d[s0:s1].min())})
    return out


def least_clearance(poses: list[tuple[float, str, dict]],
                    distance: float = COLLISION_DISTANCE) -> dict | None:
    """The least gap between two carts' footprints over the run: ``{"clearance": centre distance -
    distance [m], "robots", "t" [s UNIX]}`` (negative: they overlapped), or None with fewer than two
    carts ever known at once."""
    grid, where = _tracks(poses)
    best = None
    for ra, rb, d in _pairs(where):
        if d.size == 0:
            continue
        i = int(np.argmin(d))
        if np.isfinite(d[i]) and (best is None or d[i] - distance < best["clearance"]):
            best = {"clearance": round(float(d[i]) - distance, 4), "robots": [ra, rb], "t": float(grid[i])}
    return best


def cancels_honoured(cancels: list[dict], cmds: list[tuple[float, str, dict]]) -> list[dict]:
    """A cancel made while the goal's tracker was stopped is honoured: no moving command of that goal
    stamped more than :data:`CANCEL_REACTION` after the tracker was continued (``t_cont`` [s UNIX]).

    Commands a robot drops by their fleet epoch (older than the newest it has seen) do not count.
    """
    by_goal: dict[str, list[dict]] = defaultdict(list)
    newest: dict[str, list[tuple[float, int]]] = defaultdict(list)  # robot -> (t, epoch) by t
    for _, robot, d in sorted(cmds, key=lambda c: c[2]["t"]):
        if d.get("epoch") is not None:
            newest[robot].append((d["t"], d["epoch"]))
        if d.get("goal_id") is not None:
            by_goal[d["goal_id"]].append(d)
    out = []
    for c in cancels:
        epochs = newest.get(c["robot"], [])
        late = []
        for d in by_goal.get(c["goal"], []):
            if d["t"] <= c["t_cont"] + CANCEL_REACTION:
                continue
            if abs(d["v"]) <= V_EPS and abs(d["omega"]) <= OMEGA_EPS:
                continue
            seen = max((e for t, e in epochs if t < d["t"]), default=-1)
            if d.get("epoch") is not None and d["epoch"] < seen:
                continue  # fenced off
            late.append(d["t"])
        if late:
            out.append({"invariant": "cancel_honoured", "robot": c["robot"], "goal": c["goal"],
                        "moving_commands": len(late), "last_after_cont": max(late) - c["t_cont"]})
    return out


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def outcomes_match_poses(goals: list[dict], poses: list[tuple[float, str, dict]]) -> list[dict]:
    """Every goal terminal; a succeeded goal's recorded pose at its end within its tolerance."""
    by_robot: dict[str, list[tuple[float, dict]]] = defaultdict(list)
    for _, robot, p in poses:
        by_robot[robot].append((p["t"], p))
    for ps in by_robot.values():
        ps.sort(key=lambda tp: tp[0])
    out = []
    for g in goals:
        if g["state"] in ACTIVE:
            out.append({"invariant": "goal_terminal", "goal": g["id"], "state": g["state"]})
            continue
        if g["state"] != "succeeded" or g["mode"] == "point":
            continue
        ps = by_robot.get(g["robot"], [])
        ts = [t for t, _ in ps]
        lo = bisect.bisect_left(ts, g["finished_at"] - POSE_BEFORE_STATUS)
        hi = bisect.bisect_right(ts, g["finished_at"] + POSE_AFTER_STATUS)
        if lo >= hi:
            out.append({"invariant": "outcome_matches_poses", "goal": g["id"], "robot": g["robot"],
                        "why": "no pose recorded at its end", "finished_at": g["finished_at"]})
            continue
        tol_xy, tol_th = g["tolerance"]
        gx, gy, gth = g["pose"]
        errs = [(math.hypot(p["x"] - gx, p["y"] - gy), abs(_wrap(p["theta"] - gth))) for _, p in ps[lo:hi]]
        if not any(d <= tol_xy + POSE_SLACK_XY and a <= tol_th + POSE_SLACK_THETA for d, a in errs):
            d, a = min(errs)
            out.append({"invariant": "outcome_matches_poses", "goal": g["id"], "robot": g["robot"],
                        "distance": d, "heading_error": a, "finished_at": g["finished_at"]})
    return out


def log_equals_truth(goals: list[dict], truth: dict[str, dict]) -> tuple[list[dict], dict[str, int]]:
    """The goal log against the trackers' answers: every goal a tracker reports ended has the same state
    and reason in the log (or, where the tracker brings none, the log's YIELD label).  Also counts the
    goals no tracker knows, by their state in the log."""
    out = []
    unknown: dict[str, int] = defaultdict(int)
    for g in goals:
        st = truth.get(g["id"])
        if st is None or st["state"] in ACTIVE:
            if st is None:
                unknown[g["state"]] += 1
            elif g["state"] not in ACTIVE:
                out.append({"invariant": "log_equals_truth", "goal": g["id"], "log": g["state"],
                            "tracker": st["state"], "tracker_id": st.get("tracker")})
            continue
        # the log's own label of a goal (YIELD: it sends an idle cart aside) stands where the tracker brings
        # no reason
        label = g["reason"] == YIELD and st.get("reason") is None
        if g["state"] != st["state"] or (g["reason"] != st.get("reason") and not label):
            out.append({"invariant": "log_equals_truth", "goal": g["id"], "log": [g["state"], g["reason"]],
                        "tracker": [st["state"], st.get("reason")], "tracker_id": st.get("tracker")})
    return out, dict(unknown)


def stale_commands(cmds: list[tuple[float, str, dict]]) -> list[dict]:
    """Commands delivered more than STALE_COMMAND s after their stamp (a sender frozen between computing
    and sending them: a tracker SIGSTOPped mid-tick, or a router restart): a finding, not an invariant
    of the run (a cart drops such a command, :mod:`wire.stamps`)."""
    return [{"robot": robot, "tracker": d["tracker"], "t": d["t"], "late": t_rx - d["t"]}
            for t_rx, robot, d in cmds if t_rx - d["t"] > STALE_COMMAND]
