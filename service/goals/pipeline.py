"""The goal pipeline: submit, wait for traffic, retry, publish.

:meth:`GoalPipeline.submit` runs ``POST /v1/robots/{robot}/goals`` in order, holding the robot's lock
from the plan on, so two goals for one robot never interleave:

1. check (:func:`service.goals.checks.check_goal`, pure): the law against the mode, defaults filled in;
   a law that does not fit is refused before anything else happens;
2. plan (:mod:`service.goals.plan`): the robot's fresh pose, then for a ``path`` goal one plan request
   around the standing carts;
3. admit (:meth:`service.traffic.admission.Traffic.admit`): the traffic schedule reserves the goal's
   motion now (its reference retimed), or the goal must wait;
4. record (:meth:`GoalPipeline.record`, or :meth:`GoalPipeline.wait`; one record builder for both): the
   goal is inserted ``accepted`` (its reference encoded first: a payload the protocol refuses is a 422
   and nothing is recorded) or ``waiting`` (reason ``TRAFFIC``, nothing published), and the robot's
   previous active goal is marked ``preempted``;
5. publish (:meth:`GoalPipeline.publish`, the one publisher): the reference goes to the tracker; a
   start ``t0`` too far from now marks the goal failed ``INVALID_REFERENCE``, a transport failure
   ``ZENOH_UNAVAILABLE`` (the request answers 422 or 503).

A goal that must wait, or whose pose an idle cart holds, first sends the idle carts in its way aside when
they may be (:class:`~service.traffic.yielding.Yielding`, :meth:`GoalPipeline._make_way`): their YIELD goals
go through :meth:`GoalPipeline.submit` like any other, and the goal waits behind them.

A reference is encoded (:meth:`GoalPipeline.encode`: its JSON, the message, the size check against the
trackers' cap) on a worker thread, and the traffic admission times it off the event loop too
(:meth:`~service.traffic.admission.Traffic.admit`), so a long reference never stalls the API.

A waiting goal is retried by :meth:`GoalPipeline.run` whenever the schedule changes and every
:data:`~service.traffic.admission.RETRY_PERIOD`: planned again from its robot's pose, admitted, then
published under its own id.  A path goal a held cart's reservation meets waits in place
(:meth:`GoalPipeline.retime`): its tracker gets a standing revision of its reference, then the scheduled
one (``Reference.rev``).  A goal re-timed past ``Settings.max_revisions`` fails ``REVISION_LIMIT`` instead.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
import uuid
from contextlib import AsyncExitStack
from dataclasses import dataclass
from typing import Any

from planner.reference import codec
from process.tasks import cancel_and_wait
from service import errors
from service.api.schemas import GoalIn
from service.goals.checks import CheckedGoal, check_goal
from service.goals.delivery import Delivery
from service.goals.locks import RobotLocks
from service.goals.plan import Plan, plan_goal, start_pose
from service.goals.reference import T0_PAST_MAX, check_t0, reference_payload
from service.goals.states import ACTIVE_STATES, PREEMPTED_BY, YIELD, GoalState
from service.goals.store import GoalStore
from service.maps import MapStore
from service.metrics import Metrics
from service.planning import Planner
from service.robots.transport import Link
from service.settings import Settings
from service.traffic import standing
from service.traffic.admission import RETRY_PERIOD, TRAFFIC, Admission, Traffic, Waiting
from service.traffic.deadlock import Cycle, Deadlocks, Resolved
from service.traffic.yielding import Move, YieldFor, Yielding
from wire.errors import ProtocolError
from wire.fields import dumps
from wire.payloads import Reference
from wire.states import Mode, Reason

#: [s] a waiting goal whose robot has had no fresh pose (frozen, offline) this long fails POSE_STALE
STRANDED_AFTER = 5.0
#: a goal is admitted afresh (a new start) when the service itself ran so late that the start it chose
#: would be older than the trackers take (:data:`T0_PAST_MAX`, less :data:`LATE_MARGIN` [s] for the
#: publish) by the time it is recorded; after this many admissions the POST is answered 503 SERVICE_LATE
LATE_ADMISSIONS = 3  # [-]
LATE_MARGIN = 1.0  # [s]
_ACTIVE = frozenset(s.value for s in ACTIVE_STATES)

#: reason of a waiting goal failed to break a deadlock no member could resolve (``Deadlocks.given_up``)
DEADLOCK = Reason.DEADLOCK.value
#: reason of a goal that failed because it was re-timed past ``Settings.max_revisions``
REVISION_LIMIT = Reason.REVISION_LIMIT.value
#: reason of a goal waiting because its robot is paused (:meth:`GoalPipeline.pause`), and its detail
PAUSED = "PAUSED"
PAUSE_DETAIL = "paused: held where it stands until resumed"

log = logging.getLogger("refcart.service.traffic")  # its records are about goals waiting for traffic


@dataclass(frozen=True)
class Encoded:
    """A goal's reference encoded (:meth:`GoalPipeline.encode`)."""

    goal_id: str
    payload: bytes  # the encoded wire.payloads.Reference, within the trackers' size cap
    text: str | None  # the JSON text of the reference document the goal log keeps (None: no trajectory)


@dataclass(frozen=True)
class Recorded:
    """A goal in the log whose reference is ready to publish."""

    goal_id: str
    robot: str
    payload: bytes  # the encoded wire.payloads.Reference
    t0: float  # [s UNIX] the reference's start
    preempted: str | None  # id of the robot's previous active goal, now preempted


