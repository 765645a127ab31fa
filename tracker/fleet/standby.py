"""Owner and one standby: which robots a fleet tracker keeps *hot* (runs the goal in its core).

With K fleet trackers, robot ``r`` is hot on the first :data:`HOT_DEPTH` trackers of its rendezvous
ranking among the live members (:func:`tracker.fleet.claims.rendezvous_ranking`): the owner, which drives
it, and the standby, which computes the same goal on the same poses so that it can take over within
the claim's settle time and continue the time-indexed reference where it stands.  Every other member
keeps only the robot's newest reference (:class:`tracker.fleet.node.FleetMember` retains every one); when
owner and standby both fail, the robot becomes hot on the next member, which submits the retained
reference to its core and continues it from ``time.time() - t0``.  Each tracker thus evaluates about
``HOT_DEPTH * N / K`` carts (all N for K <= 2).

Pure logic, thread-safe for :meth:`HotSet.is_hot` (called from Zenoh callbacks) against
:meth:`HotSet.set_live` (the control loop).
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from tracker.fleet.claims import rendezvous_ranking
from tracker.fleet.resync import RobotView
from tracker.goals import Event, Goal, is_retimed
from tracker.refbank import RefBank
from tracker.slots import ACTIVE_PHASES, Phase, SlotTable
from wire.errors import ProtocolError
from wire.payloads import Cancel, decode_reference_message
from wire.states import TERMINAL_STATES, GoalState

__all__ = ["ENDED_KEPT", "HOT_DEPTH", "HotSet", "HotStandby"]

log = logging.getLogger("refcart.fleet")

#: order of goal states, to tell whether a standby's state is ahead of the last one on the wire
_STATE_RANK = {GoalState.ACCEPTED: 0, GoalState.EXECUTING: 1, GoalState.PARKING: 2}


def _rank(state: str) -> int:
    return 3 if state in TERMINAL_STATES else _STATE_RANK.get(GoalState(state), 0)


#: owner + one standby
HOT_DEPTH = 2
#: [-] goal ids whose end this tracker published that are remembered (never continued again), newest kept
ENDED_KEPT = 4096


class HotSet:
    """Rank test of one tracker against the live members, cached per member set.

    Parameters
    ----------
    tracker_id : str
        This tracker.
    depth : int
        Ranks kept hot (owner = 1, standby = 2, ...).
    """

    def __init__(self, tracker_id: str, depth: int = HOT_DEPTH):
        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth!r}")
        self.tracker_id = tracker_id
        self.depth = int(depth)
        self._state: tuple[frozenset[str], dict[str, bool]] = (frozenset({tracker_id}), {})

    @property
    def live(self) -> frozenset[str]:
        return self._state[0]

    def set_live(self, live: Iterable[str]) -> bool:
        """The live members (this tracker is always one).  Returns True when the set changed."""
        members = frozenset(live) | {self.tracker_id}
        if members == self._state[0]:
            return False
        self._state = (members, {})  # one assignment: a reader sees the old or the new pair
        return True

    def is_hot(self, robot: str) -> bool:
        """Whether this tracker is among the first ``depth`` of ``robot``'s ranking."""
        live, cache = self._state
        hot = cache.get(robot)
        if hot is None:
            hot = cache[robot] = self.tracker_id in rendezvous_ranking(robot, live, self.depth)
        return hot

    def rank(self, robot: str) -> int:
        """1-based rank of this tracker for ``robot`` among the live members."""
        return rendezvous_ranking(robot, self._state[0]).index(self.tracker_id) + 1


