"""Idle carts make way: an idle cart in a goal's way is sent aside by a goal of its own.

A cart that stands idle (online, no active goal, its reservation its footprint with no end) on the only way
of another cart's goal, or on that goal's pose, would block it for good: the goal would wait (``TRAFFIC``)
until its cart gave up, or be refused ``GOAL_OCCUPIED``.  :class:`Yielding` decides instead whether such a
cart may move and where to:

- **who**: the first idle cart among the blocking robots of the schedule's verdict that can go aside
  (:meth:`Yielding.movable`; one at a time, the goal's retry finds whether another must move too),
  unless the fleet's setting ``yield_idle`` is off or the robot's own forbids it
  (``PUT /v1/robots/{robot}/yielding``, e.g. a cart being loaded).  A goal is never served by more than
  :data:`YIELDS_PER_GOAL` yields, and a YIELD goal itself sends nobody aside (no cascade);
- **where** (:meth:`Yielding.move`): candidate poses on rings around the cart, nearest first
  (:meth:`Yielding.rings`: :data:`ASIDE_STEP` apart, out to ``yield_max_distance``, :data:`ASIDE_BEARINGS`
  per ring, the cart's heading kept); those free on the map (the planning workers check them all at once,
  :meth:`service.planning.Planner.free_poses`), then the first :data:`ASIDE_PLANS` whose footprint lies at
  least :data:`WAY_SLACK` clear of the blocked goal's way (its reference's swept footprint, or its park /
  point region) and, held with no end, meets no other reservation from now on
  (:meth:`Yielding.aside_poses`);
- **how**: the first candidates (at most :data:`ASIDE_PLANS`) are submitted in turn through the goal
  pipeline like any other goal (planned, scheduled, recorded, published, tracked), recorded with reason
  ``YIELD`` and ``yield_for`` naming the goal served, until one is taken.  The blocked goal stays
  ``waiting`` and is rescheduled at once behind the yield's reservation.

With ``yield_return`` on, a cart whose yield succeeded returns where it stood once the goal it made way for
has ended (another YIELD goal, :meth:`Yielding.settle`), if nothing else was asked of it meanwhile.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

import numpy as np

from control.kinematics import wrap_angle
from service import errors
from service.api.schemas import GoalIn
from service.goals.checks import CheckedGoal
from service.goals.locks import RobotLocks
from service.goals.plan import Plan
from service.goals.states import ACTIVE_STATES, GoalState
from service.goals.store import GoalStore
from service.maps import MapStore
from service.planning import Planner, Pose3
from service.robots.transport import Link
from service.settings import Settings
from traffic.reservations import Reservation, ReservationKind, idle_reservation, motion_reservation
from traffic.schedule import TrafficSchedule
from wire.payloads import DEFAULT_PARK
from wire.states import Mode

log = logging.getLogger("refcart.service.traffic")

ASIDE_STEP = 0.2  # [m] between two rings of candidate poses (the first ring is this far from the cart)
ASIDE_BEARINGS = 16  # [-] candidate poses per ring, evenly spread
#: [m] least gap between the aside footprint's reservation and the blocked goal's way (its replan may
#: stray a little from the plan the pose was chosen for)
WAY_SLACK = 0.1
ASIDE_PLANS = 4  # [-] candidate poses submitted (planned) in turn before the cart is left where it is
YIELDS_PER_GOAL = 3  # [-] yields one goal may cause (its replan may find another idle cart in its way)
_ACTIVE = frozenset(s.value for s in ACTIVE_STATES)
_WAY = "\x00way"  # the blocked goal's way, as a reservation of nobody


@dataclass(frozen=True)
class YieldFor:
    """What makes a goal a YIELD goal: the goal it makes way for, and the detail the log shows."""

    serves: str  # id of the goal it makes way for
    detail: str


#: Submits a goal through the goal pipeline: ``(robot, body, yield_for) -> goal id``.
Submit = Callable[[str, GoalIn, YieldFor], Awaitable[str]]


@dataclass(frozen=True)
class Move:
    """An idle cart that can go aside: where it stands and where it may go."""

    robot: str
    at: Pose3  # (x [m], y [m], theta [rad]) where it stands
    poses: tuple[Pose3, ...]  # aside poses, nearest first (at most ASIDE_PLANS): free and out of the way


@dataclass(frozen=True)
class Aside:
    """A cart sent aside: where it stood, to return there (``yield_return``)."""

    goal_id: str  # the YIELD goal's id
    robot: str
    serves: str  # the goal it made way for
    home: Pose3  # (x [m], y [m], theta [rad]) where it stood


class Yielding:
    """Decides which idle carts make way for a goal and where they go (see the module docstring).

    Parameters
    ----------
    schedule : callable
        Returns the live :class:`~traffic.schedule.TrafficSchedule` (the traffic admission's).
    store : GoalStore
        The goal log: whether a cart has an active goal, and a YIELD goal's state.
    link : Link
        The robots' transport: online robots and their poses.
    planner : Planner
        Checks candidate poses against the map (:meth:`~service.planning.Planner.free_poses`).
    maps : MapStore
        The current planning map.
    settings : Settings
        ``yield_idle``, ``yield_return``, ``yield_max_distance``.
    locks : RobotLocks
        A cart whose lock is held has a goal being planned or published: it is not idle.
    """

    def __init__(self, schedule: Callable[[], TrafficSchedule], store: GoalStore, link: Link,
                 planner: Planner, maps: MapStore, settings: Settings, locks: RobotLocks) -> None:
        self._schedule = schedule
        self._store = store
        self._link = link
        self._planner = planner
        self._maps = maps
        self._settings = settings
        self._locks = locks
        self.forbidden: set[str] = set()  # robots that may not be sent aside (their own setting)
        self.served: dict[str, int] = {}  # active goal id -> yields made for it
        self.asides: dict[str, Aside] = {}  # YIELD goal id -> the cart sent aside, until it can return
        # active goal id -> the schedule's version when no cart could be sent aside for it: not searched
        # again (at every retry) until the schedule changes
        self._tried: dict[str, int] = {}
        self.yields = 0  # [-] YIELD goals submitted

    # ------------------------------------------------------------------------------------ settings
    def allowed(self, robot: str) -> bool:
        """The robot's own setting (default True)."""
        return robot not in self.forbidden

    def may_yield(self, robot: str) -> bool:
        """The fleet's setting and the robot's own: whether it is sent aside when in a goal's way."""
        return self._settings.yield_idle and self.allowed(robot)

    def set_allowed(self, robot: str, allowed: bool) -> None:
        """Forbid (``allowed`` False) or allow again sending ``robot`` aside (every waiting goal is searched
        for again)."""
        self._tried.clear()
        if allowed:
            self.forbidden.discard(robot)
        else:
            self.forbidden.add(robot)

    # -------------------------------------------------------------------------------------- who
    def movable(self, robot: str, blocking: tuple[str, ...]) -> tuple[str, ...]:
        """The robots of ``blocking`` that can be sent aside for a goal of ``robot``: allowed to yield
        (:meth:`may_yield`), online with a pose, no active goal (nor one being planned: its lock is free),
        their reservation their idle footprint."""
        t = self._link()
        if t is None:
            return ()
        sched = self._schedule()
        out = []
        for other in dict.fromkeys(blocking):
            if other == robot or not self.may_yield(other) or self._locks(other).locked():
                continue
            info = t.robot(other)
            res = sched.get(other)
            if info is None or not info.online or info.pose is None or res is None:
                continue
            if res.kind != ReservationKind.IDLE or self._store.active_for(other) is not None:
                continue
            out.append(other)
        return tuple(out)

    # ------------------------------------------------------------------------------------ where
    @staticmethod
    def way(sched: TrafficSchedule, goal: CheckedGoal, plan: Plan, t: float) -> Reservation:
        """What the blocked goal needs free, from ``t`` [s UNIX] on: its reference's swept footprint (a
        path goal), or the region its closed loop sweeps (park, point; the schedule's envelopes are
        cached, so a region just admitted is not simulated again)."""
        if goal.mode == Mode.PATH and plan.reference is not None:
            return motion_reservation(_WAY, None, plan.reference, t, sched.grid, sched.settings.base_radius)
        if goal.mode == Mode.PARK:
            amplitude = float(DEFAULT_PARK["amplitude"])
            return sched.park_region(_WAY, None, plan.start, goal.pose, amplitude, t, goal.law.spec)
        return sched.point_region(_WAY, None, plan.start, goal.pose, goal.law.d, t, goal.law.spec)

    def rings(self, at: Pose3) -> list[Pose3]:
        """The candidate poses around ``at`` (x [m], y [m], theta [rad]), nearest first: rings
        :data:`ASIDE_STEP` apart out to ``yield_max_distance``, :data:`ASIDE_BEARINGS` per ring, the
        heading kept."""
        x, y, theta = at
        rings = int(self._settings.yield_max_distance / ASIDE_STEP + 1e-9)
        return [(x + i * ASIDE_STEP * math.cos(b), y + i * ASIDE_STEP * math.sin(b), wrap_angle(theta))
                for i in range(1, rings + 1)
                for b in (2.0 * math.pi * j / ASIDE_BEARINGS for j in range(ASIDE_BEARINGS))]

    @staticmethod
    def aside_poses(sched: TrafficSchedule, robot: str, poses: list[Pose3], way: Reservation, t: float,
                    limit: int = ASIDE_PLANS) -> list[Pose3]:
        """The first ``limit`` of ``poses`` (in order) out of ``way``: ``robot``'s footprint there lies
        :data:`WAY_SLACK` clear of every capsule of ``way`` (all at once) and meets no other reservation of
        ``sched`` from ``t`` [s UNIX] on (held with no end, the exact conflict test).  Touches no shared
        state: it runs on a worker thread, against a copy of the schedule."""
        if not poses:
            return []
        base = sched.settings.base_radius
        caps, rads = [], []
        for tr in way.tracks:
            caps += [tr.head, tr.tail]
            rads += [tr.head_radius, tr.tail_radius]
            if tr.segs.size:
                caps.extend(tr.segs)
                rads.extend(np.broadcast_to(np.asarray(tr.radius, dtype=float), (len(tr.segs),)))
        gap = _point_capsule_gap(np.array([p[:2] for p in poses], dtype=float), np.stack(caps),
                                 np.asarray(rads, dtype=float)) - base
        out = []
        for pose, g in zip(poses, gap, strict=True):
            if g >= WAY_SLACK and not sched.conflicts(idle_reservation(robot, pose, t, base), t):
                out.append(pose)
                if len(out) >= limit:
                    break
        return out

    # -------------------------------------------------------------------------------------- how
    async def move(self, goal: CheckedGoal, plan: Plan, blocking: tuple[str, ...]) -> Move | None:
        """The first idle cart of ``blocking`` (in the order the schedule met them) that can go out of the
        way of ``goal`` (as planned, ``plan``), with its nearest :data:`ASIDE_PLANS` aside poses: free on
        the map (:meth:`_free`, all the :meth:`rings` at once), then out of the way (:meth:`aside_poses`);
        None when none can (nothing is submitted: the pipeline answers a held goal pose 409 then)."""
        for robot in self.movable(goal.robot, blocking):
            t = time.time()
            sched = self._schedule().copy()  # the candidates are tested on a thread
            head = sched.get(robot).tracks[0].head[0]
            info = self._link.require().robot(robot)
            at = (float(head[0]), float(head[1]), float(info.pose.theta) if info and info.pose else 0.0)
            candidates = self.rings(at)
            try:
                free = await self._free(candidates)
            except errors.ServiceError as exc:
                log.info("%s is in %s's way: the map check failed: %s", robot, goal.robot, exc)
                continue
            candidates = [p for p, ok in zip(candidates, free, strict=True) if ok]
            way = await asyncio.to_thread(self.way, sched, goal, plan, t)
            poses = await asyncio.to_thread(self.aside_poses, sched, robot, candidates, way, t)
            if poses:
                return Move(robot, at, tuple(poses))
            log.info("%s stands in the way of %s's goal: no free pose aside within %.1f m", robot, goal.robot,
                     self._settings.yield_max_distance)
        return None

    async def _free(self, poses: list[Pose3]) -> list[bool]:
        """Whether each pose is free on the map (the planning workers check; a planner that cannot, such as
        a test's, leaves it to the plan)."""
        check = getattr(self._planner, "free_poses", None)
        if check is None or not poses:
            return [True] * len(poses)
        return await check(self._maps.ref, poses)

    async def make_way(self, goal_id: str, goal: CheckedGoal, plan: Plan, blocking: tuple[str, ...],
                       submit: Submit, move: Move | None = None) -> list[tuple[str, str]]:
        """Send aside the first idle cart of ``blocking`` that can go out of the way of goal ``goal_id``
        (waiting): its :meth:`move` (``move``, when the caller found it already), the aside poses
        submitted in turn as YIELD goals (``submit``, the goal pipeline's) until one is taken.  One cart
        at a time: the goal's retry, behind it, finds whether another must move too (a ring of carts
        closing a goal off needs only one gap).

        Returns
        -------
        list of (str, str)
            (robot, YIELD goal id) of the cart sent aside; empty when none could be (the goal waits).
        """
        row = self._store.get(goal_id)
        if row is None or row.get("yield_for") is not None or row["state"] != GoalState.WAITING.value:
            return []  # a YIELD goal sends nobody aside
        version = self._schedule().version
        if self.served.get(goal_id, 0) >= YIELDS_PER_GOAL or self._tried.get(goal_id) == version:
            return []  # enough yields for it, or nothing changed since no cart could go aside for it
        move = move or await self.move(goal, plan, blocking)
        yid = None if move is None else await self._send_aside(move, goal_id, goal.robot, submit)
        if yid is None:
            self._tried[goal_id] = version
            return []
        self._tried.pop(goal_id, None)
        return [(move.robot, yid)]

    async def _send_aside(self, move: Move, goal_id: str, owner: str, submit: Submit) -> str | None:
        """Submit ``move``'s poses in turn as YIELD goals for ``goal_id`` until the pipeline takes one;
        its id, or None."""
        for pose in move.poses:
            why = YieldFor(goal_id, f"making way for goal {goal_id} of {owner}")
            try:
                yid = await submit(move.robot, GoalIn(pose=pose), why)
            except errors.ServiceError as exc:
                log.info("%s could not go aside to (%.2f, %.2f): %s", move.robot, pose[0], pose[1], exc)
                continue
            self.served[goal_id] = self.served.get(goal_id, 0) + 1
            self.yields += 1
            self.asides[yid] = Aside(yid, move.robot, goal_id, move.at)
            log.info("%s makes way for goal %s of %s: goal %s to (%.2f, %.2f)", move.robot, goal_id, owner,
                     yid, pose[0], pose[1])
            return yid
        return None

    # ----------------------------------------------------------------------------------- return
    async def settle(self, submit: Submit) -> None:
        """Forget what no longer needs following, and (``yield_return``) send back where it stood each
        cart whose yield succeeded, once the goal it made way for has ended and nothing else was asked of
        the cart since (another YIELD goal, through ``submit``)."""
        for book in (self.served, self._tried):
            for gid in [g for g in book if (self._store.get(g) or {}).get("state") not in _ACTIVE]:
                del book[gid]
        for yid, aside in list(self.asides.items()):
            mine = self._store.get(yid)
            if mine is not None and mine["state"] in _ACTIVE:
                continue  # still on its way aside
            if mine is None or mine["state"] != GoalState.SUCCEEDED.value or not self._settings.yield_return:
                del self.asides[yid]
                continue
            served = self._store.get(aside.serves)
            if served is not None and served["state"] in _ACTIVE:
                continue  # it returns once the goal it made way for has ended
            del self.asides[yid]
            if self._store.newest_id(aside.robot) != yid or not self.may_yield(aside.robot):
                continue  # something else was asked of it since, or it may not move now
            why = YieldFor(aside.serves, f"returning where it stood before it made way for {aside.serves}")
            try:
                await submit(aside.robot, GoalIn(pose=aside.home), why)
            except errors.ServiceError as exc:
                log.info("%s does not return where it stood: %s", aside.robot, exc)


def _point_capsule_gap(pts: np.ndarray, caps: np.ndarray, rads: np.ndarray) -> np.ndarray:
    """[m] least gap of each point (C, 2) to the capsules (M, 2, 2) of radii (M,): the distance to the
    nearest capsule's segment less its radius, shape (C,) (every pair at once)."""
    a, ab = caps[None, :, 0], caps[None, :, 1] - caps[None, :, 0]  # (1, M, 2)
    ap = pts[:, None, :] - a  # (C, M, 2)
    den = np.maximum((ab * ab).sum(-1), 1e-18)
    u = np.clip((ap * ab).sum(-1) / den, 0.0, 1.0)
    d = np.hypot(*np.moveaxis(ap - u[..., None] * ab, -1, 0))
    return (d - rads[None]).min(axis=1)