class GoalPipeline:
    """Submits, reschedules and publishes goals (see the module docstring).

    Parameters
    ----------
    store : GoalStore
        The goal log.
    link : Link
        The robots' transport (poses, references, cancels).
    planner : Planner
        Plans path goals (around the standing carts: :class:`~service.traffic.keepouts.KeepoutPlanner`).
    maps : MapStore
        The current planning map.
    traffic : Traffic
        The traffic admission: reservations and waiting goals.
    metrics : Metrics
        Goals submitted and plan latencies.
    settings : Settings
    locks : RobotLocks
        A robot's lock, held while one of its goals is planned and published, or canceled.
    delivery : Delivery
        Follows what is published (a goal's reference, a cancel) until a tracker confirms it.
    yielding : Yielding
        Sends the idle carts in a waiting goal's way aside (YIELD goals this pipeline submits).
    deadlocks : Deadlocks, optional
        The wait-for graph's cycles, resolved by the retry (None: none are).
    """

    def __init__(self, store: GoalStore, link: Link, planner: Planner, maps: MapStore, traffic: Traffic,
                 metrics: Metrics, settings: Settings, locks: RobotLocks, delivery: Delivery,
                 yielding: Yielding, deadlocks: Deadlocks | None = None) -> None:
        self._deadlocks = deadlocks
        self._store = store
        self._link = link
        self._planner = planner
        self._maps = maps
        self._traffic = traffic
        self._metrics = metrics
        self._settings = settings
        self._locks = locks
        self._delivery = delivery
        self._yielding = yielding
        self._task: asyncio.Task | None = None

    # ---------------------------------------------------------------------------------------- submit

    async def submit(self, robot: str, body: GoalIn, yield_for: YieldFor | None = None) -> str:
        """Run the pipeline for a goal of ``robot``.

        A goal the schedule makes wait, or whose pose an idle cart holds, sends the idle carts in its way
        aside when they may be (:meth:`_make_way`) and waits for them; else a held pose is a 409.

        Parameters
        ----------
        robot : str
            The robot's id.
        body : GoalIn
            The request body.
        yield_for : YieldFor, optional
            A YIELD goal (:mod:`service.traffic.yielding`): the goal it makes way for.

        Returns
        -------
        str
            The goal's id; it is ``accepted`` (published) or ``waiting`` (for traffic).

        Raises
        ------
        service.errors.ServiceError
            Nothing is recorded, except after a failed publish (the goal is recorded ``failed``).
        """
        outcome = "error"
        try:
            goal = check_goal(robot, body, self._settings.default_tolerance, self._settings.tracker_limits())
            async with self._lock(robot):
                if yield_for is not None and self._store.active_for(robot) is not None:
                    raise errors.RobotBusy(f"{robot} got a goal of its own: it is not sent aside")
                if yield_for is not None and robot in self._traffic.paused:
                    raise errors.RobotBusy(f"{robot} is paused: it is not sent aside")
                plan = await self._plan(goal)
                if robot in self._traffic.paused:  # recorded, never driven before the robot is resumed
                    outcome = "waiting"
                    adm = Admission(True, plan, time.time(), None, PAUSE_DETAIL, ())
                    return self.wait(goal, adm, reason=PAUSED)
                for attempt in range(1, LATE_ADMISSIONS + 1):
                    move = None
                    try:
                        adm = await self._traffic.admit(goal, plan)  # reserves now, or the goal waits
                    except errors.GoalOccupied as exc:  # an idle cart on the pose may make way
                        move = None if yield_for is not None else await self._yielding.move(goal, plan,
                                                                                            exc.blocking)
                        if move is None:
                            raise
                        adm = Admission(True, plan, time.time(), None, exc.detail, exc.blocking)
                    if adm.waiting:
                        outcome = "waiting"
                        gid = self.wait(goal, adm, yield_for)
                        await self._make_way(self._traffic.waiting.get(gid), plan, adm.blocking, move)
                        return gid
                    try:
                        enc = await asyncio.to_thread(self.encode, goal, adm.plan, adm.t0)
                        late = time.time() - adm.t0 > T0_PAST_MAX - LATE_MARGIN
                        if not late:
                            rec = self.record(goal, adm.plan, adm.t0, enc, yield_for)
                        elif attempt == LATE_ADMISSIONS:
                            raise errors.ServiceLate(
                                f"the service ran {time.time() - adm.t0:.1f} s behind the start it chose "
                                f"at each of {LATE_ADMISSIONS} admissions (trackers take {T0_PAST_MAX:g} s): "
                                "it is overloaded; nothing was recorded, repeat the request")
                    except errors.ServiceError:
                        self._traffic.unreserve(robot, plan.start)  # nothing recorded
                        raise
                    if not late:
                        break
                    self._traffic.unreserve(robot, plan.start)  # admitted afresh, from a new start
                self._traffic.named(robot, rec.goal_id, rec.preempted)
                try:
                    await self.publish(rec)
                except errors.ServiceError:
                    self._traffic.goal_ended(robot, rec.goal_id, GoalState.FAILED.value)
                    raise
            outcome = "accepted"
            return rec.goal_id
        except errors.ServiceError as exc:
            outcome = exc.code
            raise
        finally:
            self._metrics.goals_submitted.labels(Mode(body.mode).value, outcome).inc()

    def _document(self, plan: Plan) -> dict[str, Any] | None:
        """The reference's JSON document, written once: the same one goes on the wire and in the log."""
        if plan.reference is None:
            return None
        return codec.to_json(plan.reference, dt=self._settings.trajectory_dt)

    def encode(self, goal: CheckedGoal, plan: Plan, t0: float, goal_id: str | None = None,
               rev: int = 0) -> Encoded:
        """Encode the reference of ``goal`` (revision ``rev``, starting at ``t0`` [s UNIX]); touches no
        shared state, so it runs on a worker thread (a long reference takes a while to sample and write).

        Raises
        ------
        service.errors.InvalidRequest
            A payload the protocol refuses (NaN/Inf, a bad field).
        service.errors.ReferenceTooLarge
            The message is larger than the trackers take (``wire.payloads.Reference.MAX_BYTES``).
        """
        goal_id = goal_id or uuid.uuid4().hex
        try:
            doc = self._document(plan)
            payload = reference_payload(goal, goal_id, t0, doc, rev)
        except ProtocolError as exc:
            raise errors.InvalidRequest(str(exc), field=exc.field or "body") from exc
        if len(payload) > Reference.MAX_BYTES:
            raise errors.ReferenceTooLarge(
                f"the reference message is {len(payload)} bytes, over the trackers' cap of "
                f"{Reference.MAX_BYTES} bytes: raise the limits or trajectory_dt, or split the goal",
                field="limits")
        return Encoded(goal_id, payload, _text(doc))

    def _lock(self, robot: str) -> asyncio.Lock:
        return self._locks(robot)

    async def _plan(self, goal: CheckedGoal) -> Plan:
        """Plan ``goal`` from its robot's fresh pose, its latency recorded (path goals)."""
        start = start_pose(self._link.require(), self._store, goal.robot, self._settings.pose_stale_after)
        t_plan = time.perf_counter()
        try:
            plan = await plan_goal(goal, start, self._planner, self._maps.ref, self._settings)
        except errors.ServiceError as exc:
            self._metrics.plan_seconds.labels(exc.code).observe(time.perf_counter() - t_plan)
            raise
        if goal.mode == Mode.PATH:
            self._metrics.plan_seconds.labels("ok").observe(plan.summary.plan_time)
        return plan

    # ---------------------------------------------------------------------------------------- record

    def record(self, goal: CheckedGoal, plan: Plan, t0: float, encoded: Encoded | None = None,
               yield_for: YieldFor | None = None) -> Recorded:
        """Encode the goal's first reference (unless ``encoded`` already), then record the goal
        ``accepted``, preempting the robot's active goal.

        Parameters
        ----------
        goal : CheckedGoal
        plan : Plan
            The admitted plan (its reference retimed by the schedule).
        t0 : float
            [s UNIX] start of the reference.
        encoded : Encoded, optional
            Its reference encoded by :meth:`encode` (off the event loop); None encodes it here.
        yield_for : YieldFor, optional
            A YIELD goal: recorded with reason ``YIELD``, its detail, and the goal it makes way for.

        Returns
        -------
        Recorded
            What :meth:`publish` sends.

        Raises
        ------
        service.errors.InvalidRequest
            Nothing recorded: a start far from now (:func:`check_t0`), a payload the protocol refuses
            (NaN/Inf, a bad field) or one too large (:meth:`encode`).
        service.errors.StorageFull
            Nothing recorded: the goal log is full.
        """
        check_t0(t0)
        enc = encoded or self.encode(goal, plan, t0)
        prev = self._insert(goal, enc.goal_id, plan, t0, reference=enc.text, yield_for=yield_for)
        return Recorded(enc.goal_id, goal.robot, enc.payload, t0, prev["id"] if prev is not None else None)

    def _insert(self, goal: CheckedGoal, goal_id: str, plan: Plan, now: float,
                waiting: str | None = None, reference: str | None = None,
                yield_for: YieldFor | None = None, reason: str = TRAFFIC) -> dict[str, Any] | None:
        """Insert the goal in the log and preempt the robot's previous active goal.

        Parameters
        ----------
        goal : CheckedGoal
        goal_id : str
        plan : Plan
            Its summary is recorded.
        now : float
            [s UNIX] the record's time (an accepted goal's start ``t0``).
        waiting : str, optional
            The detail of a goal recorded ``waiting`` (with ``reason``); None records it ``accepted``.
        reference : str, optional
            The JSON text of the reference sent (an accepted path goal), recorded with the goal.
        yield_for : YieldFor, optional
            A YIELD goal: the goal it makes way for (an accepted one has reason ``YIELD`` and its detail).
        reason : str
            The reason of a goal recorded ``waiting``: ``TRAFFIC``, or ``PAUSED`` (its robot is paused).

        Returns
        -------
        dict or None
            The robot's previous active goal (as it was before it was preempted), or None.
        """
        prev = self._store.active_for(goal.robot)
        record = {
            "id": goal_id,
            "robot": goal.robot,
            "mode": goal.mode.value,
            "state": GoalState.ACCEPTED.value if waiting is None else GoalState.WAITING.value,
            "pose": list(goal.pose),
            "tolerance": list(goal.tolerance),
            "limits": goal.limits,
            "law": goal.law.spec,
            "created_at": now,
            "updated_at": now,
            "started_at": now if waiting is None else None,
            "summary": plan.summary.model_dump(mode="json"),
        }
        if yield_for is not None:
            record["yield_for"] = yield_for.serves
            record["reason"], record["detail"] = YIELD, yield_for.detail
        if waiting is not None:
            record["reason"] = reason
            record["detail"] = waiting
        # one transaction: a full goal log (StorageFull) records neither the goal nor the preemption
        self._store.insert(record, reference,
                           preempt=None if prev is None else (prev["id"], f"{PREEMPTED_BY}{goal_id}"))
        return prev

    # --------------------------------------------------------------------------------------- publish

    async def publish(self, rec: Recorded) -> None:
        """Check the reference's start (:func:`check_t0`) and send it to the tracker.

        A start far from now marks the goal failed (``INVALID_REFERENCE``) and raises
        :class:`~service.errors.InvalidRequest` (nothing is sent); a transport failure marks it failed
        (``ZENOH_UNAVAILABLE``) and raises :class:`~service.errors.TransportUnavailable`.
        """
        transport = self._link.require()

        def send() -> None:  # on a thread: the payload may be large
            check_t0(rec.t0)
            transport.send_reference(rec.robot, rec.payload)

        try:
            await asyncio.to_thread(send)
        except errors.InvalidRequest as exc:
            self._store.transition(rec.goal_id, GoalState.FAILED.value, "INVALID_REFERENCE", exc.detail)
            raise
        except Exception as exc:  # noqa: BLE001 - any transport failure
            self._store.transition(rec.goal_id, GoalState.FAILED.value, "ZENOH_UNAVAILABLE", str(exc))
            raise errors.TransportUnavailable(f"cannot publish the reference: {exc}") from exc
        self._delivery.published(rec.goal_id, rec.robot, rec.payload, rec.t0)  # until a tracker has it

    # ------------------------------------------------------------------------------------------ wait

    def wait(self, goal: CheckedGoal, adm: Admission, yield_for: YieldFor | None = None,
             reason: str = TRAFFIC) -> str:
        """Record a goal ``waiting`` (``reason`` TRAFFIC, or PAUSED), preempting the robot's active goal.

        The preempted goal's cart is told to stop when it was driving (or held in place); the new goal
        is retried by :meth:`run`.

        Parameters
        ----------
        goal : CheckedGoal
        adm : Admission
            The schedule's verdict: why the goal waits (``detail``, ``blocking``) and its plan.
        yield_for : YieldFor, optional
            A YIELD goal: the goal it makes way for.

        Returns
        -------
        str
            The new goal's id.
        """
        goal_id = uuid.uuid4().hex
        now = time.time()
        detail = f"waiting for traffic: {adm.detail}" if reason == TRAFFIC else adm.detail
        prev = self._insert(goal, goal_id, adm.plan, now, waiting=detail, yield_for=yield_for, reason=reason)
        if prev is not None:
            # waiting in place (or published after a wait): its tracker holds the cart
            in_place = self._traffic.revision(prev["id"]) is not None
            self._traffic.forget(prev["id"])
            transport = self._link()
            if (prev["state"] != GoalState.WAITING.value or in_place) and transport is not None:
                try:
                    transport.send_cancel(goal.robot, prev["id"], preempted_by=goal_id)
                except Exception:  # noqa: BLE001 - the cart keeps its reservation, it is still reserved
                    log.warning("could not stop %s's preempted goal %s", goal.robot, prev["id"])
                self._delivery.expect_stop(prev["id"], goal.robot, GoalState.PREEMPTED.value,
                                           preempted_by=goal_id)  # sent again
                self._traffic.goal_ended(goal.robot, prev["id"], GoalState.PREEMPTED.value)
        self._traffic.add_waiting(Waiting(goal_id, goal, now, adm.blocking, detail, plan=adm.plan))
        return goal_id

    async def _make_way(self, w: Waiting | None, plan: Plan, blocking: tuple[str, ...],
                        move: Move | None = None) -> None:
        """Send aside an idle cart of ``blocking`` in the way of the waiting goal ``w`` (``move``, when
        already chosen; :meth:`Yielding.make_way <service.traffic.yielding.Yielding.make_way>`, its YIELD
        goal submitted here); its detail then names it, and it is rescheduled at once, behind it."""
        if w is None or not blocking:
            return
        try:
            made = await self._yielding.make_way(w.goal_id, w.goal, plan, blocking, self.submit, move)
        except Exception as exc:  # noqa: BLE001 - the goal waits as it would have
            log.warning("no cart sent aside for goal %s: %s", w.goal_id, exc)
            return
        if not made:
            return
        w.detail = f"{w.detail}; " + ", ".join(f"{r} makes way (goal {g})" for r, g in made)
        self._store.transition(w.goal_id, GoalState.WAITING.value, TRAFFIC, w.detail)
        self._traffic.changed()

    def retime(self, adm: Admission, goal: CheckedGoal, goal_id: str) -> None:
        """An active goal a held cart's reservation met waits: in place when it can
        (:meth:`_wait_in_place`), else preempted by the same goal recorded ``waiting``; one re-timed past
        ``Settings.max_revisions`` fails instead (:meth:`_revision_limit`)."""
        if self._revision_limit(goal, goal_id, (self._traffic.revision(goal_id) or 0) + 1):
            return
        if not self._wait_in_place(goal, goal_id, adm.detail, adm.blocking):
            self.wait(goal, adm)

    def _revision_limit(self, goal: CheckedGoal, goal_id: str, rev: int) -> bool:
        """Fail ``goal_id`` ``REVISION_LIMIT`` (its cart told to stop, its reservation released) when
        its next revision ``rev`` would pass ``Settings.max_revisions``; False (nothing done) otherwise.

        A goal its cart cannot follow is re-timed again and again (each revision restarts its
        reference): the cap makes it end with a clear reason instead of running for ever.
        """
        cap = self._settings.max_revisions
        if rev <= cap:
            return False
        detail = (f"re-timed past {cap} revisions of its reference (setting max_revisions): its cart "
                  "cannot follow it")
        self._fail(goal, goal_id, REVISION_LIMIT, detail)
        return True

    def _fail(self, goal: CheckedGoal, goal_id: str, reason: str, detail: str) -> None:
        """Fail ``goal_id`` with ``reason`` (one of ``wire.payloads.SERVICE_FAILURES``): out of the waiting
        goals, ``failed`` in the log, its cart told to stop (the cancel names the reason, so that the
        tracker ends it ``failed`` too), its reservation released."""
        self._traffic.take_waiting(goal_id)
        if self._store.transition(goal_id, GoalState.FAILED.value, reason, detail) is None:
            return  # it ended meanwhile
        log.warning("%s's goal %s failed: %s", goal.robot, goal_id, detail)
        transport = self._link()
        if transport is not None:
            try:
                transport.send_cancel(goal.robot, goal_id, failed=reason)
            except Exception:  # noqa: BLE001 - the cart keeps its reservation where it may still brake
                log.warning("could not stop %s's failed goal %s", goal.robot, goal_id)
        self._traffic.goal_ended(goal.robot, goal_id, GoalState.FAILED.value)

    def note_telemetry(self, robot: str, data: dict[str, Any]) -> None:
        """A trusted telemetry: a hold (or its end) replaces the robot's reservation and the goals that
        would now meet it wait (:meth:`retime`)."""
        self._traffic.note_telemetry(robot, data, self.retime)

    def _wait_in_place(self, goal: CheckedGoal, goal_id: str, detail: str, blocking: tuple[str, ...],
                       reason: str = TRAFFIC) -> bool:
        """Re-time an executing path goal in place: ``waiting`` (``reason``: TRAFFIC, or PAUSED) under its own
        id, its cart stopped where it stands by a standing reference (the next revision), the braking hull
        reserved; the retry
        then publishes the scheduled reference as the revision after.  False (nothing done) when it
        cannot be: not a path goal, no transport, no fresh pose of the cart, the goal no longer active."""
        transport = self._link()
        if goal.mode != Mode.PATH or transport is None:
            return False
        try:
            pose = start_pose(transport, self._store, goal.robot, self._settings.pose_stale_after)
        except errors.ServiceError:
            return False
        now = time.time()
        rev = (self._traffic.revision(goal_id) or 0) + 1
        info = transport.robot(goal.robot)
        measured = (float(info.pose.v), float(info.pose.omega)) if info is not None and info.pose else None
        stand = standing.stand_in_place(self._traffic.reservation(goal.robot), goal, goal_id, rev, now, pose,
                                        measured)
        if stand is None:
            return False
        payload, speed, brake = stand
        full = f"waiting for traffic: {detail}" if reason == TRAFFIC else detail
        if self._store.transition(goal_id, GoalState.WAITING.value, reason, full) is None:
            return False
        self._send_standing(goal.robot, goal_id, payload)
        w = Waiting(goal_id, goal, now, blocking, full, now + standing.STAND_HOLD)
        self._traffic.stood(w, rev, pose, speed, brake)
        return True

    def _refresh_stand(self, w: Waiting) -> None:
        """Publish a fresh standing reference for a goal waiting in place whose hold ends soon."""
        now = time.time()
        transport = self._link()
        if w.stand_until is None or now < w.stand_until - standing.STAND_REFRESH or transport is None:
            return
        pose = start_pose(transport, self._store, w.goal.robot, self._settings.pose_stale_after)
        rev = (self._traffic.revision(w.goal_id) or 0) + 1
        payload, _ = standing.standing_payload(w.goal, w.goal_id, pose, 0.0, 0.0, None, rev, now)
        transport.send_reference(w.goal.robot, payload)
        self._traffic.published(w.goal_id, rev)
        w.stand_until = now + standing.STAND_HOLD

    def _send_standing(self, robot: str, goal_id: str, payload: bytes) -> None:
        """Send a standing reference; a failure leaves the goal waiting (the retry publishes the next
        revision)."""
        try:
            self._link.require().send_reference(robot, payload)
        except Exception:  # noqa: BLE001 - it is waiting in the log; the retry publishes the next revision
            log.warning("could not hold %s's goal %s in place", robot, goal_id)

    # ----------------------------------------------------------------------------------------- retry

    async def run(self) -> None:
        """Reschedule the waiting goals whenever the schedule changes (and every RETRY_PERIOD); while a cart
        is held, check every HOLD_CHECK that its reports still come."""
        last_retry = -math.inf
        while True:
            woke = await self._traffic.wait_change(self._traffic.check_period)
            self._traffic.expire_holds(self.retime)
            try:
                await self._yielding.settle(self.submit)  # carts sent aside return, when configured
            except Exception as exc:  # noqa: BLE001 - the rescheduling goes on
                log.warning("carts sent aside not followed: %s", exc)
            if not woke and time.monotonic() - last_retry < RETRY_PERIOD:
                continue
            last_retry = time.monotonic()
            await self._resolve_deadlocks()  # first: a cycle's members would only be retried in vain
            for w in self._traffic.waiting_goals():
                if self._deadlocks is not None and self._deadlocks.open_cycles(time.time()):
                    break  # a cycle formed meanwhile: resolved first, on the next turn (the loop was woken)
                try:
                    await self.retry(w)
                    w.stranded_since = None
                except (errors.PoseStale, errors.RobotOffline) as exc:  # nothing can start it: it fails
                    w.stranded_since = w.stranded_since or time.time()  # (as a held goal past its grace)
                    if time.time() - w.stranded_since >= STRANDED_AFTER and self._traffic.take_waiting(
                            w.goal_id):
                        self._store.transition(w.goal_id, GoalState.FAILED.value, "POSE_STALE", str(exc))
                except asyncio.CancelledError:
                    raise
                except Exception as exc:  # noqa: BLE001 - one goal's trouble never stops the others
                    log.info("waiting goal %s not scheduled: %s", w.goal_id, exc)

    async def retry(self, w: Waiting) -> None:
        """Plan a waiting goal again and admit it; once admitted it is published under its own id (the
        revision after its standing one when it waited in place)."""
        async with self._lock(w.goal.robot):
            row = self._store.get(w.goal_id)
            if row is None or row["state"] != GoalState.WAITING.value:
                self._traffic.take_waiting(w.goal_id)
                return
            self._refresh_stand(w)
            if w.goal.robot in self._traffic.paused:  # held where it stands until resumed
                return
            if self._traffic.deferred(w.goal.robot):  # re-timed by a hold that lasts: after its end
                return
            if w.resume_at is not None and time.time() < w.resume_at:
                return  # its cart is stepping aside (a deadlock): planned from where it stops
            stale_after = self._settings.pose_stale_after
            start = start_pose(self._link.require(), self._store, w.goal.robot, stale_after)
            plan = await plan_goal(w.goal, start, self._planner, self._maps.ref, self._settings)
            if not self._traffic.is_waiting(w.goal_id):  # canceled while planning
                return
            try:
                adm = await self._traffic.admit(w.goal, plan)
            except errors.GoalOccupied as exc:
                adm = Admission(True, plan, time.time(), None, str(exc), exc.blocking)
            if not self._traffic.is_waiting(w.goal_id):  # canceled while it was admitted: never published
                if not adm.waiting:
                    self._traffic.unreserve(w.goal.robot, plan.start)
                return
            if adm.waiting:
                detail = f"waiting for traffic: {adm.detail}"
                changed = detail != w.detail
                self._traffic.still_waits(w, detail, adm.blocking, adm.plan)
                if changed:
                    self._store.transition(w.goal_id, GoalState.WAITING.value, TRAFFIC, detail)
                await self._make_way(w, plan, adm.blocking)
                return
            await self._start_waiting(w, adm)

    async def _start_waiting(self, w: Waiting, adm: Admission) -> None:
        """Publish a waiting goal its admission ``adm`` scheduled (reserved), under its own id (the revision
        after its standing one when it waited in place); under the robot's lock.  A start that aged past
        what the trackers take (less :data:`LATE_MARGIN`) while the reference was encoded leaves the goal
        waiting, its reservation released, to be admitted afresh (never failed for the service's delay)."""
        summary = adm.plan.summary.model_copy(update={"waited": adm.t0 - w.since})
        plan = Plan(adm.plan.start, adm.plan.reference, summary)
        last = self._traffic.revision(w.goal_id)
        rev = 0 if last is None else last + 1  # in place: the next revision
        if self._revision_limit(w.goal, w.goal_id, rev):
            return
        try:  # on a thread: a long reference takes a while to sample and write
            enc = await asyncio.to_thread(self.encode, w.goal, plan, adm.t0, w.goal_id, rev)
        except errors.ServiceError as exc:  # too large for the trackers: it can never start
            if self._traffic.take_waiting(w.goal_id) is not None:
                self._store.transition(w.goal_id, GoalState.FAILED.value, exc.code, exc.detail)
                self._traffic.goal_ended(w.goal.robot, w.goal_id, GoalState.FAILED.value)
            return
        if time.time() - adm.t0 > T0_PAST_MAX - LATE_MARGIN:  # the service ran late (an overloaded machine)
            self._traffic.unreserve(w.goal.robot, plan.start)  # waiting on: admitted afresh on the next round
            log.warning("%s's goal %s: the service ran %.1f s behind the start it was admitted at; it waits "
                        "on and is admitted again", w.goal.robot, w.goal_id, time.time() - adm.t0)
            self._traffic.changed()
            return
        if not self._store.start_waiting(w.goal_id, enc.text, plan.summary.model_dump(mode="json"),
                                         adm.t0):  # no longer waiting in the log (canceled): never sent
            self._traffic.take_waiting(w.goal_id)
            self._traffic.unreserve(w.goal.robot, plan.start)
            return
        self._traffic.take_waiting(w.goal_id)
        self._traffic.published(w.goal_id, rev)
        self._traffic.named(w.goal.robot, w.goal_id)
        await self.publish(Recorded(w.goal_id, w.goal.robot, enc.payload, adm.t0, None))

    # ------------------------------------------------------------------------------------------ pause

    async def pause(self, robot: str) -> dict[str, Any] | None:
        """Pause ``robot``: its active goal waits (reason ``PAUSED``) and is never retried until
        :meth:`resume` — a path goal being driven is re-timed in place (its cart stopped where it stands by
        a standing reference, its footprint reserved there), a waiting one stays waiting — and a goal posted
        meanwhile is recorded ``waiting`` (``PAUSED``) without being driven.  Idempotent.

        Returns
        -------
        dict or None
            The robot's active goal as recorded after the pause, or None (idle).

        Raises
        ------
        service.errors.NotPausable
            Its goal is a park or point goal being driven, or its cart has no fresh pose: nothing changed.
        """
        async with self._lock(robot):
            row = self._store.active_for(robot)
            if row is not None and row["state"] != GoalState.WAITING.value:
                entry = self._traffic.goal_of(row["id"])
                if entry is None or entry[0].mode != Mode.PATH:
                    raise errors.NotPausable(
                        f"{robot}'s goal {row['id']} is a {row['mode']} goal being driven: only a path goal "
                        "is held in place (cancel it instead)")
                if not self._wait_in_place(entry[0], row["id"], PAUSE_DETAIL, (), reason=PAUSED):
                    raise errors.NotPausable(f"{robot}'s goal {row['id']} cannot be held in place now "
                                             "(no fresh pose of its cart)")
            elif row is not None:
                self._store.transition(row["id"], GoalState.WAITING.value, PAUSED, PAUSE_DETAIL)
            self._traffic.paused.add(robot)
            return self._store.active_for(robot)

    async def resume(self, robot: str) -> dict[str, Any] | None:
        """Resume ``robot`` (a robot not paused is left as it is): its goal waiting ``PAUSED`` waits for
        traffic again, and is rescheduled from where the cart stands at once.  Returns its active goal."""
        async with self._lock(robot):
            if robot in self._traffic.paused:
                self._traffic.paused.discard(robot)
                row = self._store.active_for(robot)
                if row is not None and row["state"] == GoalState.WAITING.value and row["reason"] == PAUSED:
                    self._store.transition(row["id"], GoalState.WAITING.value, TRAFFIC,
                                           "waiting for traffic: resumed")
                self._traffic.changed()
            return self._store.active_for(robot)

    # ------------------------------------------------------------------------------------- deadlocks

    async def _resolve_deadlocks(self) -> None:
        """Resolve the deadlocks of the wait-for graph that are due (:meth:`Deadlocks.resolve`), under
        their members' locks (taken in order of robot id): one member steps aside, one goes first."""
        if self._deadlocks is None:
            return
        for c in self._deadlocks.open_cycles(time.time()):
            try:
                async with AsyncExitStack() as stack:
                    for robot in sorted(c.members):
                        await stack.enter_async_context(self._lock(robot))
                    waiting = {w.goal.robot: w for w in self._traffic.waiting_goals()}
                    res = await self._deadlocks.resolve(c, waiting, self._traffic.schedule, self._pose)
                    if res is not None:
                        await self._apply_resolution(res, waiting)
                    elif self._deadlocks.given_up(c, time.time()):
                        self._give_up(c, waiting)
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # noqa: BLE001 - a failed resolution is tried again
                log.warning("deadlock %s not resolved: %s", "/".join(c.members), exc)
            self._traffic.changed()

    def _give_up(self, c: Cycle, waiting: dict[str, Waiting]) -> None:
        """A cycle no member could resolve for ``GIVE_UP_AFTER``: its youngest member's goal fails
        ``DEADLOCK`` (its cart stands; the others wait on for a way that is now free of its goal)."""
        members = [r for r in c.members if r in waiting]
        if not members:
            return
        youngest = waiting[max(members, key=lambda r: waiting[r].since)]
        detail = (f"deadlock {c.path}: no member could step aside for {self._deadlocks.give_up_after:g} s "
                  "(its goal ends so that the others can go)")
        self._deadlocks.gave_up(c, youngest.goal.robot)
        self._fail(youngest.goal, youngest.goal_id, DEADLOCK, detail)

    def _pose(self, robot: str) -> tuple[float, float, float]:
        return start_pose(self._link.require(), self._store, robot, self._settings.pose_stale_after)

    async def _apply_resolution(self, res: Resolved, waiting: dict[str, Waiting]) -> None:
        """Publish a resolved deadlock: the step aside (a revision of the stepping member's goal, which
        keeps waiting and is retried once its run ends), then the first member's goal, which is timed
        behind it and so is published only when the step aside was sent."""
        ws, wf = waiting[res.cycle.aside or ""], waiting[res.cycle.first or ""]
        if self._send_aside(ws, wf, res) and self._traffic.is_waiting(wf.goal_id):
            await self._start_waiting(wf, Admission(False, res.first_plan, res.t0, None))
        else:
            self._traffic.unreserve(wf.goal.robot, res.first_plan.start)

    def _send_aside(self, ws: Waiting, wf: Waiting, res: Resolved) -> bool:
        """Publish ``ws``'s step aside for ``wf`` as the next revision of its goal, which stays
        ``waiting``; False (its reservation released where it stands) when it cannot be sent."""
        last = self._traffic.revision(ws.goal_id)
        rev = 0 if last is None else last + 1
        if self._revision_limit(ws.goal, ws.goal_id, rev):
            return False
        doc = res.aside_plan.reference.to_json(dt=standing.STAND_JSON_DT)
        doc["traffic"] = {"standing": True, "hold": standing.STAND_HOLD, "aside_for": wf.goal_id}
        detail = (f"waiting for traffic: stepping aside for goal {wf.goal_id} of {wf.goal.robot} "
                  f"(deadlock {res.cycle.path})")
        try:
            payload = reference_payload(ws.goal, ws.goal_id, res.t0, doc, rev)
            if self._store.transition(ws.goal_id, GoalState.WAITING.value, TRAFFIC, detail) is None:
                raise errors.GoalNotActive(f"goal {ws.goal_id} ended")
            self._link.require().send_reference(ws.goal.robot, payload)
        except Exception as exc:  # noqa: BLE001 - nothing moves: both goals wait on
            log.warning("%s's step aside for %s not sent: %s", ws.goal.robot, wf.goal.robot, exc)
            self._traffic.unreserve(ws.goal.robot, res.aside_plan.start)
            return False
        self._traffic.published(ws.goal_id, rev)
        self._traffic.named(ws.goal.robot, ws.goal_id)
        ws.detail, ws.resume_at = detail, res.aside_end
        ws.stand_until = res.t0 + float(res.aside_plan.reference.duration)
        return True

    # ---------------------------------------------------------------------------------------- cancel

    async def cancel(self, row: dict[str, Any], progress: dict[str, Any] | None, still_runs: bool,
                     wait: float) -> bool:
        """Cancel the goal ``row`` (as read from the log); True once its owner confirmed the stop.

        The log says ``canceled`` at once, before any await, so neither a retry nor a submission of the
        robot publishes the goal after this (:meth:`retry` honours :meth:`GoalStore.start_waiting`).  The
        cancel goes out at once when the robot's lock is taken (a newer goal of the robot being planned
        must not delay the stop), and again under the lock, so it follows any reference of the robot
        being published; :class:`~service.goals.delivery.Delivery` sends it again until the goal's owner
        confirms it, and releases the cart's reservation then.

        Parameters
        ----------
        row : dict
            The goal as the log has it.
        progress : dict or None
            Its newest progress, recorded with the cancel.
        still_runs : bool
            Its owner's telemetry shows it running (a goal the log has as ended is canceled too).
        wait : float
            [s] how long to wait for the owner's confirmation.

        Raises
        ------
        service.errors.GoalNotActive
            The goal ended per its owner and no stop of it is pending (the cancel is sent anyway).
        service.errors.TransportUnavailable
            The service has no transport (not started).
        """
        transport = self._link.require()
        gid, robot = row["id"], row["robot"]
        published = not (row["state"] == GoalState.WAITING.value and self._traffic.revision(gid) is None)
        full: errors.StorageFull | None = None
        try:
            if row["state"] in _ACTIVE:
                self._traffic.forget(gid)  # off the waiting list: the retry sees it
                self._store.transition(gid, GoalState.CANCELED.value, "CANCELED", "canceled by request",
                                       progress)
            elif still_runs:
                log.warning("goal %s was %s in the log but its owner still runs it: canceled", gid,
                            row["state"])
                self._store.override(gid, GoalState.CANCELED.value, "CANCELED",
                                     "canceled by request (its owner still ran it)")
            elif not self._delivery.cancel_pending(gid):
                try:
                    await asyncio.to_thread(transport.send_cancel, robot, gid)
                except Exception as exc:  # noqa: BLE001 - it ended anyway
                    log.warning("could not send the cancel of %s's ended goal %s: %s", robot, gid, exc)
                raise errors.GoalNotActive(f"goal {gid} is already {row['state']}")
        except errors.StorageFull as exc:  # not recorded: the cart must stop all the same
            full = exc
        lock = self._lock(robot)
        if lock.locked():
            try:
                await asyncio.to_thread(transport.send_cancel, robot, gid)
            except Exception as exc:  # noqa: BLE001 - sent again under the lock, then followed
                log.warning("could not send the cancel of %s's goal %s: %s", robot, gid, exc)
        async with lock:
            now = self._store.get(gid) or row
            ended = now["state"] if now["state"] not in _ACTIVE else GoalState.CANCELED.value
            await self._delivery.cancel(gid, robot, ended, published)
        if full is not None:
            raise errors.StorageFull(f"the cancel of goal {gid} was sent to its tracker (the cart stops), "
                                     f"but recording it failed: {full.detail}") from full
        return await self._delivery.wait_stopped(gid, wait)

    # ------------------------------------------------------------------------------------ life cycle

    def start(self) -> None:
        """Run :meth:`run` on the loop (call once the transport is open)."""
        self._task = asyncio.get_running_loop().create_task(self.run(), name="reschedule")

    async def stop(self) -> None:
        task, self._task = self._task, None
        await cancel_and_wait(task)


def _text(doc: dict[str, Any] | None) -> str | None:
    """The JSON text of a reference document as the goal log keeps it (NaN and Inf refused)."""
    return None if doc is None else dumps(doc, separators=(", ", ": "))  # in pieces (it runs on a thread)
