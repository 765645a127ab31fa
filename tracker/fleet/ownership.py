"""The ownership policy of a tracker sharing one fleet with others.

:class:`FleetOwnership` is the :class:`tracker.ownership.Ownership` policy of a fleet tracker: its core
runs the goals of the robots it owns or stands by for (the top two of each robot's rendezvous ranking,
:class:`tracker.fleet.standby.HotStandby`; the same references and poses reach both, so their goal states
follow the same course), and it publishes commands (each with its claim's epoch), status and telemetry
only for the robots it owns (:class:`tracker.fleet.member.FleetMember`).  When it takes a robot over it
continues the same time-indexed reference from where it stands, and publishes the goal's state if the
previous owner had not.

Its node is :class:`tracker.fleet.node.FleetTrackerNode` (``refcart tracker --fleet``, ``docs/deploy.md``).
"""

from __future__ import annotations

import logging

import numpy as np

from tracker.core import TrackerCore
from tracker.fleet.member import FleetMember
from tracker.fleet.standby import HotSet, HotStandby
from tracker.goals import Event, Goal
from tracker.ownership import Ownership, Stop

__all__ = ["CLAIM_POSE_AGE", "FleetOwnership", "UNREACHABLE_POSE_AGE"]

log = logging.getLogger("refcart.fleet")

#: a robot is claimed only when its newest pose is younger than this fraction of the pose timeout
CLAIM_POSE_AGE = 0.5
#: a claim is dropped when the newest pose is older than this many pose timeouts: the tracker may be
#: cut off from the robot while another one takes it over (it claims afresh, a new epoch, when poses return)
UNREACHABLE_POSE_AGE = 2.0


class FleetOwnership(Ownership):
    """A fleet tracker's policy: run the hot robots, speak for the owned ones.

    Until :attr:`member` is set (the node sets it once caught up) the core runs every goal it is
    given and publishes everything it computes, and the node reports nothing.

    Parameters
    ----------
    tracker_id : str
        This tracker.
    """

    def __init__(self, tracker_id: str):
        self.tracker_id = tracker_id
        self.member: FleetMember | None = None
        self.standby: HotStandby | None = None  # made at attach (it works on the core's slots)
        self.final_epochs: dict[str, int | None] = {}  # robot -> epoch of the claim given up at shutdown
        self._core: TrackerCore | None = None
        self._gained: list[str] = []  # robots taken over at this tick
        self._resumed: set[str] = set()  # of those, the ones whose goal was resumed

    def attach(self, core: TrackerCore) -> None:
        self._core = core
        self.standby = HotStandby(HotSet(self.tracker_id), core.slots, core.bank, core.submit)

    def join(self, member: FleetMember) -> None:
        """From now on, claims, ownership and the wire's view come from ``member``."""
        self.member = member
        self.standby.member = member

    def _owned_mask(self) -> np.ndarray:
        m = self.member
        return np.array([m is not None and m.owns(r) for r in self._core.robots], dtype=bool)

    # ------------------------------------------------------------------------------- the core
    def before_tick(self, now: float) -> None:
        """Claim the robots with fresh poses, drop the unreachable ones, warm and cool the hot set, and
        resume the goals of robots taken over from a tracker that was driving them."""
        m = self.member
        if m is None:
            return
        core = self._core
        age = core.pose_ages(now)
        robots = list(core.robots)
        eligible = [r for r, ok in zip(robots, (age <= CLAIM_POSE_AGE * core.p.pose_timeout).tolist(),
                                       strict=True) if ok]
        lost = [robots[i] for i in np.flatnonzero(age > UNREACHABLE_POSE_AGE * core.p.pose_timeout).tolist()]
        gained = m.update(robots, eligible=eligible, unreachable=lost)
        views = m.take_resync()
        if views:  # re-synced after a stall or a lost link: the fleet's goals, before any claim settles
            self.standby.resync(views)
        self.standby.update(m.arbiter.live_trackers, m.arbiter.held)
        self._gained = gained
        self._resumed = {r for r in gained if self.standby.resume_takeover(r)}

    def after_tick(self, send: np.ndarray, events: list[Event]) -> tuple[np.ndarray, list[Event]]:
        """Commands of the owned robots; the events that are news on the wire (a robot just taken over:
        its standby events the wire has not seen); the other robots' events kept as pending."""
        if self.member is None:
            return send, events
        sb = self.standby
        owned = self._owned_mask()
        out: list[Event] = []
        for r in self._gained:  # taken over: the goal's state changes the wire has not seen
            pend = sb.pending.pop(r, [])
            news = [ev for ev in pend if sb.news(ev, resumed=r in self._resumed)]
            out += news
            if pend and not news:
                sb.keep_quiet(pend[-1])
        index = self._core.index
        for ev in events:
            i = index.get(ev.robot)
            if i is not None and i < owned.size and owned[i]:
                if sb.news(ev):
                    out.append(ev)
                else:
                    sb.keep_quiet(ev)
            else:
                kept = [e for e in sb.pending.get(ev.robot, []) if e.goal_id == ev.goal_id]
                sb.pending[ev.robot] = [*kept, ev]
        sb.reported(out)
        return send[owned[send]] if send.size else send, out

    def continues(self, goal: Goal) -> bool:
        return self.standby.continues(goal)

    def refuses(self, goal: Goal) -> str | None:
        return self.standby.refuses(goal)

    def shutdown(self, now: float | None, stop: Stop) -> tuple[np.ndarray, list[Event]]:
        """Hand the goals over when another tracker is alive (nothing sent), else stop the owned carts;
        every claim is released either way, its epoch kept for the last commands."""
        m = self.member
        core = self._core
        if m is not None:
            self.final_epochs = {r: m.epoch(r) for r in core.robots}
        if m is not None and m.others_alive():  # hand over: the others continue the goals
            m.release_all()
            return np.zeros(0, dtype=int), []
        owned = self._owned_mask()
        send, events = stop(now)
        if m is not None:
            m.release_all()
        keep = [ev for ev in events if (i := core.index.get(ev.robot)) is not None and owned[i]]
        return send[owned[send]] if send.size else send, keep

    # ------------------------------------------------------------------------------- the node
    def wants(self, robot: str) -> bool:
        """References of robots neither owned nor stood by for are only retained (by the member)."""
        return self.standby.wants(robot)

    def speaks(self, slots: np.ndarray) -> np.ndarray:
        """Telemetry only of the robots this tracker owns."""
        robots, owns = self._core.robots, self.member.owns
        return np.fromiter((owns(robots[i]) for i in slots.tolist()), bool, count=slots.size)

    def may_report(self, robot: str) -> bool:
        m = self.member
        return m is not None and m.owns(robot)

    def cmd_epochs(self, send: np.ndarray) -> list[int]:
        """Claim epoch of each command of slots ``send`` (-1: none, written as null)."""
        robots, m, final = self._core.robots, self.member, self.final_epochs
        out = []
        for i in send.tolist():
            e = m.epoch(robots[i])
            if e is None:
                e = final.get(robots[i])
            out.append(-1 if e is None else e)
        return out

    def frees_departed(self) -> bool:
        """No: a fleet tracker keeps every slot (its hot standby and claims follow robots by slot)."""
        return False

    def take_quiet(self) -> list[Event]:
        quiet, self.standby.quiet = self.standby.quiet, []
        return quiet
