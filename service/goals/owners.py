"""Only the owner speaks for a goal: which tracker's status and telemetry the goal log believes.

Zenoh carries no sender identity the service could check (that is the router's access control), so
the service checks what the wire does tell:

1. a status must be for a goal **the service published** (in the goal log, for the robot of the key
   and of the message), else it is refused ``unknown_goal``;
2. the first status of a goal must come from a tracker that may speak for the robot
   (:meth:`~service.robots.transport.Transport.may_report`: its token ``P/alive/tracker/<id>`` is declared,
   and it holds the robot's fleet claim ``P/claim/<robot>/<tracker>`` or no live tracker does); that
   tracker becomes the goal's **owner**;
3. later statuses come from the owner (still alive or claiming), or from a tracker that took the
   robot's claim over from an owner that was bound through its claim and no longer holds it (fleet
   failover); anything else is refused ``not_owner``;
4. a terminal status never hides a goal its owner still reports as running: when the owner's
   telemetry shows the goal active more than :data:`CONTRADICTION_GRACE` s after a terminal status was
   applied, that status was forged and the goal is reopened in the state the owner reports.

Refusals are counted by reason (:attr:`GoalOwners.rejected`) and logged, rate-limited.  Every table is
bounded (:data:`MAX_GOALS`, one entry per announced robot).
"""

from __future__ import annotations

import enum
import logging
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from process.ratelog import RateLimitedLog
from service.goals.states import ACTIVE_STATES
from service.goals.store import GoalStore
from service.robots.transport import Transport

log = logging.getLogger("refcart.service.owners")

#: A terminal status contradicted by the owner's telemetry this long after it was applied was forged [s].
CONTRADICTION_GRACE = 1.0
#: The owner's newest telemetry of a robot tells what the robot runs while it is younger than this [s].
WIRE_FRESH = 2.0
#: Goals whose owner (and terminal status time) is remembered, the least recent forgotten first [-].
MAX_GOALS = 4096
_ACTIVE = frozenset(s.value for s in ACTIVE_STATES)


class Verdict(enum.StrEnum):
    """What :meth:`GoalOwners.check_status` decided."""

    ACCEPTED = "accepted"
    UNKNOWN_GOAL = "unknown_goal"  # not a goal the service published for this robot
    NOT_OWNER = "not_owner"  # from a tracker that does not speak for the robot / goal


@dataclass(frozen=True)
class Owner:
    tracker: str
    via_claim: bool  # bound while holding the robot's fleet claim (a claim takeover may move it)


@dataclass(frozen=True)
class Wire:
    """What the owner's newest telemetry of a robot says."""

    goal_id: str | None
    state: str
    rx: float  # [s] monotonic arrival time


