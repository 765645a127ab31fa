"""Deadlocks of waiting goals: found on the wait-for graph as soon as they form, resolved by one member
stepping aside so that another goes first.

:class:`Deadlocks` keeps the service's :class:`~traffic.waitfor.WaitForGraph`: the traffic admission
(:class:`~service.traffic.admission.Traffic`) tells it whenever a goal starts waiting, its blockers
change or it stops waiting (:meth:`Deadlocks.waits`, :meth:`Deadlocks.done`).  A wait that closes a cycle
(every member waits for the next one's place: two carts swapping ends of a dead-end corridor, a ring of
carts each heading behind the next) is recorded at once and wakes the goal pipeline, which calls
:meth:`Deadlocks.resolve` under the members' locks.

**The resolution order.**  The members are tried as the one that goes first in order of waiting age,
oldest first (the fair order); for each:

1. its goal's latest plan is taken when its cart still stands where that plan starts, else it is planned
   afresh from its cart's pose (through the standing members where they leave no other way, as the
   normal plan does);
2. the member it waits for (the next one on the cycle, which stands in its way) is to step aside: poses
   around that cart, nearest first (:data:`ASIDE_DISTANCES`, :data:`ASIDE_DIRECTIONS`), free on the map
   (``Planner.free_poses``), out of the first goal's way and meeting no other reservation (the test an
   idle cart yields by, :meth:`~service.traffic.yielding.Yielding.aside_poses`), are planned
   (exact Reeds-Shepp, reversing allowed, around the standing carts, :data:`ASIDE_PARALLEL` at a time,
   each within :data:`ASIDE_PLAN_BUDGET`) until :data:`ASIDE_PLANS` have planned or
   :data:`ASIDE_BUDGET` is spent; each one planned is tried in step 3;
3. on a copy of the schedule the step aside (a run to that pose, then standing there
   :data:`~service.traffic.standing.STAND_HOLD`) is scheduled and reserved first, then the first goal
   behind it (held at its start until the way is clear); when both fit, both are reserved on the live
   schedule in one step (nothing changed it meanwhile).

The first goal is then published (it leaves ``waiting``); the member that stepped aside keeps its own goal
``waiting`` (its detail says for whom it stepped aside), is not retried before its run ends, and is then
planned from where it stands like any waiting goal.  The rest of the cycle needs nothing more: each of
them waited for a cart that now moves.  When no member can go first (no aside pose plans, or a goal does
not fit behind the step aside) the cycle stays recorded and is tried again every :data:`RETRY_AFTER`; one
still open after :data:`GIVE_UP_AFTER` is broken by failing its youngest member's goal (``DEADLOCK``: a
wait that cannot end is worse than a clear failure the goal's owner can act on).
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from planner.errors import PlannerError
from planner.geometry import Segment
from planner.paths.cost import Reversing
from planner.paths.costaware import Timing
from planner.reference.held import hold_profile
from planner.reference.trajectory import ReferenceTrajectory
from service import errors
from service.goals.checks import CheckedGoal
from service.goals.plan import Plan, plan_goal, plan_request
from service.maps import MapStore
from service.planning import Planner, Pose3
from service.settings import Settings
from service.traffic.admission import Waiting
from service.traffic.standing import STAND_HOLD
from service.traffic.yielding import Yielding
from traffic.schedule import ScheduleOutcome, ScheduleStatus, TrafficSchedule
from traffic.waitfor import WaitForGraph
from wire.states import Mode

log = logging.getLogger("refcart.service.traffic")

#: [m] distances from the stepping cart at which aside poses are tried, nearest first
ASIDE_DISTANCES = (0.8, 1.2, 1.6, 2.0, 2.5, 3.0, 3.6)
#: [-] directions tried at each distance (evenly spread)
ASIDE_DIRECTIONS = 16
#: [-] aside poses that plan, tried at most per member that goes first
ASIDE_PLANS = 4
#: [s] wall time spent at most planning aside poses per member that goes first
ASIDE_BUDGET = 2.5
#: [s] the planning budget of one step aside (a short way: one that is not found quickly is not tried on)
ASIDE_PLAN_BUDGET = 0.5
#: [-] aside poses planned side by side (the planning pool's workers)
ASIDE_PARALLEL = 2
#: [s] a cycle no member could resolve is tried again after this
RETRY_AFTER = 2.0
#: [s] the resolution of a cycle must be done within this of its detection (the goal set by the issue)
RESOLVE_WITHIN = 5.0
#: [s] a cycle no member could resolve for this long (a park or point goal cannot step aside, nor can a
#: path goal for one: no aside pose leaves a way) is broken: its youngest member's goal fails DEADLOCK
GIVE_UP_AFTER = 20.0
#: [s] margin after a step aside's run before its goal is retried (the cart settles)
SETTLE = 0.5
#: resolutions kept for ``GET /v1/traffic``
HISTORY = 20
#: [m] a waiting goal's plan is reused when its cart stands within this of the plan's start
POSE_EPS = 0.02
HEADING_EPS = 0.05  # [rad] and its heading within this
#: how a cycle ended: resolved (a member stepped aside), or broken by itself (a member's goal canceled,
#: scheduled by its retry, or its blockers changed)
STEP_ASIDE = "STEP_ASIDE"
BROKEN = "BROKEN"
GAVE_UP = "GAVE_UP"  # no member could step aside for GIVE_UP_AFTER: the youngest member's goal failed

PoseOf = Callable[[str], Pose3]


@dataclass
class Cycle:
    """A deadlock: ``members`` in wait order (each waits for the next, the last for the first)."""

    members: tuple[str, ...]
    goals: tuple[str, ...]  # the members' waiting goal ids, in the same order
    detected_at: float  # [s UNIX]
    resolved_at: float | None = None  # [s UNIX]
    first: str | None = None  # the member that went first
    aside: str | None = None  # the member that stepped aside for it
    how: str | None = None  # STEP_ASIDE, BROKEN or GAVE_UP
    attempts: int = 0
    next_try: float = 0.0  # [s UNIX]

    @property
    def path(self) -> str:
        """The cycle as the log writes it: ``a -> b -> a``."""
        return " -> ".join((*self.members, self.members[0]))

    def to_json(self) -> dict[str, Any]:
        return {
            "members": list(self.members),
            "goals": list(self.goals),
            "detected_at": self.detected_at,
            "resolved_at": self.resolved_at,
            "seconds": None if self.resolved_at is None else self.resolved_at - self.detected_at,
            "first": self.first,
            "aside": self.aside,
            "resolution": self.how,
            "attempts": self.attempts,
        }


@dataclass(frozen=True)
class Resolved:
    """A cycle resolved on the schedule (both reservations made): what the goal pipeline publishes."""

    cycle: Cycle
    first_goal: str  # goal id of the member that goes first
    first_plan: Plan  # its plan, the reference as scheduled
    aside_goal: str  # goal id of the member that steps aside (it stays waiting)
    aside_plan: Plan  # the step aside: a run to the aside pose, then standing there
    aside_end: float  # [s UNIX] when its run ends (its goal is retried from then)
    t0: float  # [s UNIX] start of both references


class Deadlocks:
    """The wait-for graph of the waiting goals, its cycles and their resolution (module docstring).

    Parameters
    ----------
    graph : WaitForGraph
        The wait-for graph (empty at the start).
    planner : Planner
        Plans the first goal and the step aside (around the standing carts).
    maps : MapStore
        The current planning map.
    settings : Settings
        What plan requests are built from.
    """

    def __init__(self, graph: WaitForGraph, planner: Planner, maps: MapStore, settings: Settings) -> None:
        self.graph = graph
        self._planner = planner
        self._maps = maps
        self._settings = settings
        self._open: dict[frozenset[str], Cycle] = {}
        self.history: deque[Cycle] = deque(maxlen=HISTORY)
        self.detected = 0  # cycles detected
        self.resolved = 0  # cycles resolved
        self.attempts_failed = 0  # resolutions tried that found no way (tried again)
        self.broken = 0  # cycles that opened by themselves
        self.given_ups = 0  # cycles broken by failing a member's goal (GIVE_UP_AFTER)
        #: [s] an unresolved cycle is broken after this (:data:`GIVE_UP_AFTER`; tests may shorten it)
        self.give_up_after = GIVE_UP_AFTER
        self._wake: Callable[[], None] | None = None

    def on_cycle(self, wake: Callable[[], None]) -> None:
        """Call ``wake`` whenever a cycle forms (the traffic admission wakes its retry loop)."""
        self._wake = wake

    # ------------------------------------------------------------------------------ the graph
    def waits(self, robot: str, goal_id: str, blocking: Sequence[str]) -> None:
        """``robot``'s goal ``goal_id`` waits for ``blocking`` (new, or its blockers changed)."""
        cyc = self.graph.wait(robot, goal_id, blocking)
        if cyc is None:
            return
        key = frozenset(cyc)
        if key in self._open:
            return
        goals = tuple(self.graph.goal(r) or "" for r in cyc)
        c = Cycle(cyc, goals, time.time())
        self._open[key] = c
        self.detected += 1
        log.warning("deadlock: %s (goals %s)", c.path, ", ".join(goals))
        if self._wake is not None:
            self._wake()

    def done(self, robot: str, goal_id: str | None = None) -> None:
        """``robot``'s goal (``goal_id``, or whichever) no longer waits."""
        if self.graph.done(robot, goal_id):
            for key in [k for k in self._open if robot in k]:
                self._broken(key)

    def _broken(self, key: frozenset[str]) -> None:
        self._end(self._open[key], BROKEN)
        self.broken += 1

    def _end(self, c: Cycle, how: str) -> None:
        """Cycle ``c`` is over (``how``: STEP_ASIDE, BROKEN or GAVE_UP): no longer open, in the history."""
        self._open.pop(frozenset(c.members), None)
        c.resolved_at, c.how = time.time(), how
        self.history.append(c)

    def open_cycles(self, now: float) -> list[Cycle]:
        """The recorded cycles still closed whose next attempt is due at ``now`` [s UNIX]."""
        out = []
        for key, c in list(self._open.items()):
            if not self._closed(c):
                self._broken(key)
                continue
            if c.next_try <= now:
                out.append(c)
        return out

    def _closed(self, c: Cycle) -> bool:
        m = c.members
        return all(m[(i + 1) % len(m)] in self.graph.blockers(r) for i, r in enumerate(m))

    # ------------------------------------------------------------------------------ resolution
    def given_up(self, c: Cycle, now: float) -> bool:
        """Whether cycle ``c``, still open, has gone unresolved for :attr:`give_up_after` [s]."""
        return c.resolved_at is None and now - c.detected_at >= self.give_up_after

    def gave_up(self, c: Cycle, failed: str) -> None:
        """Cycle ``c`` is broken by failing the goal of its member ``failed`` (recorded in the history)."""
        c.aside = failed
        self._end(c, GAVE_UP)
        self.given_ups += 1
        log.warning("deadlock %s given up after %.1f s: %s's goal fails", "/".join(c.members),
                    c.resolved_at - c.detected_at, failed)

    async def resolve(self, c: Cycle, waiting: dict[str, Waiting], schedule: TrafficSchedule,
                      pose_of: PoseOf) -> Resolved | None:
        """Resolve cycle ``c`` on ``schedule`` (see the module docstring); None when no member could go
        first now (tried again after :data:`RETRY_AFTER`).

        Parameters
        ----------
        c : Cycle
        waiting : dict
            Robot -> its :class:`~service.traffic.admission.Waiting` goal.
        schedule : TrafficSchedule
            The live schedule: both reservations are put on it when the cycle is resolved.
        pose_of : callable
            ``pose_of(robot)``: the robot's fresh pose [m, m, rad] (raises a ServiceError when it has none).
        """
        c.attempts += 1
        members = c.members
        if not all(r in waiting for r in members):
            return None
        order = sorted(members, key=lambda r: waiting[r].since)
        for first in order:
            aside = members[(members.index(first) + 1) % len(members)]
            try:
                res = await self._first_behind_aside(c, waiting[first], waiting[aside], schedule, pose_of)
            except (errors.ServiceError, PlannerError) as exc:
                log.info("deadlock %s: %s cannot go first: %s", "/".join(members), first, exc)
                continue
            if res is not None:
                c.first, c.aside = first, aside
                self._end(c, STEP_ASIDE)
                self.resolved += 1
                log.warning("deadlock %s resolved in %.2f s: %s steps aside, %s goes first",
                            "/".join(members), c.resolved_at - c.detected_at, aside, first)
                return res
        self.attempts_failed += 1
        c.next_try = time.time() + RETRY_AFTER
        log.warning("deadlock %s: no member can go first yet (attempt %d)", "/".join(members), c.attempts)
        return None

    async def _first_behind_aside(self, c: Cycle, wf: Waiting, ws: Waiting, schedule: TrafficSchedule,
                                  pose_of: PoseOf) -> Resolved | None:
        """``wf``'s goal scheduled behind ``ws``'s cart stepping aside, or None."""
        if wf.goal.mode != Mode.PATH or ws.goal.mode != Mode.PATH:
            return None  # a region is no path to keep clear of; a step aside is a path goal's revision
        start_f, start_s = pose_of(wf.goal.robot), pose_of(ws.goal.robot)
        plan_f = wf.plan
        if plan_f is None or plan_f.reference is None or not _same_pose(plan_f.start, start_f):
            plan_f = await plan_goal(wf.goal, start_f, self._planner, self._maps.ref, self._settings)
        poses = rings(start_s)
        check = getattr(self._planner, "free_poses", None)  # the planning workers check the map
        if check is not None and poses:
            free = await check(self._maps.ref, poses)
            poses = [p for p, ok in zip(poses, free, strict=True) if ok]
        # out of the first goal's way and of every other reservation: the test yielding makes
        t, sched = time.time(), schedule.copy()
        way = await asyncio.to_thread(Yielding.way, sched, wf.goal, plan_f, t)
        poses = await asyncio.to_thread(Yielding.aside_poses, sched, ws.goal.robot, poses, way, t, len(poses))
        planned = unplanned = 0
        until = time.monotonic() + ASIDE_BUDGET
        while poses and planned < ASIDE_PLANS and time.monotonic() < until:
            batch, poses = poses[:ASIDE_PARALLEL], poses[ASIDE_PARALLEL:]  # the planners work side by side
            legs = await asyncio.gather(*(self._plan_aside(ws.goal, start_s, p) for p in batch))
            for pose, leg in zip(batch, legs, strict=True):
                if leg is None:
                    unplanned += 1
                    continue
                planned += 1
                res = await self._schedule_both(c, wf, ws, plan_f, leg, schedule)
                if res is not None:
                    return res
                log.debug("deadlock: %s's step aside to %s leaves no way for %s", ws.goal.robot, pose,
                          wf.goal.robot)
        log.info("deadlock: %s cannot step aside for %s: %d aside poses planned, none left it a way; %d did "
                 "not plan; %d not tried", ws.goal.robot, wf.goal.robot, planned, unplanned, len(poses))
        return None

    async def _plan_aside(self, goal: CheckedGoal, start: Pose3, pose: Pose3) -> ReferenceTrajectory | None:
        """The step aside of ``goal``'s cart from ``start`` to ``pose``: exact Reeds-Shepp, reversing
        allowed, around the standing carts; then standing there.  None when it does not plan."""
        # straight to the aside pose, no via: one leg, capped by the least of the goal's legs' caps
        caps = [c for c in goal.leg_v_max or () if c is not None]
        aside = dataclasses.replace(goal, pose=pose, via=(), leg_v_max=(min(caps),) if caps else None)
        req = plan_request(aside, start, self._maps.ref, self._settings)
        req = dataclasses.replace(req, timing=Timing.RS_EXACT, reversing=Reversing.ALLOWED,
                                  reverse_penalty=None, cusp_penalty=None,
                                  time_budget=min(req.time_budget, ASIDE_PLAN_BUDGET))
        try:
            out = await self._planner.plan(req)
        except (errors.ServiceError, PlannerError) as exc:
            log.debug("deadlock: step aside to %s: %s", pose, exc)
            return None
        if out.reference is None:
            return None
        ref = out.reference
        if not isinstance(ref, ReferenceTrajectory):
            return None
        return with_stand(ref, STAND_HOLD)

    async def _schedule_both(self, c: Cycle, wf: Waiting, ws: Waiting, plan_f: Plan,
                             aside: ReferenceTrajectory, schedule: TrafficSchedule) -> Resolved | None:
        """On a copy of ``schedule``: the step aside reserved first, then the first goal behind it; both
        reserved on ``schedule`` when both fit and ``schedule`` did not change meanwhile."""
        version = schedule.version
        t0 = time.time()
        outs = await asyncio.to_thread(_joint, schedule.copy(), ws.goal.robot, ws.goal_id, aside,
                                       wf.goal.robot, wf.goal_id, plan_f.reference, t0)
        if outs is None or schedule.version != version:
            return None
        out_s, out_f = outs
        schedule.commit(out_s)
        schedule.commit(out_f)
        summary = plan_f.summary.model_copy(
            update={"duration": float(out_f.reference.duration), "delay": out_f.delay}
        )
        first = Plan(plan_f.start, out_f.reference, summary)
        aside_summary = plan_f.summary.model_copy(
            update={"duration": float(out_s.reference.duration), "length": float(aside.length),
                    "delay": out_s.delay, "reverse_length": None, "cusps": len(aside.cusps)}
        )
        run_end = t0 + float(out_s.reference.duration) - STAND_HOLD
        return Resolved(c, wf.goal_id, first, ws.goal_id, Plan(aside.start, out_s.reference, aside_summary),
                        run_end + SETTLE, t0)

    # ------------------------------------------------------------------------------ JSON
    def to_json(self) -> dict[str, Any]:
        """The wait-for edges, the open cycles, the counters and the latest resolutions."""
        return {
            "edges": self.graph.to_json(),
            "cycles": [c.to_json() for c in self._open.values()],
            "detected": self.detected,
            "resolved": self.resolved,
            "attempts_failed": self.attempts_failed,
            "broken": self.broken,
            "given_up": self.given_ups,
            "recent": [c.to_json() for c in self.history],
        }


