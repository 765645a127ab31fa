"""The service's live traffic schedule (:mod:`traffic.schedule`): goals that never make carts collide.

The runtime owns one :class:`Traffic`.  It keeps, per robot, the reservation of what the robot will do:

- an executing goal reserves its reference's swept footprint over absolute time (its final footprint held
  after it); a park goal the disc of amplitude + footprint + margin around the way to the goal, a point
  goal the hull of the segment to the goal widened by |d|;
- an idle, parked, stopped or undriven online robot reserves its current footprint, with no end (from its
  poses); a robot that goes offline keeps its reservation where it stands.

A new goal is planned around the idle carts (:class:`KeepoutPlanner` adds their keepouts to every plan
request), timed against the moving reservations and resolved first come, first served: holds at rest
points, slower runs, a replan around the blockers.  A goal whose final pose lies in another cart's held
footprint is a 409 ``GOAL_OCCUPIED`` naming the cart.  A goal that cannot be scheduled within the horizon
is recorded in the service-side state ``waiting`` (reason ``TRAFFIC``, the detail names the blocking
robots), not published, and rescheduled by :meth:`Traffic.run` whenever the schedule changes (a goal
ends, a cart is canceled) and every :data:`RETRY_PERIOD`.  Cancel and preempt work in that state.  A path
goal a held cart's reservation meets waits in place, under its own id (:meth:`Traffic._wait_in_place`):
its tracker gets a standing revision of its reference, then the scheduled one (``Reference.rev``).  When
a goal ends, what is left of its reservation is replaced in one step (no gap): succeeded by the cart's
footprint where it stands, canceled/preempted/failed by the hull of where it may still brake.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import logging
import math
import time
import uuid
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from planner.errors import PlannerError
from planner.reference import codec
from service import errors, pipeline, traffic_plan
from service.schemas import GoalState, Mode
from service.traffic_plan import KeepoutPlanner
from traffic.held import HOLD_LOOKAHEAD, HeldCarts
from traffic.reservations import ReservationKind
from traffic.schedule import Keepout, ScheduleOutcome, ScheduleStatus, TrafficSchedule, TrafficSettings
from wire.payloads import DEFAULT_PARK

if TYPE_CHECKING:
    from service.core import Runtime

__all__ = ["Admission", "KeepoutPlanner", "Traffic", "Waiting"]

log = logging.getLogger("refcart.service.traffic")

RETRY_PERIOD = 2.0  # [s] a waiting goal is retried at least this often (the horizon moves with time)
POSE_EPS = 0.02  # [m] an idle robot's reservation follows its pose when it moved more than this
#: [s] after a goal ends early, its braking hull is kept this long before the cart's pose replaces it.
SETTLE_TIME = 3.0
TRAFFIC = "TRAFFIC"  # reason of a waiting goal
#: [s] while a cart is held, its reservation's look-ahead is checked this often (reports may stop).
HOLD_CHECK = 0.25 * HOLD_LOOKAHEAD
#: [s] a waiting goal whose robot has had no fresh pose (frozen, offline) this long fails POSE_STALE
STRANDED_AFTER = 5.0


@dataclass
class Admission:
    """A goal through the schedule: OK (reference retimed, reservation made) or WAIT."""

    waiting: bool
    plan: pipeline.Plan
    t0: float  # [s] absolute start of the reference
    outcome: ScheduleOutcome | None = None
    detail: str = ""
    blocking: tuple[str, ...] = ()


@dataclass
class Waiting:
    """A goal in state ``waiting``: what rescheduling it needs."""

    goal_id: str
    goal: pipeline.CheckedGoal
    since: float  # [s] UNIX time it started waiting
    blocking: tuple[str, ...] = ()
    detail: str = ""
    stand_until: float | None = None  # [s] end of the standing reference of a goal re-timed in place
    stranded_since: float | None = None  # [s] UNIX time its robot was first found without a fresh pose


class Traffic:
    """The live schedule of one runtime (see the module docstring)."""

    def __init__(self, rt: Runtime, settings: TrafficSettings | None = None) -> None:
        self.rt = rt
        self.schedule = TrafficSchedule(settings, origin=math.floor(time.time()))
        self.waiting: dict[str, Waiting] = {}
        self._changed: asyncio.Event | None = None
        self._released: dict[str, float] = {}  # robot -> UNIX time its goal ended early
        self._task: asyncio.Task | None = None
        self.held = HeldCarts(self.schedule.grid, self.schedule.settings.base_radius)
        self._admitted: dict[str, tuple[pipeline.CheckedGoal, pipeline.Plan]] = {}  # robot -> just admitted
        self._goals: dict[str, tuple[pipeline.CheckedGoal, pipeline.Plan]] = {}  # active goal id -> the same
        self.retimed = 0  # goals re-timed (made to wait) because a held cart's reservation met theirs
        self.revs: dict[str, int] = {}  # active goal id -> revision of its reference last published

    # ------------------------------------------------------------------------------ reservations
    def keepouts_for(self, start, goal=None, limits=None) -> tuple[tuple[float, float, float], ...]:
        """(x [m], y [m], clearance [m]) of every held footprint, but of the robots whose reservation meets
        the footprint at ``start`` now (the planning robot's own, or one it already overlaps); the radii
        are those the schedule certifies with (for a reference of ``limits`` from ``start`` to ``goal``)."""
        skip = set(self.schedule.overlapping("", start, time.time()))
        poses = (start,) if goal is None else (start, goal)
        out = []
        for k in self.schedule.idle_keepouts("", poses, limits):
            if k.robot not in skip and math.hypot(k.x - start[0], k.y - start[1]) > k.clearance:
                out.append((k.x, k.y, k.clearance))
        return tuple(out)

    def note_pose(self, robot: str, pose: dict[str, Any]) -> None:
        """A robot's pose: an undriven robot's reservation follows it."""
        cur = self.schedule.get(robot)
        now = time.time()
        if cur is not None and cur.kind == ReservationKind.MOTION:
            return
        if cur is not None and cur.kind == ReservationKind.REGION:
            ended = self._released.get(robot)
            if ended is None or now - ended < SETTLE_TIME:
                return  # a park / point goal's region, or a cart still braking
        try:
            x, y, th = float(pose["x"]), float(pose["y"]), float(pose.get("theta", 0.0))
        except (KeyError, TypeError, ValueError):
            return
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(th)):
            return  # never a NaN in the schedule (it would compare as "no conflict")
        if cur is not None and cur.kind == ReservationKind.IDLE:
            hx, hy = cur.tracks[0].head[0]
            if math.hypot(x - hx, y - hy) <= POSE_EPS:
                return
        self._released.pop(robot, None)
        self.schedule.set_idle(robot, (x, y, th), now)

    def sync_robots(self) -> None:
        """Reserve every online robot the schedule does not know yet (at its latest pose)."""
        t = self.rt.transport
        if t is None:
            return
        for info in t.robots():
            if info.online and info.pose is not None and self.schedule.get(info.id) is None:
                self.schedule.set_idle(info.id, (info.pose.x, info.pose.y, info.pose.theta), time.time())

    def goal_ended(self, robot: str, goal_id: str | None, state: str) -> None:
        """A goal left the active states: replace what is left of its reservation in one step."""
        cur = self.schedule.get(robot)
        self.forget(goal_id)
        self._goals.pop(goal_id, None)
        self.revs.pop(goal_id, None)
        if cur is None or (goal_id is not None and cur.goal_id not in (None, goal_id)):
            return  # the robot's reservation belongs to a newer goal
        info = self.rt.transport.robot(robot) if self.rt.transport else None
        now = time.time()
        hold = self.held.holds.get(robot)
        self.held.forget(robot)
        if hold is not None and cur.kind == ReservationKind.REGION and state != GoalState.SUCCEEDED.value:
            self._released[robot] = now  # a pose hold's hull stays until the cart reports again
            self.changed()
            return
        if info is not None and info.pose is not None:
            pose = (info.pose.x, info.pose.y, info.pose.theta)
        elif cur.kind == ReservationKind.MOTION and cur.reference is not None:
            s = cur.reference.sample(min(max(now - cur.t0, 0.0), cur.reference.duration))
            pose = (float(s.x), float(s.y), float(s.theta))
        else:
            return
        if state == GoalState.SUCCEEDED.value or cur.kind != ReservationKind.MOTION:
            self.schedule.set_idle(robot, pose, now, goal_id)
        else:
            speed = 0.0
            if cur.reference is not None:
                speed = abs(
                    float(cur.reference.sample(min(max(now - cur.t0, 0.0), cur.reference.duration)).v)
                )
            self.schedule.release(
                robot, now, pose, speed=speed, limits=getattr(cur.reference, "limits", None)
            )
            self._released[robot] = now
        self.changed()

    def forget(self, goal_id: str | None) -> None:
        """Drop a goal from the waiting list (canceled, preempted, aborted)."""
        if goal_id is not None and self.waiting.pop(goal_id, None) is not None:
            self.changed()

    def changed(self) -> None:
        """The schedule changed: wake the rescheduling of waiting goals."""
        if self._changed is not None:
            self._changed.set()

    # ------------------------------------------------------------------------------------ goals
    async def admit(self, goal: pipeline.CheckedGoal, plan: pipeline.Plan) -> Admission:
        """Schedule a planned goal now; OK reserves at once (before any await), WAIT reserves nothing.

        Raises GoalOccupied (409) when the final pose lies in another cart's held footprint.
        """
        self.sync_robots()
        sched = self.schedule
        robot = goal.robot
        t0 = time.time()
        if goal.mode != Mode.PATH:
            return self._admit_region(goal, plan, t0)
        ref = codec.from_json(plan.reference)
        out = sched.schedule(robot, None, ref, t0)
        if out.status == ScheduleStatus.WAIT and out.blocking:
            keep = sched.blocker_keepouts(out.blocking, ref.start, ref.goal, ref.limits)
            replanned = await self._replan(goal, plan, keep)
            if replanned is not None:
                t0 = time.time()
                plan = replanned
                out = sched.schedule(robot, None, codec.from_json(plan.reference), t0)
                if out.status == ScheduleStatus.OK:
                    out.resolution = type(out.resolution)("REPLAN")
        if out.status == ScheduleStatus.GOAL_OCCUPIED:
            raise errors.GoalOccupied(f"the goal lies in the footprint of {', '.join(out.blocking)}")
        if out.status == ScheduleStatus.WAIT:
            return Admission(True, plan, t0, out, out.detail, out.blocking)
        sched.commit(out)
        doc = out.reference.to_json(dt=self.rt.settings.trajectory_dt)
        summary = plan.summary.model_copy(
            update={"duration": float(out.reference.duration), "delay": out.delay}
        )
        self._admitted[robot] = (goal, plan)
        return Admission(False, pipeline.Plan(plan.start, doc, summary), t0, out)

    def _admit_region(self, goal: pipeline.CheckedGoal, plan: pipeline.Plan, t0: float) -> Admission:
        sched = self.schedule
        occupied = sched.occupants(goal.robot, goal.pose, t0, plan.start)
        if occupied:
            raise errors.GoalOccupied(f"the goal lies in the footprint of {', '.join(occupied)}")
        if goal.mode == Mode.PARK:
            amplitude = float(DEFAULT_PARK["amplitude"])  # the tracker's default parking amplitude
            res = sched.park_region(goal.robot, None, plan.start, goal.pose, amplitude, t0)
        else:
            res = sched.point_region(goal.robot, None, plan.start, goal.pose, goal.law.d or 0.0, t0)
        hits = sched.region_conflicts(res, plan.start, t0)
        if hits:
            blocking = tuple(dict.fromkeys(h[0] for h in hits))
            return Admission(
                True, plan, t0, None, f"its region meets the reservations of {', '.join(blocking)}", blocking
            )
        sched.put(res)
        self._admitted[goal.robot] = (goal, plan)
        return Admission(False, plan, t0, None)

    async def _replan(self, goal, plan, keepouts: list[Keepout]) -> pipeline.Plan | None:
        if not keepouts:
            return None
        rt = self.rt
        req = pipeline.plan_request(goal, plan.start, rt.maps.ref, rt.settings)
        extra = tuple((k.x, k.y, k.clearance) for k in keepouts)
        if not hasattr(req, "keepouts"):
            return None
        try:
            res = await rt.planner.plan(dataclasses.replace(req, keepouts=extra))
        except (errors.ServiceError, PlannerError):
            return None
        summary = plan.summary.model_copy(
            update={
                "duration": res.duration,
                "length": res.length,
                "reverse_length": res.reverse_length,
                "cusps": res.cusps,
            }
        )
        return pipeline.Plan(plan.start, res.reference, summary)

    def named(self, robot: str, goal_id: str, preempted: str | None = None) -> None:
        """Give the robot's reservation just made the id its goal was recorded with (and forget the goal it
        preempted, were it waiting)."""
        cur = self.schedule.get(robot)
        if cur is not None and cur.goal_id is None and cur.kind != ReservationKind.IDLE:
            self.schedule.put(dataclasses.replace(cur, goal_id=goal_id))
        if robot in self._admitted:
            self._goals[goal_id] = self._admitted.pop(robot)
        self._goals.pop(preempted, None)
        self.forget(preempted)

    def record_waiting(self, goal: pipeline.CheckedGoal, adm: Admission) -> str:
        """Record a goal ``waiting`` (reason TRAFFIC), preempting the robot's active goal (whose cart is
        told to stop when it was driving); returns the new goal's id."""
        rt = self.rt
        store = rt.store
        goal_id = uuid.uuid4().hex
        now = time.time()
        prev = store.active_for(goal.robot)
        detail = f"waiting for traffic: {adm.detail}"
        store.insert(
            {
                "id": goal_id,
                "robot": goal.robot,
                "mode": goal.mode.value,
                "state": GoalState.WAITING.value,
                "reason": TRAFFIC,
                "detail": detail,
                "pose": list(goal.pose),
                "tolerance": list(goal.tolerance),
                "limits": goal.limits,
                "law": goal.law.spec,
                "created_at": now,
                "updated_at": now,
                "started_at": None,
                "summary": adm.plan.summary.model_dump(mode="json"),
            },
            None,
        )
        if prev is not None:
            store.transition(
                prev["id"], GoalState.PREEMPTED.value, "PREEMPTED", f"preempted by goal {goal_id}"
            )
            in_place = prev["id"] in self.revs  # waiting in place: its tracker holds the cart
            self.forget(prev["id"])
            if (prev["state"] != GoalState.WAITING.value or in_place) and rt.transport is not None:
                try:
                    rt.transport.send_cancel(goal.robot, prev["id"])
                except Exception:  # noqa: BLE001 - the cart keeps its reservation, it is still reserved
                    log.warning("could not stop %s's preempted goal %s", goal.robot, prev["id"])
                self.goal_ended(goal.robot, prev["id"], GoalState.PREEMPTED.value)
        self.waiting[goal_id] = Waiting(goal_id, goal, now, adm.blocking, detail)
        return goal_id

    # --------------------------------------------------------------------------- rescheduling
    async def run(self) -> None:
        """Reschedule the waiting goals whenever the schedule changes (and every RETRY_PERIOD); while a cart
        is held, check every HOLD_CHECK that its reports still come (:meth:`HeldCarts.expire`)."""
        self._changed = asyncio.Event()
        last_retry = -math.inf
        while True:
            try:
                await asyncio.wait_for(self._changed.wait(), HOLD_CHECK if self.held.holds else RETRY_PERIOD)
            except TimeoutError:
                pass
            woke = self._changed.is_set()
            self._changed.clear()
            for robot in list(self.held.holds):
                res = self.held.expire(robot, time.time())
                if res is not None:
                    self._apply_hold(robot, res)
            if not woke and time.monotonic() - last_retry < RETRY_PERIOD:
                continue
            last_retry = time.monotonic()
            for w in sorted(self.waiting.values(), key=lambda w: w.since):
                try:
                    await self._retry(w)
                    w.stranded_since = None
                except (errors.PoseStale, errors.RobotOffline) as exc:  # nothing can start it: it fails
                    w.stranded_since = w.stranded_since or time.time()  # (as a held goal past its grace)
                    if time.time() - w.stranded_since >= STRANDED_AFTER and self.waiting.pop(w.goal_id, None):
                        self.rt.store.transition(w.goal_id, GoalState.FAILED.value, "POSE_STALE", str(exc))
                except asyncio.CancelledError:
                    raise
                except Exception as exc:  # noqa: BLE001 - one goal's trouble never stops the others
                    log.info("waiting goal %s not scheduled: %s", w.goal_id, exc)

    # ------------------------------------------------------------------------------ held carts
    def note_telemetry(self, robot: str, data: dict[str, Any]) -> None:
        """A trusted telemetry: a hold (or its end) replaces the robot's reservation (traffic.held)
        and the goals that would now meet it are made to wait (then rescheduled)."""
        self.held.grid, self.held.base = self.schedule.grid, self.schedule.settings.base_radius
        try:
            res = self.held.note(robot, data, self.schedule.get(robot), time.time())
        except (PlannerError, KeyError, TypeError, ValueError) as exc:
            log.warning("%s: hold not followed: %s", robot, exc)
            return
        if res is not None:
            self._apply_hold(robot, res)

    def _apply_hold(self, robot: str, res) -> None:
        """Put a held cart's reservation (one step, no gap) and re-time the goals it now meets: an active
        goal of another cart waits (in place, :meth:`_wait_in_place`; else preempted by the same goal,
        ``waiting``), rescheduled at once; a standing cart cannot move away, so the held cart's own goal
        waits (replanned around it)."""
        now = time.time()
        self.schedule.put(res)
        for other in dict.fromkeys(c[0] for c in self.schedule.conflicts(res, now)):
            row = self.rt.store.active_for(other)
            who = other
            if row is None or row["id"] not in self._goals:
                row, who = self.rt.store.active_for(robot), robot  # the held cart's own goal yields
                if row is None or row["id"] not in self._goals or robot in self.held.holds:
                    log.warning("%s's reservation meets %s, which cannot be re-timed", robot, other)
                    continue
            goal, plan = self._goals[row["id"]]
            log.info("%s's goal %s re-timed: it met the reservation of held %s", who, row["id"], robot)
            self.retimed += 1
            detail = f"re-timed: the reservation of {robot} (held) met it"
            if not self._wait_in_place(who, row["id"], goal, detail, (robot,)):
                self.record_waiting(goal, Admission(True, plan, now, None, detail, (robot,)))
            if who == robot:
                break
        self.changed()

    def _wait_in_place(self, robot: str, goal_id: str, goal, detail: str, blocking: tuple[str, ...]) -> bool:
        """Re-time an executing path goal in place: ``waiting`` (TRAFFIC) under its own id, its cart stopped
        where it stands by a standing reference (the next revision), the braking hull reserved; the retry
        loop then publishes the scheduled reference as the revision after.  False (nothing done) when it
        cannot be: not a path goal, no transport, no fresh pose of the cart, the goal no longer active."""
        rt, now, rev = self.rt, time.time(), self.revs.get(goal_id, 0) + 1
        stand = traffic_plan.stand_in_place(rt, self.schedule.get(robot), goal, goal_id, rev, now)
        if stand is None:
            return False
        payload, pose, speed, brake = stand
        full = f"waiting for traffic: {detail}"
        if rt.store.transition(goal_id, GoalState.WAITING.value, TRAFFIC, full) is None:
            return False
        try:
            rt.transport.send_reference(robot, payload)
        except Exception:  # noqa: BLE001 - it is waiting in the log; the retry publishes the next revision
            log.warning("could not hold %s's goal %s in place", robot, goal_id)
        self.revs[goal_id] = rev
        self.schedule.release(robot, now, pose, speed=speed, limits=brake)
        self._released[robot] = now
        self.waiting[goal_id] = Waiting(goal_id, goal, now, blocking, full, now + traffic_plan.STAND_HOLD)
        return True

    def _refresh_stand(self, w: Waiting) -> None:
        """Publish a fresh standing reference for a goal waiting in place whose hold ends soon."""
        rt, now = self.rt, time.time()
        if w.stand_until is None or now < w.stand_until - traffic_plan.STAND_REFRESH or rt.transport is None:
            return
        pose = pipeline.start_pose(rt.transport, rt.store, w.goal.robot, rt.settings.pose_stale_after)
        rev = self.revs.get(w.goal_id, 0) + 1
        payload, _ = traffic_plan.standing_payload(w.goal, w.goal_id, pose, 0.0, 0.0, None, rev, now)
        rt.transport.send_reference(w.goal.robot, payload)
        self.revs[w.goal_id], w.stand_until = rev, now + traffic_plan.STAND_HOLD

    async def _retry(self, w: Waiting) -> None:
        rt = self.rt
        async with rt._locks.setdefault(w.goal.robot, asyncio.Lock()):
            row = rt.store.get(w.goal_id)
            if row is None or row["state"] != GoalState.WAITING.value:
                self.waiting.pop(w.goal_id, None)
                return
            self._refresh_stand(w)
            start = pipeline.start_pose(rt._transport(), rt.store, w.goal.robot, rt.settings.pose_stale_after)
            plan = await pipeline.plan_goal(w.goal, start, rt.planner, rt.maps.ref, rt.settings)
            if w.goal_id not in self.waiting:  # canceled while planning
                return
            try:
                adm = await self.admit(w.goal, plan)
            except errors.GoalOccupied as exc:
                adm = Admission(True, plan, time.time(), None, str(exc))
            if adm.waiting:
                detail = f"waiting for traffic: {adm.detail}"
                if detail != w.detail:
                    w.detail, w.blocking = detail, adm.blocking
                    rt.store.transition(w.goal_id, GoalState.WAITING.value, TRAFFIC, detail)
                return
            self.waiting.pop(w.goal_id, None)
            adm.plan = pipeline.Plan(
                adm.plan.start,
                adm.plan.reference,
                adm.plan.summary.model_copy(update={"waited": adm.t0 - w.since}),
            )
            rev = self.revs[w.goal_id] + 1 if w.goal_id in self.revs else 0  # in place: the next revision
            self.revs[w.goal_id] = rev
            payload = pipeline.reference_payload(w.goal, w.goal_id, adm.t0, adm.plan.reference, rev)
            reference = (
                None if adm.plan.reference is None else json.dumps(adm.plan.reference, allow_nan=False)
            )
            rt.store.start_waiting(w.goal_id, reference, adm.plan.summary.model_dump(mode="json"), adm.t0)
            self.named(w.goal.robot, w.goal_id)
            rec = pipeline.Recorded(w.goal_id, w.goal.robot, payload, None)
            await pipeline.publish_goal(rt._transport(), rt.store, rec)

    def start(self) -> None:
        self._task = asyncio.get_running_loop().create_task(self.run())

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except (asyncio.CancelledError, Exception):  # noqa: BLE001
                pass
            self._task = None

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
            for w in sorted(self.waiting.values(), key=lambda w: w.since)
        ]
        return doc

