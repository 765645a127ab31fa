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
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

from wire.protocol import TERMINAL_STATES, Keys, Status

__all__ = ["GoalBoard", "HISTORY_LEN", "HISTORY_TIME", "REPEAT_LINGER", "REPEAT_PERIOD"]

log = logging.getLogger("refcart.tracker")

REPEAT_PERIOD = 2.0  # [s] between two repeats of a goal's latest status
REPEAT_LINGER = 30.0  # [s] a finished goal's final status is repeated that long after its end
HISTORY_TIME = 600.0  # [s] finished goals are answered that long after their end
HISTORY_LEN = 1024  # [-] finished goals answered at most
DUE_SCAN_PERIOD = 0.25  # [s] the goals are scanned for due repeats at most this often


class _Entry:
    __slots__ = ("status", "payload", "terminal", "ended", "sent")

    def __init__(self, status: Status, payload: bytes, now: float):
        self.status = status
        self.payload = payload
        self.terminal = status.state in TERMINAL_STATES
        self.ended = now if self.terminal else None  # [s monotonic]
        self.sent = now  # [s monotonic] last publication (original or repeat)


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
        self._goals: OrderedDict[tuple[str, str | None], _Entry] = OrderedDict()  # oldest first
        self.repeats = 0  # [-] repeats handed out
        self._last_due = -float("inf")  # [s monotonic] last scan for repeats
        self._queryable = None
        if session is not None:
            self._queryable = session.declare_queryable(keys.goals(tracker_id), self._on_query)

    # ----------------------------------------------------------------------- control loop side
    def record(self, status: Status, payload: bytes, now: float | None = None) -> None:
        """A status message about to be published (``payload`` its bytes)."""
        now = time.monotonic() if now is None else now
        key = (status.robot, status.goal_id)
        with self._lock:
            self._goals.pop(key, None)
            self._goals[key] = _Entry(status, payload, now)
            self._prune(now)

    def due(self, now: float | None = None) -> list[tuple[str, bytes]]:
        """``(robot, payload)`` of the repeats due at ``now`` [s monotonic] (marked as sent)."""
        now = time.monotonic() if now is None else now
        if now - self._last_due < DUE_SCAN_PERIOD:
            return []
        self._last_due = now
        out = []
        with self._lock:
            for (robot, _), e in self._goals.items():
                if now - e.sent < self.repeat_period:
                    continue
                if e.terminal:
                    if now - e.ended > self.linger:
                        continue
                elif not self.may_report(robot):
                    continue
                e.sent = now
                out.append((robot, e.payload))
        self.repeats += len(out)
        return out

    def _prune(self, now: float) -> None:
        done = [k for k, e in self._goals.items() if e.terminal]
        extra = len(done) - HISTORY_LEN
        for k in done:
            e = self._goals[k]
            if extra > 0 or now - e.ended > HISTORY_TIME:
                del self._goals[k]
                extra -= 1

    # ------------------------------------------------------------------------- query side
    def snapshot(self, robot: str | None = None, goal_id: str | None = None,
                 now: float | None = None) -> list[dict]:
        """The latest status (a ``status`` payload as a dict) of each goal held or recently finished
        (at ``now`` [s monotonic]), narrowed to ``robot`` and ``goal_id`` when given."""
        now = time.monotonic() if now is None else now
        with self._lock:
            self._prune(now)
            items = list(self._goals.items())
        out = []
        for (r, g), e in items:
            if (robot is not None and r != robot) or (goal_id is not None and g != goal_id):
                continue
            if not e.terminal and not self.may_report(r):
                continue  # handed over: the robot's new owner answers for it
            out.append(e.status.to_dict())
        return out

    def _on_query(self, query: Any) -> None:
        try:
            params = query.parameters
            robot, goal_id = params.get("robot"), params.get("goal_id")
        except Exception:  # noqa: BLE001 - no parameters
            robot = goal_id = None
        try:
            doc = {"t": time.time(), "tracker": self.tracker_id,
                   "goals": self.snapshot(robot or None, goal_id or None)}
            query.reply(self.keys.goals(self.tracker_id), json.dumps(doc).encode())
        except Exception as exc:  # noqa: BLE001 - a closing session must not kill the callback thread
            log.warning("goals query: %s", exc)

    def close(self) -> None:
        if self._queryable is not None:
            try:
                self._queryable.undeclare()
            except Exception:  # noqa: BLE001 - session may be closed
                pass
