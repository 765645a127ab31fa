"""Recoverable goal status: what a tracker knows of the goals it holds and has recently finished.

A status message (``P/<robot>/status``) can be lost: a router restart, a subscriber that was not
there yet, a dropped sample.  :class:`GoalBoard` makes the tracker's side of the goal log
recoverable in two ways (docs/protocol.md, "Recovering goal status"):

- **query**: the queryable ``P/tracker/<id>/goals`` (:meth:`wire.keys.Keys.goals`) answers with one
  JSON document ``{"t", "tracker", "goals": [status, ...]}`` holding the latest status message of
  every goal the tracker holds and of those it finished within :data:`HISTORY_TIME` (at most
  :data:`HISTORY_LEN`), each exactly the ``status`` payload it published.  Parameters ``robot=<id>``
  and ``goal_id=<id>`` narrow the answer.
- **repeat**: the latest status of an active goal is published again every :data:`REPEAT_PERIOD`,
  and that of a finished goal for :data:`REPEAT_LINGER` after its end, byte for byte the same
  message (a receiver that has it already changes nothing).

The node records every status it publishes (:meth:`record`, control loop) and hands the repeats
that are due (:meth:`due`) to the same worker that publishes statuses, in order: a repeat is never
published after a newer status of the same goal.

A fleet hand-over keeps both sides answering (:mod:`tracker.fleet.node`): the tracker that takes a goal
over records its state even when the wire already says it (:meth:`record` of a status it does not
publish at once: its repeats publish it), and every tracker takes the statuses other trackers publish
about the robots it has recorded (:meth:`observe`): a goal it handed over is answered with the newest
status known of it (the original message, its sender named), never repeated by this tracker.  Of a
robot's goals only the one that came to the board last may be answered as active: an older one still
active on the board was ended by a status this tracker did not see (a preemption elsewhere).

**Work proportional to the changes.**  A board that has finished thousands of goals does not look at
them at every step: the repeats wait in a heap keyed by when they fall due (:meth:`due` pops only
those; an entry replaced meanwhile leaves a stale heap item, skipped when popped), the finished goals
are kept in the order they ended (:meth:`_prune` drops from the front only), and each robot's goals
are indexed (:meth:`observe` and a query narrowed to a robot look at that robot's goals only).
:attr:`GoalBoard.examined` counts the entries each step looked at.
"""

from __future__ import annotations

import heapq
import json
import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

from wire.keys import Keys
from wire.payloads import Status
from wire.states import TERMINAL_STATES

__all__ = ["GoalBoard", "HISTORY_LEN", "HISTORY_TIME", "REPEAT_LINGER", "REPEAT_PERIOD"]

log = logging.getLogger("refcart.tracker")

REPEAT_PERIOD = 2.0  # [s] between two repeats of a goal's latest status
REPEAT_LINGER = 30.0  # [s] a finished goal's final status is repeated that long after its end
HISTORY_TIME = 600.0  # [s] finished goals are answered that long after their end
HISTORY_LEN = 1024  # [-] finished goals answered at most
DUE_SCAN_PERIOD = 0.25  # [s] the repeats falling due are looked at at most this often

_Key = tuple[str, str | None]  # (robot, goal id)


class _Entry:
    __slots__ = ("status", "payload", "terminal", "ended", "sent", "foreign", "first", "changed")

    def __init__(self, status: Status, payload: bytes, now: float, foreign: bool = False, first: int = 0):
        self.status = status
        self.payload = payload
        self.terminal = status.state in TERMINAL_STATES
        self.ended = now if self.terminal else None  # [s monotonic]
        self.sent = now  # [s monotonic] last publication (original or repeat)
        self.foreign = foreign  # another tracker's status (observed): answered, never repeated
        self.first = first  # [-] order in which the goal first came to the board
        self.changed = 0  # [-] order of its last change (the board's answer lists goals in that order)