class GoalOwners:
    """The ownership rules of the module docstring, for one runtime.

    Parameters
    ----------
    transport : callable
        Returns the runtime's transport (None before it is open).
    store : GoalStore
        The goal log (read for rule 1, written to reopen a goal, rule 4).
    clock : callable
        Monotonic clock [s].
    """

    def __init__(self, transport: Callable[[], Transport | None], store: GoalStore,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._transport = transport
        self.store = store
        self.clock = clock
        self._owners: OrderedDict[str, Owner] = OrderedDict()  # goal id -> owner
        self._ended: OrderedDict[str, float] = OrderedDict()  # goal id -> when a terminal status applied
        self._wire: dict[str, Wire] = {}  # robot -> the owner's newest telemetry
        self.rejected: dict[str, int] = {v.value: 0 for v in Verdict if v is not Verdict.ACCEPTED}
        self.telemetry_rejected = 0  # [-] telemetry from trackers that do not speak for the robot
        self.reopened = 0  # [-] goals reopened: their terminal status was contradicted by the owner
        self._warn = RateLimitedLog(log)

    @staticmethod
    def _remember(table: OrderedDict, key: str, value: Any) -> None:
        table.pop(key, None)
        table[key] = value
        while len(table) > MAX_GOALS:
            table.popitem(last=False)

    def owner(self, goal_id: str) -> str | None:
        o = self._owners.get(goal_id)
        return None if o is None else o.tracker

    def _speaks(self, robot: str, tracker: str, goal_id: str) -> Owner | None:
        """The goal's owner after a message from ``tracker`` (rules 2 and 3), None if it may not speak."""
        t = self._transport()
        if t is None:
            return None
        cur = self._owners.get(goal_id)
        if cur is None:
            return Owner(tracker, t.holds_claim(robot, tracker)) if t.may_report(robot, tracker) else None
        if tracker == cur.tracker:
            return cur if t.tracker_alive(tracker) or t.holds_claim(robot, tracker) else None
        if cur.via_claim and t.holds_claim(robot, tracker) and not t.holds_claim(robot, cur.tracker):
            return Owner(tracker, True)  # fleet failover: the claim moved
        return None

    def _reject(self, verdict: Verdict, robot: str, data: dict[str, Any]) -> Verdict:
        self.rejected[verdict.value] += 1
        self._warn.warning(verdict.value, "ignored status %s of goal %s on %s from tracker %r: %s",
                           data.get("state"), data.get("goal_id"), robot, data.get("tracker"), verdict.value)
        return verdict

    def check_status(self, robot: str, data: dict[str, Any]) -> Verdict:
        """Whether the goal log takes this status (a decoded ``wire.payloads.Status`` dict) of ``robot``.

        Accepting binds the goal to its owner; the caller then applies the status and calls
        :meth:`applied`.
        """
        gid, tracker = data.get("goal_id"), str(data.get("tracker"))
        if not gid:
            return self._reject(Verdict.UNKNOWN_GOAL, robot, data)
        owner = self._speaks(robot, tracker, gid)  # in memory: a flood from strangers never reaches SQLite
        if owner is None:
            return self._reject(Verdict.NOT_OWNER, robot, data)
        row = self.store.get(gid)
        if row is None or row["robot"] != robot:
            return self._reject(Verdict.UNKNOWN_GOAL, robot, data)
        if self._owners.get(gid) != owner:
            if gid in self._owners:
                log.info("goal %s of %s: tracker %s took over from %s", gid, robot, tracker, self.owner(gid))
            self._remember(self._owners, gid, owner)
        return Verdict.ACCEPTED

    def applied(self, goal_id: str, state: str, changed: bool) -> None:
        """Note that an accepted status was applied (``changed``: it moved the goal in the log)."""
        if changed and state not in _ACTIVE:
            self._remember(self._ended, goal_id, self.clock())

    def ended_by_status(self, goal_id: str) -> bool:
        """Whether ``goal_id``'s terminal state in the log came from a status (its owner's word, or one
        that rule 4 may find forged and reopen), not from the service itself (a cancel, a preemption)."""
        return goal_id in self._ended

    def note_telemetry(self, robot: str, data: dict[str, Any]) -> tuple[bool, str | None]:
        """Take the telemetry (a decoded ``wire.payloads.Telemetry`` dict) of ``robot``.

        Returns ``(trusted, reopen)``: whether it comes from a tracker that speaks for the robot (or
        for its goal), and the goal to reopen (rule 4) in state ``data["state"]``, if any.
        """
        t = self._transport()
        tracker, gid, state = str(data.get("tracker")), data.get("goal_id"), data.get("state")
        cur = self._owners.get(gid) if gid else None
        if cur is not None:
            trusted = tracker == cur.tracker
        else:
            trusted = t is not None and t.may_report(robot, tracker)
        if not trusted:
            self.telemetry_rejected += 1
            self._warn.warning("telemetry", "ignored telemetry of %s from tracker %r: not its owner",
                               robot, tracker)
            return False, None
        now = self.clock()
        self._wire[robot] = Wire(gid, str(state), now)
        ended = self._ended.get(gid) if gid else None
        if cur is None or state not in _ACTIVE or ended is None or now - ended <= CONTRADICTION_GRACE:
            return True, None
        del self._ended[gid]
        return True, gid

    def reopen(self, goal_id: str, robot: str, state: str) -> bool:
        """Rule 4: put ``goal_id`` back in ``state`` if it is still ``robot``'s newest goal."""
        if self.store.newest_id(robot) != goal_id:
            return False
        if self.store.override(goal_id, state, None, "reopened: the owner still reports it running") is None:
            return False
        self.reopened += 1
        self._warn.warning("reopened", "goal %s of %s reopened (%s): its terminal status was not its owner's",
                           goal_id, robot, state)
        return True

    def live_goal(self, robot: str) -> str | None:
        """The goal ``robot``'s owner reports running now (fresh telemetry), or None."""
        w = self._wire.get(robot)
        if w is None or w.state not in _ACTIVE or self.clock() - w.rx > WIRE_FRESH:
            return None
        return w.goal_id

    def forget_robots(self, keep: set[str]) -> None:
        """Drop the wire state of robots not in ``keep`` (the transport forgot them)."""
        for r in [r for r in self._wire if r not in keep]:
            del self._wire[r]