class HotStandby:
    """The hot set of a fleet tracker's core: warm the robots that become hot, cool the others, and
    tell which of a standby's goal events are news when it takes a robot over.

    A robot that becomes hot with no goal running gets its retained reference (unless the wire says
    that goal ended); a robot that is no longer hot (nor claimed) has its goal dropped from the core
    silently: no event, no command (the owner and standby carry it on).

    Parameters
    ----------
    hot : HotSet
        This tracker's rank test.
    slots : tracker.slots.SlotTable
        The core's slot table (a cooled robot's goal is dropped from it).
    bank : tracker.refbank.RefBank
        The core's reference bank (a cooled robot's window is cleared).
    submit : callable
        ``submit(robot, msg)``: queue a reference for the core (:meth:`tracker.core.TrackerCore.submit`).
    """

    def __init__(self, hot: HotSet, slots: SlotTable, bank: RefBank, submit: Callable[[str, Any], None]):
        self.hot = hot
        self.slots = slots
        self.bank = bank
        self._submit = submit
        self.member: Any = None  # tracker.fleet.member.FleetMember: wire status, retained references
        self._hot_now: frozenset[str] = frozenset()
        self._continuing: set[str] = set()  # goal ids submitted by continue_goal, not yet accepted
        self.pending: dict[str, list[Event]] = {}  # robot -> state changes of its goal not published
        #: state changes of owned robots' goals not published because the wire already says them (a goal
        #: taken over): the node records them on its goal board, so that it answers for those goals
        self.quiet: list[Event] = []
        #: goal id -> its end ("failed POSE_STALE") as this tracker published it: never continued again
        self.reported_ends: OrderedDict[str, str] = OrderedDict()

    def update(self, live: frozenset[str], held: frozenset[str]) -> None:
        """Warm the robots that became hot, cool the ones that are no longer hot.

        Parameters
        ----------
        live : frozenset of str
            The live fleet members (trackers).
        held : frozenset of str
            The robots this tracker holds a claim on (hot whatever their rank).
        """
        member = self.member
        self.hot.set_live(live)
        s = self.slots
        now_hot = frozenset(r for r in s.robots if self.hot.is_hot(r)) | held
        before = self._hot_now
        self._hot_now = now_hot
        for r in now_hot - before:
            i = s.index.get(r)
            if i is not None and s.phase[i] in ACTIVE_PHASES:
                continue
            msg = member.retained_goal(r)
            if msg is not None:
                self.continue_goal(r, msg)
        for r in before - now_hot:
            i = s.index.get(r)
            if i is None or s.phase[i] not in ACTIVE_PHASES:
                continue
            self._drop(i)
            self.pending.pop(r, None)

    def _drop(self, i: int) -> None:
        """Drop slot ``i``'s goal from the core silently: no event, no command."""
        s = self.slots
        s.goals[i] = None
        s.phase[i] = Phase.IDLE
        s.held[i] = 0
        s.cmd_v[i] = 0.0
        s.cmd_w[i] = 0.0
        self.bank.clear(i)

    def resync(self, views: Mapping[str, RobotView]) -> None:
        """Adopt the fleet's view after a re-sync (:meth:`tracker.fleet.member.FleetMember.take_resync`):
        a goal of this core that ended elsewhere, or that the fleet's current goal superseded, is dropped
        silently (never driven again, no status: the wire has its end), with the state changes of other
        goals still pending; the robot's current goal, when this core does not run it (at its revision),
        is continued where it stands (:meth:`continue_goal`), as on a hand-over."""
        s = self.slots
        for r, view in views.items():
            cur = view.current
            i = s.index.get(r)
            goal = s.goals[i] if i is not None and s.phase[i] in ACTIVE_PHASES else None
            if goal is not None and (goal.goal_id in view.ended
                                     or (cur is not None and cur.goal_id != goal.goal_id)):
                why = (f"ended elsewhere ({view.ended[goal.goal_id]})" if goal.goal_id in view.ended
                       else f"superseded by goal {cur.goal_id}")
                log.info("%s goal %s: %s, dropped (not driven again)", r, goal.goal_id, why)
                self._drop(i)
                goal = None
            keep = [ev for ev in self.pending.get(r, []) if cur is not None and ev.goal_id == cur.goal_id]
            if keep:
                self.pending[r] = keep
            else:
                self.pending.pop(r, None)
            if cur is not None and self.wants(r) and (goal is None or goal.rev < cur.rev):
                log.info("%s: continuing goal %s (rev %d), the fleet's current one", r, cur.goal_id, cur.rev)
                self.continue_goal(r, cur)

    def continue_goal(self, robot: str, msg: Any) -> None:
        """Submit the reference of a goal already running in the fleet (retained, caught up, resumed):
        its start time t0 may be long past, it is continued where it stands, not refused as stale.

        A goal whose end this tracker published (:meth:`reported`) is not: the wire and the goal log say it
        ended, and driving it again would make the tracker and the log disagree (a new goal is the
        service's to send)."""
        end = self.reported_ends.get(msg.goal_id)
        if end is not None:
            log.info("%s goal %s: not continued, this tracker reported its end (%s)", robot, msg.goal_id, end)
            return
        self._continuing.add(msg.goal_id)
        self._submit(robot, msg)

    def reported(self, events: Iterable[Event]) -> None:
        """``events`` were published by this tracker: remember the goals they end (:data:`ENDED_KEPT`)."""
        for ev in events:
            if ev.goal_id is not None and ev.state in TERMINAL_STATES:
                end = f"{ev.state.value} {ev.reason}" if ev.reason else ev.state.value
                self.reported_ends[ev.goal_id] = end
                self.reported_ends.move_to_end(ev.goal_id)
                while len(self.reported_ends) > ENDED_KEPT:
                    self.reported_ends.popitem(last=False)

    def refuses(self, goal: Goal) -> str | None:
        """Why the core must not take ``goal``, a continuation submitted before this tracker published its
        end (:meth:`continue_goal` refuses later ones), or None."""
        end = self.reported_ends.get(goal.goal_id)
        if end is None or goal.goal_id not in self._continuing:
            return None
        self._continuing.discard(goal.goal_id)
        return f"this tracker reported its end ({end})"

    def continues(self, goal: Goal) -> bool:
        """Whether ``goal`` was submitted by :meth:`continue_goal` (asked once, when the core takes it)."""
        if goal.goal_id in self._continuing:
            self._continuing.discard(goal.goal_id)
            return True
        return False

    def wants(self, robot: str) -> bool:
        """Whether a reference for ``robot`` goes to the core now (hot by rank, or claimed)."""
        return robot in self._hot_now or self.hot.is_hot(robot)

    def news(self, ev: Event, resumed: bool = False) -> bool:
        """Whether ``ev`` is ahead of the last status on the wire for its robot (no repeats, no
        regressions).  On a takeover of a goal the wire says is running, the standby's own end of it
        (it may have missed poses) is not news: the goal was resumed instead."""
        wire = self.member.wire_status.get(ev.robot) if self.member is not None else None
        if wire is None or wire[0] != ev.goal_id:
            return not (resumed and wire is not None and wire[1] not in TERMINAL_STATES
                        and ev.state in TERMINAL_STATES)
        if resumed and wire[1] not in TERMINAL_STATES and ev.state in TERMINAL_STATES:
            return False
        if ev.state.value == wire[1] and is_retimed(ev.detail):  # a newer revision, re-timed in place
            return True
        return _rank(ev.state.value) > _rank(wire[1])

    def keep_quiet(self, ev: Event) -> None:
        """Keep ``ev`` for the goal board (:attr:`quiet`) if the wire says exactly that state of that goal:
        a goal this tracker now drives, taken over with no change to publish; regressions and ends are not
        kept."""
        wire = self.member.wire_status.get(ev.robot) if self.member is not None else None
        if (wire is not None and wire[0] == ev.goal_id and wire[1] == ev.state.value
                and ev.state.value not in TERMINAL_STATES):
            self.quiet.append(ev)

    def resume_takeover(self, robot: str) -> bool:
        """On takeover from a tracker that was driving the robot until just now: if the wire says a
        goal is running and this core does not run it (it ended here on standby, e.g. after missing
        poses while paused, or was never received), re-submit its reference.  Returns True if so.

        A robot re-claimed after this tracker's own link was cut is not resumed: the goal ends as
        this core saw it (e.g. ``POSE_STALE``), as it would with a single tracker."""
        m = self.member
        wire = m.wire_status.get(robot)
        if wire is None or wire[0] is None or wire[1] in TERMINAL_STATES or not m.recently_driven(robot):
            return False
        s = self.slots
        i = s.index.get(robot)
        goal = s.goals[i] if i is not None else None
        ref = m.reference(robot)
        if ref is None:
            return False
        try:
            msg = decode_reference_message(ref[1])
        except (ProtocolError, ValueError):
            return False
        if getattr(msg, "goal_id", None) != wire[0] or isinstance(msg, Cancel):
            return False
        if (goal is not None and goal.goal_id == wire[0] and s.phase[i] in ACTIVE_PHASES
                and goal.rev >= msg.rev):  # it runs that goal at its newest revision
            return False
        log.info("%s: resuming goal %s (it had ended on standby)", robot, wire[0])
        self.continue_goal(robot, msg)
        return True
