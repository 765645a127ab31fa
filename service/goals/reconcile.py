"""The goal log converges to what the trackers know: reconciliation at start and on every reconnection.

A status message can be lost (a router restart, a dropped sample) and the service can be down when a
goal ends.  The trackers answer a queryable ``P/tracker/<id>/goals`` (:meth:`wire.keys.Keys.goals`,
docs/protocol.md) with the state of the goals they hold and recently finished; :class:`Reconciler`
asks all of them (``P/tracker/*/goals``, every queryable, no consolidation) and feeds each active goal's
report to :meth:`service.events.LiveEvents.apply_status` as a status marked ``recovered`` — so the ownership
rules (:mod:`service.goals.owners`) apply to it as to any status, and a terminal state is recorded with the
tracker's time (``t``), not the time the service learnt it.  A report the ownership rules refuse
changes nothing, with one exception at start: a goal active when the service stopped that a live
tracker reports *ended* is recorded so, rather than aborted, even when the robot's claim has moved to
another tracker since (nobody is bound to the goal after the restart).  The exception is kept to the
start: a goal its former owner finished is not aborted ``SERVICE_RESTART``, while at any other time a
former owner's word (on a stale pose, say) cannot end a goal the robot's new owner still drives.

A ``SERVICE_RESTART`` abort is the service's guess, not a tracker's word: for :data:`OVERRIDE_TIME` s
after it (as long as trackers answer for finished goals) a later report overrides it.  A tracker that
reports the goal ended gives its real outcome and time (``preempted`` when a newer goal preempted it on
the tracker); the robot's claim holder reporting it still running reopens it in that state if it is
still the robot's newest goal (so the log never shows ended a goal a cart still drives).

When (the *rounds*):

- at start, every :data:`TICK` s from the first link to Zenoh until every goal active in the log at
  start is known to a tracker, or the *window* (``REFCART_RECONCILE_WINDOW``, default
  :data:`DEFAULT_WINDOW` s) has passed and a round was answered by every tracker alive (liveliness),
  or :data:`MAX_WINDOWS` windows have passed; then the goals no tracker reported are marked ``aborted`` /
  ``SERVICE_RESTART`` (only those: a goal a tracker still runs is *adopted*, one that finished while the
  service was down gets its real outcome).  ``/readyz`` answers 503 until then;
- when the link to Zenoh comes back (a router restart), and when a tracker not seen before appears;
- every ``REFCART_RECONCILE_PERIOD`` s (default :data:`DEFAULT_PERIOD`) while the log has active goals
  or ``SERVICE_RESTART`` aborts still open to a tracker's word (a status dropped with no reconnection
  to notice).

A round does work proportional to what can change, not to every goal the boards answer for: a report of
a goal ended on its board that the log does not hold active (nor as an open ``SERVICE_RESTART`` abort)
is skipped without reading the log; a board holds up to a thousand finished goals.

A goal the log holds ended by the service (canceled, preempted, failed: not by a tracker's status, which
the ownership rules may reopen instead) that a tracker reports running lost its cancel: every round sends
it again, followed until the owner confirms the stop (:meth:`service.goals.delivery.Delivery.recancel`).

Without a way to query (an in-process :class:`~service.robots.transport.LocalTransport`) nothing can be
learnt: the goals active at start are aborted at once.

A reply is JSON: ``{"tracker": id, "goals": [status, ...]}``, a list of statuses, or one status; each
status is a :class:`wire.payloads.Status` (``tracker`` may be left out: the key names it).  Replies
that do not decode are counted (:attr:`Reconciler.bad_replies`) and dropped.  When several trackers
report one goal, those that may speak for the robot (its claim holder) win, then the newest ``t``, then
a terminal state.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from process.ratelog import RateLimitedLog
from process.tasks import cancel_and_wait
from service.errors import StorageFull
from service.goals.owners import GoalOwners
from service.goals.states import ACTIVE_STATES
from service.goals.store import GoalStore
from service.hub import Event, Hub
from service.robots.transport import Link
from wire.errors import ProtocolError
from wire.keys import Keys, validate_robot_id
from wire.payloads import Status

log = logging.getLogger("refcart.service.reconcile")

TICK = 0.5  # [s] how often the loop looks at the link and the trackers
_warn = RateLimitedLog(log)  # a full goal log fails the abort at every tick
QUERY_TIMEOUT = 1.0  # [s] one query of every tracker's goals
DEFAULT_WINDOW = 3.0  # [s] after the first link, how long start waits for a tracker to know a goal
#: past the window, the start also waits for a round answered by every live tracker, this many windows
#: at most (a tracker slow to answer on loaded cores is not taken for one that knows nothing)
MAX_WINDOWS = 10
DEFAULT_PERIOD = 5.0  # [s] a round this often while goals are active
MAX_REPLY_BYTES = 1 << 20  # [bytes] a larger reply is dropped
MAX_GOALS_PER_REPLY = 10_000  # [-] statuses read from one reply
#: [s] a SERVICE_RESTART abort is overridden by a tracker's report this long after it (the trackers'
#: tracker.goalboard.HISTORY_TIME: they answer for finished goals that long)
OVERRIDE_TIME = 600.0
#: [-] SERVICE_RESTART aborts of earlier runs read from the log at start
MAX_OPEN_ABORTS = 1000
RESTART = "SERVICE_RESTART"
_ACTIVE = frozenset(s.value for s in ACTIVE_STATES)


def goals_key(keys: Keys) -> str:
    """``P/tracker/*/goals``: every tracker's goal-state queryable."""
    if hasattr(keys, "goals"):
        return keys.goals()
    return f"{keys.prefix}/tracker/*/goals"  # pragma: no cover - a wire.keys older than the queryable