def _joint(sched: TrafficSchedule, robot_s: str, goal_s: str, aside, robot_f: str, goal_f: str, ref_f,
           t0: float) -> tuple[ScheduleOutcome, ScheduleOutcome] | None:
    """The step aside then the first goal, scheduled and reserved in turn on ``sched`` (a copy)."""
    out_s = sched.schedule(robot_s, goal_s, aside, t0)
    if out_s.status != ScheduleStatus.OK:
        log.debug("deadlock: step aside of %s: %s", robot_s, out_s.detail)
        return None
    sched.commit(out_s)
    out_f = sched.schedule(robot_f, goal_f, ref_f, t0)
    if out_f.status != ScheduleStatus.OK:
        log.debug("deadlock: %s behind it: %s", robot_f, out_f.detail)
        return None
    return out_s, out_f


def _same_pose(a: Pose3, b: Pose3) -> bool:
    """Whether a plan made from ``a`` still starts where the cart stands, ``b`` [m, m, rad]."""
    turned = abs(math.remainder(a[2] - b[2], math.tau))
    return math.hypot(a[0] - b[0], a[1] - b[1]) <= POSE_EPS and turned <= HEADING_EPS


def rings(start: Pose3) -> list[Pose3]:
    """Poses around ``start`` [m, m, rad] where its cart may step aside, nearest first, keeping its heading:
    :data:`ASIDE_DIRECTIONS` at each of :data:`ASIDE_DISTANCES`."""
    x, y, th = start
    return [(x + d * math.cos(a), y + d * math.sin(a), th)
            for d in ASIDE_DISTANCES
            for a in (2.0 * math.pi * k / ASIDE_DIRECTIONS for k in range(ASIDE_DIRECTIONS))]


def with_stand(ref: ReferenceTrajectory, hold: float) -> ReferenceTrajectory:
    """``ref`` then standing at its end for ``hold`` [s] (a zero-length segment at rest), so the tracker
    holds the cart there as it holds a standing reference."""
    segs = [*ref.segments, Segment(0.0, 1, 0.0)]
    profiles = [*ref.profiles, hold_profile(hold)]
    return ReferenceTrajectory(ref.start, ref.goal, segs, profiles, ref.limits, ref.turning_radius)
