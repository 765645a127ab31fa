"""What the service sends a tracker counts once the tracker confirms it: a reference until a tracker
reports its goal, a cancel until the goal's owner reports it ended (or holds it no more).

Zenoh delivers a put only to the subscribers that match at that moment.  A tracker whose session the router
dropped (a process stopped longer than its lease, a hung host) gets neither the references nor the cancels
sent meanwhile, and when it comes back it drives on the goal it had.  So nothing sent is taken as done:

- **A cancel** (:meth:`Delivery.cancel`, :meth:`Delivery.expect_stop`) is sent at once, then again after
  :data:`CANCEL_RETRY_FIRST` s, the wait doubling up to :data:`CANCEL_RETRY_MAX` s, and at once whenever a
  tracker appears (liveliness) or reports the goal running (each send under the robot's lock, so it never
  overtakes a newer goal's reference being published), until it is *confirmed*: a status of the goal in
  a terminal state from a tracker the ownership rules take for the robot (:mod:`service.goals.owners`), or a
  goal-board answer (``P/tracker/*/goals``, :mod:`service.goals.reconcile`) from a tracker that speaks for
  the robot (it holds its claim, or no live tracker does, or it is the goal's owner) in which the goal is
  ended or absent, while no answer reports it running.  Until then the goal's reservation is kept (its cart
  may still drive it) and the API shows it ``cancel_pending``.  After :data:`CANCEL_GIVE_UP` s the service
  stops re-sending (warned, counted) and releases the reservation; reconciliation still re-cancels a goal a
  tracker reports running (:meth:`Delivery.recancel`).
- **A goal's first reference** (:meth:`Delivery.published`) is confirmed by any status of the goal from a
  tracker that speaks for the robot, or by the goal on such a tracker's board.  When such a tracker answers
  without it, or a tracker appears, it is published again (the same bytes, under the robot's lock, only
  while the goal is still its robot's newest and ``accepted``, and only while its start is within
  :data:`~service.goals.reference.T0_PAST_MAX` s: a tracker refuses an older one).  Unconfirmed
  ``reference_confirm_timeout`` s after it was first published, the goal fails :data:`TRACKER_UNCONFIRMED`
  and a cancel follows it as above (its reservation kept until the cancel is confirmed: a tracker may still
  have it).

A goal's status carries no revision, so a later revision of a goal already confirmed is not followed here.

Bounded: at most :data:`MAX_PENDING` goals are followed (past it the oldest is given up, counted).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections import OrderedDict
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

from process.tasks import cancel_and_wait
from service.errors import StorageFull
from service.goals.locks import RobotLocks
from service.goals.reconcile import Board
from service.goals.reference import T0_PAST_MAX
from service.goals.states import ACTIVE_STATES, GoalState, failed_by_service, preempted_by
from service.goals.store import GoalStore
from service.robots.transport import Link
from service.traffic.admission import Traffic
from wire.payloads import Status

log = logging.getLogger("refcart.service.delivery")

TRACKER_UNCONFIRMED = "TRACKER_UNCONFIRMED"  # reason: no tracker confirmed the goal's reference in time
CANCEL_RETRY_FIRST = 0.25  # [s] a cancel not yet confirmed is sent again this long after the first send
CANCEL_RETRY_MAX = 2.0  # [s] the wait between two sends doubles up to this
CANCEL_GIVE_UP = 600.0  # [s] a cancel unconfirmed this long is no longer re-sent (trackers' HISTORY_TIME)
REFERENCE_RETRY_FIRST = 0.5  # [s] an unconfirmed reference is published again this long after, doubling
REFERENCE_RETRY_MAX = 2.0  # [s]
MAX_PENDING = 1024  # [-] goals followed at once (references and cancels)
TICK = 0.1  # [s] the loop looks at what is due this often
_ACTIVE = frozenset(s.value for s in ACTIVE_STATES)


@dataclass
class _Pending:
    goal_id: str
    robot: str
    since: float  # [s monotonic] first send
    due: float  # [s monotonic] next send
    delay: float  # [s] wait before the send after next
    sent: int = 0  # [-] sends so far
    ended: str = GoalState.CANCELED.value  # (cancels) the state the reservation is released with
    release: bool = True  # (cancels) release the reservation once confirmed (not done before)
    preempted_by: str | None = None  # (cancels) the goal replacing it: every send says so
    failed: str | None = None  # (cancels) the reason the service failed it with: every send says so
    payload: bytes = b""  # (references) the encoded reference
    t0: float = 0.0  # (references) [s UNIX] its start
    deadline: float = math.inf  # (references) [s monotonic] unconfirmed past it: TRACKER_UNCONFIRMED
    lost: bool = False  # (references) a tracker that speaks for the robot answered without it, or appeared
    done: asyncio.Event = field(default_factory=asyncio.Event)  # (cancels) set once confirmed


@dataclass
class Counters:
    """What delivery did since start [-]."""

    cancels_sent: int = 0
    cancels_confirmed: int = 0
    cancels_given_up: int = 0
    recanceled: int = 0  # cancels sent again for a goal ended in the log that a tracker runs
    references_republished: int = 0
    references_confirmed: int = 0
    unconfirmed: int = 0  # goals failed TRACKER_UNCONFIRMED
    evicted: int = 0  # followed goals dropped at MAX_PENDING
    steps: int = 0  # looks at what is due


class Delivery:
    """Follows the references and cancels sent until a tracker confirms them (module docstring).

    Parameters
    ----------
    store : GoalStore
        The goal log (an unconfirmed goal fails there).
    link : Link
        The robots' transport: sends, the trackers alive, who speaks for a robot.
    traffic : Traffic
        A confirmed cancel releases its cart's reservation.
    locks : RobotLocks
        A re-published reference or a failure holds its robot's lock (in order with the goal pipeline).
    owner : callable
        ``goal id -> tracker or None``: the goal's owner (:meth:`~service.goals.owners.GoalOwners.owner`).
    confirm_timeout : float
        [s] a reference no tracker confirmed this long fails TRACKER_UNCONFIRMED.
    clock : callable
        Monotonic clock [s].
    """

    def __init__(self, store: GoalStore, link: Link, traffic: Traffic, locks: RobotLocks,
                 owner: Callable[[str], str | None], confirm_timeout: float,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._store = store
        self._link = link
        self._traffic = traffic
        self._locks = locks
        self._owner = owner
        self.confirm_timeout = confirm_timeout
        self.clock = clock
        self.board: Callable[[], Awaitable[Board | None]] | None = None  # set by the runtime
        self._cancels: OrderedDict[str, _Pending] = OrderedDict()
        self._refs: OrderedDict[str, _Pending] = OrderedDict()
        self._trackers: set[str] = set()
        self._ask = False  # ask the boards at the next step (a cancel was just sent)
        self._last_step = -math.inf  # [s monotonic] the previous step
        self._wake: asyncio.Event | None = None
        self._task: asyncio.Task | None = None
        self.counters = Counters()

    # ------------------------------------------------------------------------------------- queries

    def cancel_pending(self, goal_id: str) -> bool:
        """Whether a cancel of ``goal_id`` awaits its owner's confirmation."""
        return goal_id in self._cancels

    def reference_pending(self, goal_id: str) -> bool:
        """Whether ``goal_id``'s reference awaits a tracker's confirmation."""
        return goal_id in self._refs

    async def wait_stopped(self, goal_id: str, timeout: float) -> bool:
        """Wait up to ``timeout`` [s] for the cancel of ``goal_id`` to be confirmed; True once it is (or
        when none is pending)."""
        e = self._cancels.get(goal_id)
        if e is None:
            return True
        try:
            await asyncio.wait_for(e.done.wait(), timeout)
        except TimeoutError:
            pass
        return e.done.is_set()

    # --------------------------------------------------------------------------------------- cancels

    async def cancel(self, goal_id: str, robot: str, ended: str, published: bool = True) -> None:
        """Send a cancel of ``goal_id`` now and follow it until its owner confirms it; the reservation is
        released with state ``ended`` then.  ``published`` False (nothing of the goal was ever sent): no
        tracker can run it, so it is confirmed at once (the cancel still goes out)."""
        self._refs.pop(goal_id, None)
        if not published:
            self._cancels.pop(goal_id, None)
            await self._send_cancel(robot, goal_id)
            self._traffic.goal_ended(robot, goal_id, ended)
            return
        e = self._follow_cancel(goal_id, robot, ended, True)
        await self._send_cancel(robot, goal_id)
        e.sent += 1
        self._kick()

    def expect_stop(self, goal_id: str, robot: str, ended: str, release: bool = False,
                    preempted_by: str | None = None, failed: str | None = None) -> None:
        """A cancel of ``goal_id`` was just sent (or must be): follow it until its owner confirms it (sent
        again by the loop); ``release``: release the reservation then; ``preempted_by``: the goal that
        replaces it, named in every send (the tracker ends it ``preempted``, as the log does); ``failed``:
        the reason the service failed it with, likewise."""
        self._refs.pop(goal_id, None)
        e = self._follow_cancel(goal_id, robot, ended, release)
        e.preempted_by, e.failed = preempted_by, failed
        self._kick()

    def recancel(self, robot: str, goal_id: str) -> None:
        """A tracker runs ``goal_id``, which the log holds ended by the service: cancel it again, at once."""
        e = self._cancels.get(goal_id)
        if e is None:
            self.counters.recanceled += 1
            log.warning("goal %s of %s: ended in the log but a tracker still runs it; canceled again",
                        goal_id, robot)
            row = self._store.get(goal_id)
            e = self._follow_cancel(goal_id, robot, row["state"] if row else GoalState.CANCELED.value, True)
            if row is not None:
                e.preempted_by = preempted_by(row["state"], row.get("detail"))
                e.failed = failed_by_service(row["state"], row.get("reason"))
        e.due = self.clock()
        self._kick()

    def _follow_cancel(self, goal_id: str, robot: str, ended: str, release: bool) -> _Pending:
        now = self.clock()
        e = self._cancels.get(goal_id)
        if e is None:
            e = _Pending(goal_id, robot, now, now + CANCEL_RETRY_FIRST, 2.0 * CANCEL_RETRY_FIRST, ended=ended,
                         release=release)
            self._cancels[goal_id] = e
            self._bound()
        else:
            e.due, e.delay = now + CANCEL_RETRY_FIRST, 2.0 * CANCEL_RETRY_FIRST
            e.release = e.release or release
        self._ask = True  # the boards may already tell (the goal ended there, or was never there)
        return e

    def _confirm_cancel(self, e: _Pending, why: str, release: bool = True) -> None:
        self._cancels.pop(e.goal_id, None)
        e.done.set()
        self.counters.cancels_confirmed += 1
        log.info("goal %s of %s: stop confirmed (%s) after %d send(s), %.3f s", e.goal_id, e.robot, why,
                 e.sent, self.clock() - e.since)
        if e.release and release:
            self._traffic.goal_ended(e.robot, e.goal_id, e.ended)

    async def _send_cancel(self, robot: str, goal_id: str, preempting: str | None = None,
                           failed: str | None = None) -> None:
        t = self._link()
        if t is None:
            return
        try:
            await asyncio.to_thread(t.send_cancel, robot, goal_id, preempting, failed)
            self.counters.cancels_sent += 1
        except Exception as exc:  # noqa: BLE001 - followed: the loop sends it again
            log.warning("could not send the cancel of %s's goal %s: %s", robot, goal_id, exc)

    # ------------------------------------------------------------------------------------ references

    def published(self, goal_id: str, robot: str, payload: bytes, t0: float) -> None:
        """A goal's first reference was published: follow it until a tracker confirms it."""
        now = self.clock()
        self._refs[goal_id] = _Pending(goal_id, robot, now, now + REFERENCE_RETRY_FIRST,
                                       2.0 * REFERENCE_RETRY_FIRST, sent=1, payload=payload, t0=t0,
                                       deadline=now + self.confirm_timeout)
        self._bound()

    async def _republish(self, e: _Pending) -> None:
        async with self._locks(e.robot):
            row = self._store.get(e.goal_id)
            if (row is None or row["state"] != GoalState.ACCEPTED.value
                    or self._store.newest_id(e.robot) != e.goal_id):
                self._refs.pop(e.goal_id, None)  # ended, waiting, or superseded: nothing to confirm
                return
            t = self._link()
            if t is None:
                return
            try:
                await asyncio.to_thread(t.send_reference, e.robot, e.payload)
                e.sent += 1
                self.counters.references_republished += 1
            except Exception as exc:  # noqa: BLE001 - tried again until the deadline
                log.warning("could not publish %s's goal %s again: %s", e.robot, e.goal_id, exc)

    async def _unconfirmed(self, e: _Pending) -> None:
        """No tracker confirmed ``e``'s reference in time: the goal fails, and a cancel follows it (its
        reservation kept until a tracker confirms the stop)."""
        self._refs.pop(e.goal_id, None)
        async with self._locks(e.robot):
            detail = (f"no tracker confirmed the reference within {self.confirm_timeout:g} s "
                      f"({e.sent} publication(s))")
            try:
                if self._store.transition(e.goal_id, GoalState.FAILED.value, TRACKER_UNCONFIRMED,
                                          detail) is None:
                    return  # ended meanwhile
            except StorageFull as exc:  # not recorded (the log stays accepted): stopped all the same
                log.warning("goal %s of %s: %s not recorded: %s", e.goal_id, e.robot, TRACKER_UNCONFIRMED,
                            exc.detail)
                await self.cancel(e.goal_id, e.robot, GoalState.FAILED.value)
                return
            self.counters.unconfirmed += 1
            log.warning("goal %s of %s failed %s: %s", e.goal_id, e.robot, TRACKER_UNCONFIRMED, detail)
            self._traffic.forget(e.goal_id)
            await self.cancel(e.goal_id, e.robot, GoalState.FAILED.value)

    # -------------------------------------------------------------------------------------- evidence

    def _speaks(self, robot: str, tracker: str, goal_id: str) -> bool:
        t = self._link()
        return t is not None and (t.may_report(robot, tracker) or self._owner(goal_id) == tracker)

    def note_status(self, robot: str, data: dict, ended_by_status: Callable[[str], bool]) -> None:
        """A status the ownership rules took (``data`` a decoded ``wire.payloads.Status``): it confirms the
        goal's reference, confirms its cancel (a terminal state), or, a running state of a goal the log
        holds ended by the service, has it canceled again (``ended_by_status(goal id)``: the log's end came
        from a status, which the ownership rules may reopen instead)."""
        gid, state = data.get("goal_id"), data.get("state")
        if not gid:
            return
        if self._refs.pop(gid, None) is not None:
            self.counters.references_confirmed += 1
        e = self._cancels.get(gid)
        if e is not None:
            if state not in _ACTIVE:
                self._confirm_cancel(e, f"status {state} from {data.get('tracker')}", release=False)
            else:
                e.due = self.clock()  # it runs: send again now
                self._kick()
            return
        if state in _ACTIVE:
            row = self._store.get(gid)
            if row is not None and row["state"] not in _ACTIVE and not ended_by_status(gid):
                self.recancel(robot, gid)

    def note_board(self, board: Board) -> None:
        """The goal boards' answer: confirms the references and cancels it settles (module docstring)."""
        reports, answered = board
        by_goal: dict[str, list[Status]] = {}
        for st in reports:
            if st.goal_id in self._cancels or st.goal_id in self._refs:
                by_goal.setdefault(st.goal_id, []).append(st)
        for gid, e in list(self._refs.items()):
            if any(self._speaks(e.robot, st.tracker, gid) for st in by_goal.get(gid, [])):
                self._refs.pop(gid, None)
                self.counters.references_confirmed += 1
            elif any(self._speaks(e.robot, t, gid) for t in answered):
                e.lost = True  # its tracker answers without it: the put went nowhere
        for gid, e in list(self._cancels.items()):
            mine = by_goal.get(gid, [])
            if any(st.state in _ACTIVE for st in mine):
                continue  # someone runs it: sent again when due
            ended = [st for st in mine if self._speaks(e.robot, st.tracker, gid)]
            heard = [t for t in answered if self._speaks(e.robot, t, gid)]
            if ended:
                self._confirm_cancel(e, f"{ended[0].state} on the board of {ended[0].tracker}")
            elif heard:
                self._confirm_cancel(e, f"not held by {heard[0]}")

    # ------------------------------------------------------------------------------------------ loop

    def _kick(self) -> None:
        if self._wake is not None:
            self._wake.set()

    def _bound(self) -> None:
        for table in (self._cancels, self._refs):
            while len(self._cancels) + len(self._refs) > MAX_PENDING and table:
                gid, e = table.popitem(last=False)
                self.counters.evicted += 1
                log.warning("goal %s of %s no longer followed: %d goals followed (MAX_PENDING)", gid, e.robot,
                            MAX_PENDING)

    async def step(self) -> None:
        """One look at what is due: ask the boards, then send again, re-publish, fail or give up."""
        now = self.clock()
        t = self._link()
        seen = set(t.trackers()) if t is not None else set()
        if seen - self._trackers:  # a tracker (re)appeared: it may have missed every cancel and reference
            for e in self._cancels.values():
                e.due = now
            for e in self._refs.values():
                if e.since <= self._last_step:  # sent before it appeared (a later one: the boards tell)
                    e.due, e.lost = now, True
        self._trackers = seen
        self._last_step = now
        for e in list(self._cancels.values()):
            if now - e.since >= CANCEL_GIVE_UP:
                self._cancels.pop(e.goal_id, None)
                self.counters.cancels_given_up += 1
                log.warning("goal %s of %s: no tracker confirmed its stop in %g s; no longer re-sent",
                            e.goal_id, e.robot, CANCEL_GIVE_UP)
                if e.release:
                    self._traffic.goal_ended(e.robot, e.goal_id, e.ended)
        self.counters.steps += 1
        due = [e for e in [*self._cancels.values(), *self._refs.values()]
               if e.due <= now or e.deadline <= now]
        ask, self._ask = self._ask and bool(self._cancels), False
        if not due and not ask:
            return
        for e in list(self._cancels.values()):  # sent first: the boards then tell whether it took
            if e.due > now:
                continue
            lock = self._locks(e.robot)
            if lock.locked():  # a goal of the robot is being planned or published: the cancel goes after it
                e.due = now + TICK
                continue
            async with lock:  # free: taken at once (a newer goal's reference never follows it unseen)
                await self._send_cancel(e.robot, e.goal_id, e.preempted_by, e.failed)
            e.sent += 1
            e.due, e.delay = now + e.delay, min(2.0 * e.delay, CANCEL_RETRY_MAX)
        if self.board is not None:
            board = await self.board()
            if board is not None:
                self.note_board(board)
        now = self.clock()
        for e in list(self._refs.values()):
            if e.deadline <= now:
                await self._unconfirmed(e)
            elif e.due <= now:
                e.due, e.delay = now + e.delay, min(2.0 * e.delay, REFERENCE_RETRY_MAX)
                if e.lost and time.time() - e.t0 < T0_PAST_MAX:
                    e.lost = False
                    await self._republish(e)

    async def run(self) -> None:
        self._wake = asyncio.Event()
        while True:
            try:
                await asyncio.wait_for(self._wake.wait(), TICK)
            except TimeoutError:
                pass
            self._wake.clear()
            try:
                await self.step()
            except asyncio.CancelledError:
                raise
            except Exception:  # noqa: BLE001 - the next step tries again
                log.exception("delivery step failed")

    def start(self) -> None:
        """Run the loop (call once the transport is open)."""
        t = self._link()
        self._trackers = set(t.trackers()) if t is not None else set()
        self._task = asyncio.get_running_loop().create_task(self.run(), name="delivery")

    async def stop(self) -> None:
        task, self._task = self._task, None
        await cancel_and_wait(task)