def tracker_of(key: str, keys: Keys) -> str | None:
    """The tracker id of a ``P/tracker/<id>/goals`` key, or None."""
    head = f"{keys.prefix}/tracker/"
    if not key.startswith(head) or not key.endswith("/goals"):
        return None
    tid = key[len(head):-len("/goals")]
    try:
        return validate_robot_id(tid, "tracker")
    except ProtocolError:
        return None


def decode_reply(tracker: str | None, payload: bytes) -> list[Status]:
    """The statuses of one reply (shapes: module docstring); raises ProtocolError if it is not one."""
    if len(payload) > MAX_REPLY_BYTES:
        raise ProtocolError("payload", f"reply over {MAX_REPLY_BYTES} bytes")
    try:
        doc = json.loads(payload)
    except (ValueError, RecursionError) as exc:
        raise ProtocolError("payload", f"not JSON: {exc}") from exc
    if isinstance(doc, dict) and "goals" in doc:
        tracker = doc.get("tracker") if isinstance(doc.get("tracker"), str) else tracker
        items = doc["goals"]
    else:
        items = doc if isinstance(doc, list) else [doc]
    if not isinstance(items, list):
        raise ProtocolError("goals", "must be a list")
    out = []
    for item in items[:MAX_GOALS_PER_REPLY]:
        if not isinstance(item, dict):
            raise ProtocolError("goals", "every entry must be an object")
        if "tracker" not in item and tracker is not None:
            item = {**item, "tracker": tracker}
        st = Status.from_dict(item)
        if st.goal_id is not None and math.isfinite(st.t):
            out.append(st)
    return out


def choose(reports: Iterable[Status],
           may_report: Callable[[str, str], bool]) -> dict[str, Status]:
    """One report per goal: from a tracker that may speak for the robot if any, then newest, terminal."""
    best: dict[str, tuple[tuple[bool, float, bool], Status]] = {}
    for st in reports:
        rank = (bool(may_report(st.robot, st.tracker)), st.t, st.state not in _ACTIVE)
        cur = best.get(st.goal_id)
        if cur is None or rank > cur[0]:
            best[st.goal_id] = (rank, st)
    return {gid: st for gid, (_, st) in best.items()}


