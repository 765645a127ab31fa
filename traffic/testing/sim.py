"""Run goals through a :class:`traffic.schedule.TrafficSchedule` in simulated time (no I/O, no clock).

The reference carts follow their references exactly (the tracker's job is to stay within the margin), so
this tests the schedule itself: every goal is planned around the idle carts
(:func:`planner.maps.obstacles.obstacle_map`),
scheduled first come first served, replanned around blockers when holds and slower runs are not enough,
and waits when nothing works within the horizon, to be retried whenever the schedule changes (a goal
ends).  :func:`min_clearance` then samples every reference cart densely and returns the least distance
between footprints over the whole run.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from planner.errors import PlannerError
from planner.maps.map import Map
from planner.maps.obstacles import obstacle_map
from traffic.outcome import ScheduleStatus
from traffic.schedule import TrafficSchedule, TrafficSettings

#: Step of the dense sampling of :func:`min_clearance` [s].
DENSE_DT = 0.01

PlanFn = Callable[[tuple, tuple, Map | None], object]


@dataclass
class GoalRecord:
    """One goal of a run: when it was posted and started [s], its delay and how it was resolved."""

    robot: str
    goal: tuple[float, float, float]
    posted: float  # [s]
    status: str = "pending"
    t0: float | None = None  # [s] reference start
    duration: float | None = None  # [s] held reference
    base_duration: float | None = None  # [s] as first planned
    resolution: str | None = None
    attempts: int = 0
    detail: str = ""

    @property
    def waited(self) -> float:
        """[s] time between posting and the reference's start (waiting in WAIT)."""
        return 0.0 if self.t0 is None else self.t0 - self.posted

    @property
    def delay(self) -> float:
        """[s] held duration - planned duration (holds and slower runs)."""
        return 0.0 if self.duration is None else self.duration - (self.base_duration or 0.0)


@dataclass
class RunResult:
    """A run: its goals, each robot's references [(t0 [s], reference)], the schedule at the end."""

    goals: list[GoalRecord]
    timeline: dict[str, list[tuple[float, object]]]
    starts: dict[str, tuple[float, float, float]]
    schedule: TrafficSchedule
    latencies: list[float] = field(default_factory=list)  # [s] wall time of each schedule() call

    @property
    def makespan(self) -> float:
        """[s] time at which the last goal ends."""
        ends = [g.t0 + g.duration for g in self.goals if g.t0 is not None]
        return max(ends) if ends else 0.0

    @property
    def succeeded(self) -> bool:
        return all(g.status == "succeeded" for g in self.goals)