class GoalBoard:
    """Latest status of every goal of one tracker, answered on a queryable and repeated.

    Parameters
    ----------
    session : zenoh.Session or None
        None: no queryable (pure bookkeeping, for tests).
    keys : Keys
    tracker_id : str
    may_report : callable, optional
        ``(robot) -> bool``: whether this tracker still speaks for an *active* goal of ``robot``
        (a fleet tracker that handed the robot over does not).  Default: always.
    repeat_period, linger : float
        [s] see :data:`REPEAT_PERIOD`, :data:`REPEAT_LINGER`.
    """

    def __init__(self, session: Any, keys: Keys, tracker_id: str,
                 may_report: Callable[[str], bool] | None = None, repeat_period: float = REPEAT_PERIOD,
                 linger: float = REPEAT_LINGER):
        self.keys = keys
        self.tracker_id = tracker_id
        self.may_report = may_report or (lambda _robot: True)
        self.repeat_period = float(repeat_period)
        self.linger = float(linger)
        self._lock = threading.Lock()
        self._goals: OrderedDict[_Key, _Entry] = OrderedDict()  # in the order of their last change
        self._by_robot: dict[str, dict[str | None, _Entry]] = {}  # robot -> goal id -> its entry
        self._ended: OrderedDict[_Key, None] = OrderedDict()  # finished goals, in the order they ended
        self._heap: list[tuple[float, int, _Key, _Entry]] = []  # (due [s monotonic], seq, key, entry)
        self._pushes = 0  # [-] heap items pushed (orders items due at the same time)
        self.repeats = 0  # [-] repeats handed out
        self.examined = 0  # [-] entries looked at by due() and the pruning (the work of the steps)
        self._last_due = -float("inf")  # [s monotonic] last look at the repeats due
        self._seq = 0  # [-] goals that came to the board
        self._changes = 0  # [-] entries put on the board
        self._version = 0  # [-] +1 whenever an entry is put or forgotten (the answer is cached per version)
        self._answer: tuple[int, str] | None = None  # (version, JSON of the whole board's goals)
        self._queryable = None
        if session is not None:
            self._queryable = session.declare_queryable(keys.goals(tracker_id), self._on_query)

    def __len__(self) -> int:
        return len(self._goals)

    # ----------------------------------------------------------------------- control loop side
    def record(self, status: Status, payload: bytes, now: float | None = None) -> None:
        """A status message about to be published (``payload`` its bytes)."""
        now = time.monotonic() if now is None else now
        key = (status.robot, status.goal_id)
        with self._lock:
            self._put(key, _Entry(status, payload, now))
            self._prune(now)

    def record_state(self, robot: str, goal_id: str | None, state: str, reason: str | None = None,
                     detail: str | None = None, t: float | None = None) -> Status:
        """Record this tracker's status of a goal without publishing it now (a goal taken over whose state
        the wire already says): answered at once, published by the repeats.  ``t`` [s UNIX], default now."""
        st = Status(t=time.time() if t is None else t, robot=robot, tracker=self.tracker_id, goal_id=goal_id,
                    state=state, reason=reason, detail=detail)
        self.record(st, st.encode())
        return st

    def observe(self, status: Status, payload: bytes, now: float | None = None) -> bool:
        """A status another tracker published (``payload`` its bytes): kept for a robot this board has
        recorded, when newer (by its ``t``) than what the board holds of that goal.  Returns whether
        it was kept."""
        if status.tracker == self.tracker_id:
            return False  # our own, recorded when published
        now = time.monotonic() if now is None else now
        key = (status.robot, status.goal_id)
        with self._lock:
            if status.robot not in self._by_robot:
                return False
            cur = self._goals.get(key)
            if cur is not None and cur.status.t >= status.t:
                return False
            self._put(key, _Entry(status, payload, now, foreign=True))
            self._prune(now)
        return True

    def due(self, now: float | None = None) -> list[tuple[str, bytes]]:
        """``(robot, payload)`` of the repeats due at ``now`` [s monotonic] (marked as sent).

        Pops only the heap items due by ``now``: an active goal comes back every ``repeat_period``, a
        finished one until ``linger`` after its end; an active goal this tracker no longer speaks for is
        looked at again :data:`DUE_SCAN_PERIOD` later.
        """
        now = time.monotonic() if now is None else now
        if now - self._last_due < DUE_SCAN_PERIOD:
            return []
        self._last_due = now
        out = []
        with self._lock:
            heap = self._heap
            while heap and heap[0][0] <= now:
                _, _, key, e = heapq.heappop(heap)
                self.examined += 1
                if self._goals.get(key) is not e:
                    continue  # replaced or forgotten since it was scheduled
                if e.terminal:
                    if now - e.ended > self.linger:
                        continue  # no more repeats (still answered)
                elif not self.may_report(key[0]):
                    self._schedule(key, e, now + DUE_SCAN_PERIOD)
                    continue
                e.sent = now
                out.append((key[0], e.payload))
                self._schedule(key, e, now + self.repeat_period)
        self.repeats += len(out)
        return out

    def _schedule(self, key: _Key, e: _Entry, at: float) -> None:
        self._pushes += 1
        heapq.heappush(self._heap, (at, self._pushes, key, e))

    def _put(self, key: _Key, e: _Entry) -> None:
        """Replace the entry of ``key`` (lock held), keeping when its goal first came."""
        cur = self._goals.pop(key, None)
        if cur is not None:
            e.first = cur.first
        else:
            self._seq += 1
            e.first = self._seq
        self._changes += 1
        self._version += 1
        e.changed = self._changes
        self._goals[key] = e
        self._by_robot.setdefault(key[0], {})[key[1]] = e
        self._ended.pop(key, None)
        if e.terminal:
            self._ended[key] = None
        if not e.foreign:
            self._schedule(key, e, e.sent + self.repeat_period)
        if len(self._heap) > 4 * len(self._goals) + 64:  # stale items of replaced entries: rebuilt
            self._heap = [item for item in self._heap if self._goals.get(item[2]) is item[3]]
            heapq.heapify(self._heap)

    def _forget(self, key: _Key) -> None:
        self._version += 1
        del self._goals[key]
        goals = self._by_robot[key[0]]
        del goals[key[1]]
        if not goals:
            del self._by_robot[key[0]]

    def _prune(self, now: float) -> None:
        """Forget the finished goals past HISTORY_LEN or HISTORY_TIME, the oldest first (lock held)."""
        ended = self._ended
        while ended:
            key = next(iter(ended))
            self.examined += 1
            if len(ended) <= HISTORY_LEN and now - self._goals[key].ended <= HISTORY_TIME:
                return
            del ended[key]
            self._forget(key)

    # ------------------------------------------------------------------------- query side
    def snapshot(self, robot: str | None = None, goal_id: str | None = None,
                 now: float | None = None) -> list[dict]:
        """The latest status (a ``status`` payload as a dict) of each goal held or recently finished
        (at ``now`` [s monotonic]), narrowed to ``robot`` and ``goal_id`` when given."""
        now = time.monotonic() if now is None else now
        with self._lock:
            self._prune(now)
            if robot is not None:
                items = sorted((((robot, g), e) for g, e in self._by_robot.get(robot, {}).items()),
                               key=lambda kv: kv[1].changed)
            else:
                items = list(self._goals.items())
            newest: dict[str, tuple[int, str | None]] = {}  # robot -> (first, goal) of its newest goal
            for r in {r for (r, _), _e in items}:
                for g, e in self._by_robot[r].items():
                    if e.first > newest.get(r, (-1, None))[0]:
                        newest[r] = (e.first, g)
        out = []
        for (r, g), e in items:
            if (robot is not None and r != robot) or (goal_id is not None and g != goal_id):
                continue
            if not e.terminal and newest[r][1] != g:
                continue  # superseded: ended by a status this tracker did not see
            out.append(e.status.to_dict())
        return out

    def answer(self, robot: str | None = None, goal_id: str | None = None) -> str:
        """The JSON list of :meth:`snapshot` (the ``goals`` of a query's answer).  The whole board's is
        encoded once per change of the board: queries of an unchanged board cost a lookup."""
        if robot is not None or goal_id is not None:
            return json.dumps(self.snapshot(robot, goal_id))
        with self._lock:
            self._prune(time.monotonic())
            cached = self._answer
            version = self._version
        if cached is not None and cached[0] == version:
            return cached[1]
        text = json.dumps(self.snapshot())
        with self._lock:
            if self._version == version:
                self._answer = (version, text)
        return text

    def _on_query(self, query: Any) -> None:
        try:
            params = query.parameters
            robot, goal_id = params.get("robot"), params.get("goal_id")
        except Exception:  # noqa: BLE001 - no parameters
            robot = goal_id = None
        try:
            head = json.dumps({"t": time.time(), "tracker": self.tracker_id})[:-1]
            query.reply(self.keys.goals(self.tracker_id),
                        f'{head}, "goals": {self.answer(robot or None, goal_id or None)}}}'.encode())
        except Exception as exc:  # noqa: BLE001 - a closing session must not kill the callback thread
            log.warning("goals query: %s", exc)

    def close(self) -> None:
        if self._queryable is not None:
            try:
                self._queryable.undeclare()
            except Exception:  # noqa: BLE001 - session may be closed
                pass