@dataclass
class Counters:
    """What reconciliation did since start [-]."""

    rounds: int = 0
    adopted: int = 0  # active goals a tracker reported running (kept active, its owner bound)
    settled: int = 0  # active goals a tracker reported ended (recorded with its outcome and time)
    aborted: int = 0  # goals active at start that no tracker knew (SERVICE_RESTART)
    overridden: int = 0  # SERVICE_RESTART aborts a tracker's later report ended or reopened
    recanceled: int = 0  # goals the log holds ended by the service that a tracker reported running
    bad_replies: int = 0
    examined: int = 0  # reports a round looked up in the log (active there, reported running, or open aborts)
    reasons: dict[str, int] = field(default_factory=dict)  # rounds by trigger


#: Applies a tracker's report as a live status would be: ``(robot, status dict)``.
OnStatus = Callable[[str, dict], None]
#: The goal boards' answer: every report, and the trackers that answered.
Board = tuple[list[Status], set[str]]


class Reconciler:
    """The reconciliation loop of the service (see the module docstring).

    Parameters
    ----------
    store : GoalStore
        The goal log.
    link : Link
        The robots' transport: the link to Zenoh, the trackers alive, the goal-state query.
    owners : GoalOwners
        The ownership rules: a goal ended as a tracker reported it is applied to them.
    hub : Hub
        The live events: a goal ended or reopened here is published there.
    on_status : callable
        Applies a report as a live status (the runtime's event handler: ownership, log, traffic).
    recancel : callable
        ``(robot, goal id)``: cancels again a goal the log holds ended by the service while a tracker
        reports it running (:meth:`service.goals.delivery.Delivery.recancel`).
    window, period : float
        [s] the start window and the period of rounds while goals are active.
    """

    def __init__(self, store: GoalStore, link: Link, owners: GoalOwners, hub: Hub, on_status: OnStatus,
                 recancel: Callable[[str, str], None], window: float = DEFAULT_WINDOW,
                 period: float = DEFAULT_PERIOD) -> None:
        self._store = store
        self._link = link
        self._owners = owners
        self._hub = hub
        self._on_status = on_status
        self._recancel = recancel
        self.window, self.period = window, period
        self.settled = False  # the start reconciliation is over
        self.counters = Counters()
        self._pending: set[str] = set()  # active at start, not reported yet
        self._bound: set[str] = set()  # goals whose report went through on_status once
        self._answered: set[str] = set()  # trackers that answered the last round
        self._restarted: dict[str, float] = {}  # goal id -> [s UNIX] of its SERVICE_RESTART abort (open)
        self._task: asyncio.Task | None = None

    # ----------------------------------------------------------------------------------- life cycle

    async def start(self) -> None:
        """Note the goals active at start and run the loop (call once the transport is open)."""
        self._pending = {g["id"] for g in self._store.active()}
        rows, _ = self._store.list(state="aborted", limit=MAX_OPEN_ABORTS)
        since = time.time() - OVERRIDE_TIME
        self._restarted = {g["id"]: g["finished_at"] for g in rows
                           if g["reason"] == RESTART and (g["finished_at"] or 0.0) >= since}
        if not self._can_query():
            self._abort_pending()
        elif not self._pending:
            self.settled = True
        self._task = asyncio.get_running_loop().create_task(self._loop(), name="reconcile")

    async def stop(self) -> None:
        task, self._task = self._task, None
        await cancel_and_wait(task)

    def _can_query(self) -> bool:
        return getattr(self._link(), "session", None) is not None or hasattr(
            self._link(), "goal_reports")

    # ----------------------------------------------------------------------------------------- loop

    async def _loop(self) -> None:
        t = self._link.require()
        first_link: float | None = None
        was_linked = False
        trackers: set[str] = set()
        last_round = -math.inf
        while True:
            now = time.monotonic()
            linked = bool(t.connected())
            seen = set(t.trackers())
            trigger = None
            if linked and first_link is None:
                first_link = now
            if not self.settled:
                trigger = "start"
            elif linked and not was_linked:
                trigger = "reconnect"
            elif seen - trackers:
                trigger = "tracker"
            elif now - last_round >= self.period and (self._open_aborts() or self._store.active()):
                trigger = "period"
            was_linked, trackers = linked, seen
            if trigger is not None and linked:
                try:
                    await self.round(trigger)
                except Exception:  # noqa: BLE001 - the next round tries again
                    log.exception("reconciliation round failed")
                last_round = now
            if not self.settled and first_link is not None and self.counters.rounds > 0:
                waited = time.monotonic() - first_link
                heard_all = set(t.trackers()) <= self._answered
                if not self._pending or (waited >= self.window and heard_all) or (
                        waited >= MAX_WINDOWS * self.window):
                    self._abort_pending()
            await asyncio.sleep(TICK)

    def _open_aborts(self) -> bool:
        """Whether a SERVICE_RESTART abort is still open to a tracker's word (the expired ones go)."""
        since = time.time() - OVERRIDE_TIME
        self._restarted = {g: t for g, t in self._restarted.items() if t >= since}
        return bool(self._restarted)

    def _abort_pending(self) -> None:
        """Abort the goals still pending and settle; on a full goal log nothing changes (not settled,
        so not ready) and the loop tries again: the service still starts and still sends cancels."""
        ids = [g for g in self._pending if (row := self._store.get(g)) and row["state"] in _ACTIVE]
        try:
            n = self._store.abort_ids(ids, RESTART, "the service restarted and no tracker knows the goal")
        except StorageFull as exc:
            _warn.warning("full", "cannot abort the %d goal(s) no tracker knows: %s", len(ids), exc.detail)
            return
        now = time.time()
        self._restarted.update((g, now) for g in ids)
        self.counters.aborted += n
        if n:
            log.warning("%d goal(s) active at the last stop and unknown to every tracker: aborted "
                        "(SERVICE_RESTART)", n)
        self._pending.clear()
        self.settled = True

    # ---------------------------------------------------------------------------------------- round

    def _alive(self, tracker: str) -> bool:
        alive = getattr(self._link(), "tracker_alive", None)
        return bool(alive(tracker)) if alive is not None else tracker in self._link().trackers()

    def _end_as_reported(self, gid: str, data: dict) -> dict | None:
        """A goal active when the service stopped that a live tracker reports ended, refused by the
        ownership rules (the robot's claim moved to another tracker after the end, and nobody is bound
        to the goal after the restart): recorded as that tracker ended it, rather than aborted."""
        row = self._store.transition(gid, data["state"], data.get("reason"), data.get("detail"),
                                       at=data["t"])
        if row is None:
            return None
        self._owners.applied(gid, data["state"], True)
        self._hub.publish(Event("status", data["robot"], data))
        log.info("goal %s: %s per tracker %s, which no longer speaks for %s (start)", gid, data["state"],
                 data["tracker"], data["robot"])
        return row

    def _override(self, gid: str, st: Status, speaks: bool) -> dict | None:
        """A SERVICE_RESTART abort against a tracker's report ``st`` (module docstring): ended as the
        tracker ended it, or reopened as the robot's claim holder runs it.  Returns the new row or None."""
        if st.state not in _ACTIVE:
            if st.reason == RESTART:
                return None
            row = self._store.override(gid, st.state, st.reason, st.detail, at=st.t)
        elif speaks and self._store.newest_id(st.robot) == gid:
            row = self._store.override(gid, st.state, None, "reopened: a tracker still runs it", at=st.t)
        else:
            return None
        if row is None:
            return None
        self._restarted.pop(gid, None)
        self.counters.overridden += 1
        data = {**st.to_dict(), "recovered": True}
        if st.state in _ACTIVE:
            self._on_status(st.robot, data)  # binds the owner
        else:
            self._owners.applied(gid, st.state, True)
            self._hub.publish(Event("status", st.robot, data))
        log.warning("goal %s of %s: aborted %s at a restart, now %s (%s) per tracker %s", gid, st.robot,
                    RESTART, st.state, st.reason, st.tracker)
        return row

    def _query(self) -> list[Status]:
        """Every tracker's report (blocking: run in a thread); notes the trackers that answered."""
        reports, self._answered = self._ask()
        return reports

    async def board(self) -> Board | None:
        """Every tracker's report and the trackers that answered (one query), None when the transport
        cannot be queried (the goal boards of :mod:`service.goals.delivery`)."""
        if not self._can_query():
            return None
        return await asyncio.to_thread(self._ask)

    def _ask(self) -> Board:
        """Every tracker's report and the trackers that answered (blocking: run in a thread)."""
        t = self._link()
        if hasattr(t, "goal_reports"):  # an in-process transport: every live tracker answers, or none (None)
            reports = t.goal_reports()
            if reports is None:
                return [], set()
            return list(reports), set(t.trackers()) | {st.tracker for st in reports}
        session = getattr(t, "session", None)
        if session is None:
            return [], set()
        import zenoh

        keys = t.keys
        out: list[Status] = []
        answered: set[str] = set()
        for reply in session.get(goals_key(keys), timeout=QUERY_TIMEOUT, target=zenoh.QueryTarget.ALL,
                                 consolidation=zenoh.ConsolidationMode.NONE):
            sample = reply.ok
            if sample is None:
                continue
            tracker = tracker_of(str(sample.key_expr), keys)
            try:
                out += decode_reply(tracker, sample.payload.to_bytes())
            except ProtocolError as exc:
                self.counters.bad_replies += 1
                log.debug("dropped a goals reply on %s: %s", sample.key_expr, exc)
                continue
            if tracker is not None:
                answered.add(tracker)
        return out, answered

    async def round(self, trigger: str) -> dict[str, Status]:
        """Ask every tracker once and apply the reports to the active goals; returns the chosen reports."""
        reports = await asyncio.to_thread(self._query)
        c = self.counters
        c.rounds += 1
        c.reasons[trigger] = c.reasons.get(trigger, 0) + 1
        may_report = getattr(self._link(), "may_report", None) or (lambda robot, tracker: True)
        chosen = choose(reports, may_report)
        active = {g["id"] for g in self._store.active()}
        for gid, st in chosen.items():
            if gid not in active and gid not in self._restarted and st.state not in _ACTIVE:
                continue  # ended on the board and not active in the log: nothing to learn (no log read)
            c.examined += 1
            row = self._store.get(gid)
            if row is None or row["robot"] != st.robot:
                continue
            if row["state"] not in _ACTIVE:
                self._pending.discard(gid)
                if gid in self._restarted and row["reason"] == RESTART:
                    self._override(gid, st, bool(may_report(st.robot, st.tracker)))
                elif st.state in _ACTIVE and not self._owners.ended_by_status(gid):
                    c.recanceled += 1  # ended by the service, yet a tracker runs it: a lost cancel
                    self._recancel(st.robot, gid)
                continue
            if st.state == row["state"] and gid in self._bound:
                continue
            data = {**st.to_dict(), "recovered": True}
            self._on_status(st.robot, data)
            after = self._store.get(gid)
            if after is None:
                continue
            if (gid in self._pending and after["state"] in _ACTIVE and st.state not in _ACTIVE
                    and self._alive(st.tracker)):
                after = self._end_as_reported(gid, data) or after
            if after["state"] not in _ACTIVE and st.state not in _ACTIVE:
                c.settled += 1
                self._pending.discard(gid)
                log.info("goal %s of %s: %s (%s) per tracker %s, recovered (%s)", gid, st.robot,
                         st.state, st.reason, st.tracker, trigger)
            elif after["state"] in _ACTIVE and st.state in _ACTIVE:
                if gid not in self._bound:
                    c.adopted += 1
                    log.info("goal %s of %s adopted: %s on tracker %s (%s)", gid, st.robot, st.state,
                             st.tracker, trigger)
                self._bound.add(gid)
                self._pending.discard(gid)
        active = {g["id"] for g in self._store.active()}
        self._bound &= active
        for gid in list(self._pending):  # ended meanwhile by a live status
            if gid not in active:
                self._pending.discard(gid)
        return chosen