def run_goals(
    starts: dict[str, Sequence[float]],
    jobs: Sequence[tuple[str, Sequence[float]]],
    plan_fn: PlanFn,
    world: Map | None = None,
    settings: TrafficSettings | None = None,
    coordinate: bool = True,
    clock: Callable[[], float] | None = None,
) -> RunResult:
    """Run ``jobs`` (robot, goal pose), each robot's in order, all posted at t = 0 (first come, first served).

    ``plan_fn(start, goal, map)`` plans one goal (raising a PlannerError when it cannot).  With
    ``coordinate=False`` every goal starts at once as planned alone (the baseline without a schedule).
    ``clock`` (e.g. time.perf_counter) times each schedule() call.
    """
    sched = TrafficSchedule(settings)
    poses = {r: tuple(float(v) for v in p) for r, p in starts.items()}
    for r, p in poses.items():
        sched.set_idle(r, p, 0.0)
    queues: dict[str, list[GoalRecord]] = {r: [] for r in poses}
    records = []
    for robot, goal in jobs:
        rec = GoalRecord(robot, tuple(float(v) for v in goal), 0.0)
        queues[robot].append(rec)
        records.append(rec)
    timeline: dict[str, list[tuple[float, object]]] = {r: [] for r in poses}
    latencies: list[float] = []
    events: list[tuple[float, int, str]] = []  # (time [s], seq, robot) of goal ends
    seq = 0
    waiting: list[GoalRecord] = [q.pop(0) for q in queues.values() if q]
    waiting.sort(key=records.index)
    t = 0.0
    while waiting or events:
        still = []
        for rec in waiting:
            rec.attempts += 1
            start = poses[rec.robot]
            keep = sched.idle_keepouts(rec.robot, (start, rec.goal)) if coordinate else []
            try:
                ref = plan_fn(
                    start, rec.goal, obstacle_map(world, keep, (start, rec.goal), keep_free=(start, rec.goal))
                )
            except PlannerError as exc:
                rec.detail = f"plan: {exc}"
                still.append(rec)
                continue
            if not coordinate:
                held_ref, t0 = ref, t
            else:

                def replan(extra, start=start, rec=rec, keep=keep):
                    ends = (start, rec.goal)
                    return plan_fn(
                        start, rec.goal, obstacle_map(world, keep + list(extra), ends, keep_free=ends)
                    )

                c0 = clock() if clock else 0.0
                out = sched.schedule(rec.robot, None, ref, t, replan=replan)
                if clock:
                    latencies.append(clock() - c0)
                if out.status != ScheduleStatus.OK:
                    rec.detail = f"{out.status}: {out.detail}"
                    if out.status == ScheduleStatus.GOAL_OCCUPIED:
                        rec.status = "failed"
                        continue
                    still.append(rec)
                    continue
                sched.commit(out)
                held_ref, t0 = out.reference, t
                rec.resolution = out.resolution.value
                rec.base_duration = out.base_duration
            rec.t0, rec.duration = t0, float(held_ref.duration)
            rec.base_duration = rec.base_duration if rec.base_duration is not None else rec.duration
            rec.status = "executing"
            timeline[rec.robot].append((t0, held_ref))
            seq += 1
            heapq.heappush(events, (t0 + rec.duration, seq, rec.robot))
        waiting = still
        if not events:
            for rec in waiting:
                rec.status = "waiting"
            break
        t, _, robot = heapq.heappop(events)
        done = next(g for g in records if g.robot == robot and g.status == "executing")
        done.status = "succeeded"
        poses[robot] = done.goal
        if coordinate:
            sched.set_idle(robot, done.goal, t)
        if queues[robot]:
            nxt = queues[robot].pop(0)
            nxt.posted = t
            waiting.append(nxt)
    return RunResult(
        records,
        timeline,
        {r: tuple(p) for r, p in ((r, tuple(float(v) for v in s)) for r, s in starts.items())},
        sched,
        latencies,
    )


def positions(result: RunResult, t: np.ndarray) -> dict[str, np.ndarray]:
    """Each reference cart's (x, y) at the times ``t`` [s], shape (len(t), 2) per robot."""
    out = {}
    for robot, start in result.starts.items():
        xy = np.tile(np.array(start[:2], dtype=float), (t.shape[0], 1))
        for t0, ref in sorted(result.timeline[robot], key=lambda e: e[0]):
            sel = t >= t0
            if np.any(sel):
                s = ref.sample(np.minimum(t[sel] - t0, ref.duration))
                xy[sel] = np.column_stack([s.x, s.y])
        out[robot] = xy
    return out


def min_clearance(
    result: RunResult, radius: float, dt: float = DENSE_DT
) -> tuple[float, tuple[str, str], float]:
    """Least distance [m] between two footprints (discs of ``radius`` [m] about M) over the whole run,
    sampled every ``dt`` [s]: (clearance, the pair, the time [s]); negative is a collision."""
    t = np.arange(0.0, result.makespan + dt, dt)
    pos = positions(result, t)
    robots = sorted(pos)
    best = (math.inf, ("", ""), 0.0)
    for i, a in enumerate(robots):
        for b in robots[i + 1 :]:
            d = np.hypot(*(pos[a] - pos[b]).T) - 2.0 * radius
            k = int(np.argmin(d))
            if d[k] < best[0]:
                best = (float(d[k]), (a, b), float(t[k]))
    return best


def collisions(result: RunResult, radius: float, dt: float = DENSE_DT) -> int:
    """Number of robot pairs whose footprints overlap at some time of the run."""
    t = np.arange(0.0, result.makespan + dt, dt)
    pos = positions(result, t)
    robots = sorted(pos)
    return sum(
        bool(np.any(np.hypot(*(pos[a] - pos[b]).T) < 2.0 * radius))
        for i, a in enumerate(robots)
        for b in robots[i + 1 :]
    )
