"""The traffic admission: the service's live schedule (:mod:`traffic.schedule`), so goals never make carts
collide.

The runtime owns one :class:`Traffic`.  It keeps, per robot, the reservation of what the robot will do:

- an executing goal reserves its reference's swept footprint over absolute time (its final footprint held
  after it); a park or point goal what its closed loop sweeps from the cart's pose, simulated
  (:mod:`traffic.envelope`, off the event loop), widened by footprint and margin;
- an idle, stopped or undriven online robot reserves its current footprint, with no end (from its
  poses); a robot that goes offline keeps its reservation where it stands;
- a cart *parked* by a path or park goal that succeeded (its tracker stopped it within the goal's position
  tolerance, and holds and reports it ``DRIFT`` if it leaves the at-rest margin, :mod:`tracker.rest`)
  reserves its footprint plus that at-rest margin only (:func:`control.loop.rest_margin`: tolerance plus the
  tracker's stand-still bound, 2 cm at the default tolerance) about the goal, so carts park side by side at
  0.6 m; a path goal's final footprint is compared with the others' at rest too
  (:meth:`TrafficSchedule.occupants`).  A parked cart reported drifted, or whose pose leaves that margin,
  reserves what it really occupies: its footprint plus the moving margin where it is
  (:meth:`Traffic.note_pose`, :meth:`Traffic.note_telemetry`).

A new goal is planned around the idle carts (:class:`~service.traffic.keepouts.KeepoutPlanner` adds their
keepouts to every plan request), then :meth:`Traffic.admit` times it against the moving reservations,
first come, first served: holds at rest points, slower runs, a replan around the blockers.  A goal whose
final pose lies in another cart's held footprint is a 409 ``GOAL_OCCUPIED`` naming the cart, unless that
cart is idle and may make way (:mod:`service.traffic.yielding`: the goal then waits for it).  A goal that
cannot be scheduled within the horizon must wait: the goal pipeline (:mod:`service.goals.pipeline`)
records it ``waiting`` (reason ``TRAFFIC``, the detail names the blocking robots), keeps it here
(:attr:`Traffic.waiting`) and retries it whenever the schedule changes (a goal ends, a cart is canceled)
and every :data:`RETRY_PERIOD`.  A held cart's new reservation makes the goals it meets wait (the
pipeline's ``retime``).  A cart whose tracker went silent while driving a path (no report for
:data:`traffic.held.SILENT_AFTER`) is held too: it reserves the hull where it was last reported and the rest
of its path, with no end, until the tracker speaks again or the goal ends (checked by
:meth:`Traffic.expire_holds` and before every admission).  When a
goal ends, what is left of its reservation is replaced in one step (no
gap): succeeded by the cart's footprint where it stands, canceled/preempted/failed by the hull of where
it may still brake.

With ``Settings.traffic`` False there is no coordination: :meth:`Traffic.admit` accepts every goal as
planned and reserves nothing for it, and holds re-time nothing (the idle carts' reservations still follow
their poses, for ``GET /v1/traffic``).  Carts may then collide; it is the baseline the lifelong benchmark
measures the schedule against.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from planner.errors import PlannerError
from planner.limits import Limits
from service import errors
from service.goals.checks import CheckedGoal
from service.goals.plan import Plan, plan_request, via_passes
from service.goals.states import GoalState
from service.goals.store import GoalStore
from service.maps import MapStore
from service.planning import Planner, Pose3
from service.robots.transport import Link
from service.settings import Settings
from service.traffic import fairness
from traffic.held import HOLD_LOOKAHEAD, HeldCarts
from traffic.reservations import Reservation, ReservationKind, idle_reservation
from traffic.schedule import Keepout, ScheduleOutcome, ScheduleStatus, TrafficSchedule
from wire.payloads import DEFAULT_PARK
from wire.states import Mode, Reason

log = logging.getLogger("refcart.service.traffic")

RETRY_PERIOD = 2.0  # [s] a waiting goal is retried at least this often (the horizon moves with time)
POSE_EPS = 0.02  # [m] an idle robot's reservation follows its pose when it moved more than this
#: [s] after a goal ends early, its braking hull is kept this long before the cart's pose replaces it.
SETTLE_TIME = 3.0
TRAFFIC = "TRAFFIC"  # reason of a waiting goal
#: [s] while a cart is held, its reservation's look-ahead is checked this often (reports may stop).
HOLD_CHECK = 0.25 * HOLD_LOOKAHEAD
#: [-] times a goal is timed on a worker thread against a copy of the schedule before, the schedule having
#: changed under each, it is timed on the event loop against the live one (:meth:`Traffic.admit`)
OFF_LOOP_ATTEMPTS = 3


@dataclass
class Admission:
    """A goal through the schedule: OK (reference retimed, reservation made) or WAIT."""

    waiting: bool
    plan: Plan
    t0: float  # [s] absolute start of the reference
    outcome: ScheduleOutcome | None = None
    detail: str = ""
    blocking: tuple[str, ...] = ()


@dataclass
class Waiting:
    """A goal in state ``waiting``: what rescheduling it needs."""

    goal_id: str
    goal: CheckedGoal
    since: float  # [s] UNIX time it started waiting
    blocking: tuple[str, ...] = ()
    detail: str = ""
    stand_until: float | None = None  # [s] end of the standing reference of a goal re-timed in place
    stranded_since: float | None = None  # [s] UNIX time its robot was first found without a fresh pose
    plan: Plan | None = None  # its latest plan (the way its fairness keeps clear, :mod:`.fairness`)
    resume_at: float | None = None  # [s UNIX] not retried before (its cart steps aside for a deadlock)


class WaitObserver(Protocol):
    """Told of every wait and its end (:class:`service.traffic.deadlock.Deadlocks`: the wait-for graph)."""

    def waits(self, robot: str, goal_id: str, blocking: Sequence[str]) -> None: ...

    def done(self, robot: str, goal_id: str | None = None) -> None: ...

    def to_json(self) -> dict[str, Any]: ...


#: Makes an active goal wait because a held cart's reservation met it: ``(admission, goal, goal id)``,
#: the admission saying why (detail, blocking) and with which plan (the goal pipeline's ``retime``).
Retime = Callable[[Admission, CheckedGoal, str], None]


class Traffic:
    """The live schedule of the service (see the module docstring).

    Parameters
    ----------
    schedule : TrafficSchedule
        The reservations (shared with :class:`~service.traffic.keepouts.KeepoutPlanner`).
    store : GoalStore
        The goal log: the active goal of a cart a hold meets.
    link : Link
        The robots' transport: the online robots and their latest poses.
    planner : Planner
        Replans a goal around the carts that block it.
    maps : MapStore
        The current planning map.
    settings : Settings
        What a replan's request is built from (:func:`service.goals.plan.plan_request`).
    waits : WaitObserver, optional
        Told of every wait, its blockers and its end: the wait-for graph
        (:class:`~service.traffic.deadlock.Deadlocks`); None keeps none.
    """

    def __init__(self, schedule: TrafficSchedule, store: GoalStore, link: Link, planner: Planner,
                 maps: MapStore, settings: Settings, waits: WaitObserver | None = None) -> None:
        self.waits = waits
        self.schedule = schedule
        self._store = store
        self._link = link
        self._planner = planner
        self._maps = maps
        self._settings = settings
        self.waiting: dict[str, Waiting] = {}
        self.paused: set[str] = set()  # robots paused (GoalPipeline.pause): their goals are never retried
        self._changed: asyncio.Event | None = None
        # robot -> ([s UNIX] time its goal ended early, the reservation that goal left): the mark holds for
        # that reservation only, so a later goal's region is never taken for what an ended goal left
        self._released: dict[str, tuple[float, Reservation]] = {}
        self.held = HeldCarts(self.schedule.grid, self.schedule.settings.base_radius)
        self._admitted: dict[str, tuple[CheckedGoal, Plan]] = {}  # robot -> just admitted
        self._goals: dict[str, tuple[CheckedGoal, Plan]] = {}  # active goal id -> the same
        self.retimed = 0  # goals re-timed (made to wait) because a held cart's reservation met theirs
        self.drifts = 0  # [-] parked carts that left their at-rest margin (reserved where they are since)
        # robot -> (held robot, its hold's start [s]): the BEHIND hold that re-timed the robot's goal, which
        # waits (its retry deferred) until that hold ends and is never re-timed by it again
        self._deferred: dict[str, tuple[str, float]] = {}
        self.revs: dict[str, int] = {}  # active goal id -> revision of its reference last published
        self.enabled = settings.traffic  # False: no coordination (see the module docstring)

    # ------------------------------------------------------------------------------ reservations
    def note_pose(self, robot: str, pose: dict[str, Any]) -> None:
        """A robot's pose: an undriven robot's reservation follows it; a parked cart's stays where it parked
        while the pose lies within its at-rest margin, and grows to the moving margin where the pose is once
        one stamped after it parked does not (:meth:`_drifted`)."""
        cur = self.schedule.get(robot)
        now = time.time()
        if cur is not None and cur.kind == ReservationKind.MOTION:
            return
        if cur is not None and cur.kind == ReservationKind.REGION:
            mark = self._released.get(robot)
            if mark is not None and mark[1] is not cur:
                del self._released[robot]  # the reservation it was made for was replaced since
                mark = None
            if mark is None or now - mark[0] < SETTLE_TIME:
                return  # a park / point goal's region, or a cart still braking
        try:
            x, y, th = float(pose["x"]), float(pose["y"]), float(pose.get("theta", 0.0))
        except (KeyError, TypeError, ValueError):
            return
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(th)):
            return  # never a NaN in the schedule (it would compare as "no conflict")
        if cur is not None and cur.kind == ReservationKind.IDLE:
            hx, hy = cur.tracks[0].head[0]
            off = math.hypot(x - hx, y - hy)
            if cur.rest_radius is not None:  # parked: held where it parked while within its margin
                stamp = pose.get("t", math.inf)  # a pose stamped before it parked may lie behind its goal
                late = not isinstance(stamp, int | float) or stamp > cur.t_start
                if late and off > cur.rest_radius - self.schedule.settings.footprint_radius:
                    self._drifted(robot, (x, y, th), None)
                return
            if off <= POSE_EPS:
                return
        self._released.pop(robot, None)
        self.schedule.set_idle(robot, (x, y, th), now)

    def hold_silent(self, retime: Retime | None = None) -> None:
        """Hold where they may be the carts whose tracker went silent while driving a path
        (:meth:`HeldCarts.silent`): each reserves the rest of its path with no end until the tracker speaks
        again, and the goals it now meets are re-timed with ``retime`` (None: only the reservation is put;
        the goals waiting are rescheduled around it)."""
        if not self.enabled:
            return
        now = time.time()
        if len(self.held.last_heard) > len(self.schedule):
            self.held.prune({r.robot for r in self.schedule})
        for cur in self.schedule:
            started = self.held.silences
            try:
                res = self.held.silent(cur.robot, cur, now)
            except (PlannerError, KeyError, TypeError, ValueError) as exc:
                log.warning("%s: silence not followed: %s", cur.robot, exc)
                continue
            if res is None:
                continue
            if self.held.silences > started:
                log.warning("%s: no report from its tracker for %.2f s: held where it may stand", cur.robot,
                            now - self.held.last_heard[cur.robot][0])
            self._apply_hold(cur.robot, res, retime)

    def sync_robots(self) -> None:
        """Reserve every online robot the schedule does not know yet (at its latest pose)."""
        t = self._link()
        if t is None:
            return
        for info in t.robots():
            if info.online and info.pose is not None and self.schedule.get(info.id) is None:
                self.schedule.set_idle(info.id, (info.pose.x, info.pose.y, info.pose.theta), time.time())

    def goal_ended(self, robot: str, goal_id: str | None, state: str) -> None:
        """A goal left the active states: replace what is left of its reservation in one step (a path or park
        goal that succeeded: the cart parked at its goal, :meth:`TrafficSchedule.set_rest`)."""
        cur = self.schedule.get(robot)
        self.forget(goal_id)
        ended = self._goals.pop(goal_id, None)
        self.revs.pop(goal_id, None)
        if cur is None or (goal_id is not None and cur.goal_id not in (None, goal_id)):
            return  # the robot's reservation belongs to a newer goal
        if cur.goal_id is None and cur.kind != ReservationKind.IDLE:
            return  # a goal's motion or region admitted and not named yet: the next goal, being recorded
        if cur.kind == ReservationKind.IDLE and cur.rest_radius is not None and cur.goal_id == goal_id:
            return  # parked by this goal already: a repeat of its end (reconciliation) leaves it parked
        t = self._link()
        info = t.robot(robot) if t else None
        now = time.time()
        hold = self.held.holds.get(robot)
        self.held.forget(robot)
        if hold is not None and cur.kind == ReservationKind.REGION and state != GoalState.SUCCEEDED.value:
            self._released[robot] = (now, cur)  # a pose hold's hull stays until the cart reports again
            self.changed()
            return
        if info is not None and info.pose is not None:
            pose = (info.pose.x, info.pose.y, info.pose.theta)
        elif cur.kind == ReservationKind.MOTION and cur.reference is not None:
            s = cur.reference.sample(min(max(now - cur.t0, 0.0), cur.reference.duration))
            pose = (float(s.x), float(s.y), float(s.theta))
        else:
            return
        parked = ended[0] if ended is not None and ended[0].mode in (Mode.PATH, Mode.PARK) else None
        if state == GoalState.SUCCEEDED.value and parked is not None:
            self.schedule.set_rest(robot, parked.pose[:2], now, parked.tolerance[0], goal_id)
        elif state == GoalState.SUCCEEDED.value or cur.kind != ReservationKind.MOTION:
            self.schedule.set_idle(robot, pose, now, goal_id)
        else:
            speed = 0.0
            if cur.reference is not None:
                speed = abs(
                    float(cur.reference.sample(min(max(now - cur.t0, 0.0), cur.reference.duration)).v)
                )
            left = self.schedule.release(
                robot, now, pose, speed=speed, limits=getattr(cur.reference, "limits", None)
            )
            self._released[robot] = (now, left)
        self.changed()

    def forget(self, goal_id: str | None) -> None:
        """Drop a goal from the waiting list (canceled, preempted, aborted)."""
        if goal_id is not None and (w := self.waiting.pop(goal_id, None)) is not None:
            self._ended_wait(w)
            self.changed()

    def changed(self) -> None:
        """The schedule changed: wake the rescheduling of waiting goals."""
        if self._changed is not None:
            self._changed.set()

    # ------------------------------------------------------------------------------------ goals
    async def admit(self, goal: CheckedGoal, plan: Plan) -> Admission:
        """Schedule a planned goal now; OK reserves the outcome as timed (no change of the schedule in
        between, :meth:`_timed`), WAIT reserves nothing.

        Raises GoalOccupied (409) when the final pose lies in another cart's held footprint.  With the
        schedule off (:attr:`enabled` False) every goal is OK as planned and nothing is reserved.
        """
        if not self.enabled:
            return Admission(False, plan, time.time(), None)
        self.sync_robots()
        self.hold_silent()  # a cart whose tracker went silent is held before anything is scheduled by it
        sched = self.schedule
        robot = goal.robot
        t0 = time.time()
        if goal.mode != Mode.PATH:  # its region is a simulation of the closed loop: off the event loop
            region = await asyncio.to_thread(self._region, goal, plan, t0)
            # the reference starts once its region is known: simulating it takes a while on a loaded
            # machine, and a start taken before could lie further back than the trackers take (T0_PAST_MAX)
            t0 = time.time()
            return self._admit_region(goal, plan, t0, dataclasses.replace(region, t_start=t0))
        ref = plan.reference
        rest_tol = float(goal.tolerance[0])  # a path goal parks its cart within it (tracker.rest)
        out = await self._timed(robot, ref, t0, rest_tol)
        if out.status == ScheduleStatus.WAIT and out.blocking:
            keep = sched.blocker_keepouts(out.blocking, ref.start, ref.goal, ref.limits, t0=t0)
            replanned = await self._replan(goal, plan, keep)
            if replanned is not None:
                t0 = time.time()
                plan = replanned
                out = await self._timed(robot, plan.reference, t0, rest_tol)
                if out.status == ScheduleStatus.OK:
                    out.resolution = type(out.resolution)("REPLAN")
        if out.status == ScheduleStatus.GOAL_OCCUPIED:
            raise errors.GoalOccupied(f"the goal lies in the footprint of {', '.join(out.blocking)}",
                                      out.blocking)
        if out.status == ScheduleStatus.WAIT:
            return Admission(True, plan, t0, out, out.detail, out.blocking)
        behind = fairness.behind(goal, out.reservation, self._unpaused(), sched, t0)
        if behind is not None:
            return Admission(True, plan, t0, None, fairness.detail(behind, t0), (behind.goal.robot,))
        sched.commit(out)
        self._deferred.pop(robot, None)  # a goal of its own from now: re-timed afresh by any hold
        summary = plan.summary.model_copy(
            update={"duration": float(out.reference.duration), "delay": out.delay}
        )
        self._admitted[robot] = (goal, plan)
        return Admission(False, Plan(plan.start, out.reference, summary), t0, out)

    async def _timed(self, robot: str, ref: Any, t0: float, rest_tol: float | None = None) -> ScheduleOutcome:
        """:meth:`TrafficSchedule.schedule` of ``ref`` from ``t0`` [s UNIX], timed on a worker thread
        against a copy of the schedule (a long reference takes a while, and the event loop must go on; its
        final pose parked within ``rest_tol`` [m], :meth:`TrafficSchedule.schedule`),
        and returned only when the live schedule did not change meanwhile, so committing it on the loop
        is as if it had been timed there; after :data:`OFF_LOOP_ATTEMPTS` changes it is timed on the loop.
        """
        sched = self.schedule
        for _ in range(OFF_LOOP_ATTEMPTS):
            version = sched.version
            out = await asyncio.to_thread(sched.copy().schedule, robot, None, ref, t0, None, rest_tol)
            if sched.version == version:
                return out
        return sched.schedule(robot, None, ref, t0, rest_tol=rest_tol)


    def _region(self, goal: CheckedGoal, plan: Plan, t0: float) -> Reservation:
        """A park or point goal's region: what its closed loop sweeps from the start (the goal's law, or
        the tracker's default law of the mode and its d)."""
        sched = self.schedule
        if goal.mode == Mode.PARK:
            amplitude = float(DEFAULT_PARK["amplitude"])  # the tracker's default parking amplitude
            return sched.park_region(goal.robot, None, plan.start, goal.pose, amplitude, t0, goal.law.spec)
        return sched.point_region(goal.robot, None, plan.start, goal.pose, goal.law.d, t0, goal.law.spec)

    def _admit_region(self, goal: CheckedGoal, plan: Plan, t0: float, res: Reservation) -> Admission:
        sched = self.schedule
        rest_tol = float(goal.tolerance[0]) if goal.mode == Mode.PARK else None  # N's, for a point goal
        occupied = sched.occupants(goal.robot, goal.pose, t0, plan.start, rest_tol)
        if occupied:
            raise errors.GoalOccupied(f"the goal lies in the footprint of {', '.join(occupied)}",
                                      tuple(occupied))
        hits = sched.region_conflicts(res, plan.start, t0)
        if hits:
            blocking = tuple(dict.fromkeys(h[0] for h in hits))
            return Admission(
                True, plan, t0, None, f"its region meets the reservations of {', '.join(blocking)}", blocking
            )
        behind = fairness.behind(goal, res, self._unpaused(), sched, t0)
        if behind is not None:
            return Admission(True, plan, t0, None, fairness.detail(behind, t0), (behind.goal.robot,))
        sched.put(res)
        self._deferred.pop(goal.robot, None)
        self._admitted[goal.robot] = (goal, plan)
        return Admission(False, plan, t0, None)

    async def _replan(self, goal: CheckedGoal, plan: Plan, keepouts: list[Keepout]) -> Plan | None:
        """``plan`` replanned with the blockers' ``keepouts`` added; None when no other way is found."""
        if not keepouts:
            return None
        req = plan_request(goal, plan.start, self._maps.ref, self._settings)
        extra = tuple((k.x, k.y, k.clearance) for k in keepouts)
        try:
            res = await self._planner.plan(dataclasses.replace(req, keepouts=extra))
        except (errors.ServiceError, PlannerError):
            return None
        summary = plan.summary.model_copy(
            update={
                "duration": res.duration,
                "length": res.length,
                "reverse_length": res.reverse_length,
                "cusps": res.cusps,
                "via": via_passes(res),
            }
        )
        return Plan(plan.start, res.reference, summary)

    def _unpaused(self) -> list[Waiting]:
        """The waiting goals of robots not paused (a paused goal's age gives it no way ahead of others)."""
        return [w for w in self.waiting.values() if w.goal.robot not in self.paused]

    def goal_of(self, goal_id: str) -> tuple[CheckedGoal, Plan] | None:
        """The checked goal and plan of an admitted goal (None: not admitted by this schedule, or ended)."""
        return self._goals.get(goal_id)

    def reservation(self, robot: str) -> Reservation | None:
        """The robot's current reservation, or None."""
        return self.schedule.get(robot)

    def unreserve(self, robot: str, pose: Pose3) -> None:
        """An admitted goal was not recorded: the robot's reservation is its footprint at ``pose``
        [m, m, rad] again."""
        self.schedule.set_idle(robot, pose, time.time())

    def named(self, robot: str, goal_id: str, preempted: str | None = None) -> None:
        """Give the robot's reservation just made the id its goal was recorded with (and forget the goal it
        preempted, were it waiting)."""
        cur = self.schedule.get(robot)
        if cur is not None and cur.goal_id is None and cur.kind != ReservationKind.IDLE:
            self.schedule.put(dataclasses.replace(cur, goal_id=goal_id))
        self.held.heard(robot, time.time())  # its tracker's reports are due from now
        if robot in self._admitted:
            self._goals[goal_id] = self._admitted.pop(robot)
        self._goals.pop(preempted, None)
        self.forget(preempted)

    # ------------------------------------------------------------------------------ waiting goals
    def add_waiting(self, w: Waiting) -> None:
        """A goal recorded ``waiting``: rescheduled by the goal pipeline until it fits."""
        self.waiting[w.goal_id] = w
        self._noted_wait(w)

    def still_waits(self, w: Waiting, detail: str, blocking: tuple[str, ...], plan: Plan | None) -> None:
        """A waiting goal was tried again and still waits: for ``blocking`` now, as ``detail`` says."""
        changed = blocking != w.blocking
        w.detail, w.blocking = detail, blocking
        w.plan = plan or w.plan
        if changed and self.waiting.get(w.goal_id) is w:
            self._noted_wait(w)

    def _noted_wait(self, w: Waiting) -> None:
        if self.waits is not None:
            self.waits.waits(w.goal.robot, w.goal_id, w.blocking)

    def _ended_wait(self, w: Waiting) -> None:
        if self.waits is not None:
            self.waits.done(w.goal.robot, w.goal_id)

    def is_waiting(self, goal_id: str) -> bool:
        return goal_id in self.waiting

    def take_waiting(self, goal_id: str) -> Waiting | None:
        """Drop a goal from the waiting list (it was scheduled, or it ended); None if it was not there."""
        w = self.waiting.pop(goal_id, None)
        if w is not None:
            self._ended_wait(w)
        return w

    def revision(self, goal_id: str) -> int | None:
        """The revision of an active goal's reference last published after it waited (its scheduled
        reference, or a standing one); None for a goal published only at its submission (revision 0)."""
        return self.revs.get(goal_id)

    def published(self, goal_id: str, rev: int) -> None:
        """Revision ``rev`` of an active goal's reference was published."""
        self.revs[goal_id] = rev

    def waiting_goals(self) -> list[Waiting]:
        """The waiting goals, longest waiting first."""
        return sorted(self.waiting.values(), key=lambda w: w.since)

    def stood(self, w: Waiting, rev: int, pose: Pose3, speed: float, brake: Limits) -> None:
        """A goal re-timed in place: its standing reference (revision ``rev``) was published, so its cart's
        reservation becomes the hull where it may still brake from ``speed`` [m/s] at ``pose`` [m, m, rad]
        with ``brake``, and the goal waits."""
        self.revs[w.goal_id] = rev
        left = self.schedule.release(w.goal.robot, w.since, pose, speed=speed, limits=brake)
        self._released[w.goal.robot] = (w.since, left)
        self.add_waiting(w)

    @property
    def check_period(self) -> float:
        """[s] how long the rescheduling may sleep: :data:`HOLD_CHECK` while a cart is held or drives a path
        its tracker reports (whose silence is checked), else :data:`RETRY_PERIOD`."""
        if self.held.holds or any(r.kind == ReservationKind.MOTION and r.robot in self.held.last_heard
                                  for r in self.schedule):
            return HOLD_CHECK
        return RETRY_PERIOD

    async def wait_change(self, timeout: float) -> bool:
        """Sleep until the schedule changes (True) or ``timeout`` [s] passes (False)."""
        if self._changed is None:
            self._changed = asyncio.Event()
        try:
            await asyncio.wait_for(self._changed.wait(), timeout)
        except TimeoutError:
            pass
        woke = self._changed.is_set()
        self._changed.clear()
        return woke

    # ------------------------------------------------------------------------------ held carts
    def expire_holds(self, retime: Retime) -> None:
        """Check that the held carts' reports still come (:meth:`HeldCarts.expire`) and that the carts
        driving a path are still reported (:meth:`hold_silent`); a hold that ends, starts or is refreshed
        re-times the goals its reservation meets with ``retime``."""
        if not self.enabled:
            return
        for robot in list(self.held.holds):
            res = self.held.expire(robot, time.time())
            if res is not None:
                self._apply_hold(robot, res, retime)
        self.hold_silent(retime)

    def note_telemetry(self, robot: str, data: dict[str, Any], retime: Retime) -> None:
        """A trusted telemetry: a hold (or its end) replaces the robot's reservation (traffic.held)
        and the goals that would now meet it are made to wait by ``retime`` (then rescheduled); a parked
        cart reported ``DRIFT`` reserves where it is (:meth:`_drifted`)."""
        if not self.enabled:
            return
        held = data.get("held")
        if isinstance(held, dict) and held.get("reason") == Reason.DRIFT.value:
            cur = self.schedule.get(robot)
            if cur is not None and cur.kind == ReservationKind.IDLE and cur.rest_radius is not None:
                self._drifted(robot, data.get("pose"), retime)
            return
        self.held.grid, self.held.base = self.schedule.grid, self.schedule.settings.base_radius
        try:
            res = self.held.note(robot, data, self.schedule.get(robot), time.time())
        except (PlannerError, KeyError, TypeError, ValueError) as exc:
            log.warning("%s: hold not followed: %s", robot, exc)
            return
        if res is not None:
            self._apply_hold(robot, res, retime)

    def _drifted(self, robot: str, pose: Any, retime: Retime | None) -> None:
        """A parked cart left its at-rest margin (its tracker reports it ``DRIFT``, or its pose says so): it
        is not where it reserved, so it reserves what it really occupies, its footprint plus the moving
        margin at ``pose`` (x [m], y [m], theta [rad]) from now, and the goals that now meet it are re-timed
        (``retime``; None: only rescheduled).  Its reservation then follows its poses (:meth:`note_pose`)."""
        try:
            x, y, th = (float(q) for q in pose[:3])
        except (TypeError, ValueError, IndexError):
            return
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(th)):
            return
        log.warning("%s: parked cart left its at-rest margin: reserved where it is (%.3f, %.3f) with the "
                    "moving margin", robot, x, y)
        self.drifts += 1
        res = idle_reservation(robot, (x, y, th), time.time(), self.schedule.settings.base_radius)
        self._apply_hold(robot, res, retime)

    def deferred(self, robot: str) -> bool:
        """True while the goal of ``robot`` waits for the end of the ``BEHIND`` hold that re-timed it (its
        retry would only schedule it behind a resume the hold's next report pushes later)."""
        by = self._deferred.get(robot)
        if by is None:
            return False
        h = self.held.holds.get(by[0])
        if h is not None and h.since == by[1] and h.reason == Reason.BEHIND:
            return True
        del self._deferred[robot]  # that hold ended (or became another): the goal is rescheduled
        return False

    def _apply_hold(self, robot: str, res: Reservation, retime: Retime | None) -> None:
        """Put a held cart's reservation (one step, no gap) and re-time the goals it now meets: an active
        goal of another cart waits (``retime``: in place, else preempted by the same goal ``waiting``),
        rescheduled at once; a standing cart cannot move away, so the held cart's own goal
        waits (replanned around it).

        A ``BEHIND`` hold's reservation moves later with each of its reports (the resume is due later), so
        a goal it re-times waits for the hold's end (:meth:`deferred`) and is re-timed once per hold, not
        once per report: the reports that follow only touch the goals they newly meet."""
        now = time.time()
        self.schedule.put(res)
        if retime is None:
            self.changed()
            return
        h = self.held.holds.get(robot)
        hold = (robot, h.since) if h is not None and h.reason == Reason.BEHIND else None
        for other in dict.fromkeys(c[0] for c in self.schedule.conflicts(res, now)):
            if hold is not None and self._deferred.get(other) == hold:
                continue  # re-timed by this hold already: it waits for the hold's end
            row = self._store.active_for(other)
            who = other
            if row is None or row["id"] not in self._goals:
                row, who = self._store.active_for(robot), robot  # the held cart's own goal yields
                if row is None or row["id"] not in self._goals or robot in self.held.holds:
                    log.warning("%s's reservation meets %s, which cannot be re-timed", robot, other)
                    continue
            goal, plan = self._goals[row["id"]]
            log.info("%s's goal %s re-timed: it met the reservation of held %s", who, row["id"], robot)
            self.retimed += 1
            detail = f"re-timed: the reservation of {robot} (held) met it"
            retime(Admission(True, plan, now, None, detail, (robot,)), goal, row["id"])
            if hold is not None and who != robot:
                self._deferred[who] = hold
            if who == robot:
                break
        self.changed()

    # ------------------------------------------------------------------------------------- JSON
    def snapshot(self) -> dict[str, Any]:
        """``GET /v1/traffic``: every reservation and every waiting goal."""
        doc = self.schedule.to_json(time.time())
        doc["waiting"] = [
            {
                "goal_id": w.goal_id,
                "robot": w.goal.robot,
                "since": w.since,
                "reason": TRAFFIC,
                "blocking": list(w.blocking),
                "detail": w.detail,
            }
            for w in self.waiting_goals()
        ]
        if self.waits is not None:
            doc["waitfor"] = self.waits.to_json()
        return doc

