"""A reference revision (``Reference.rev``) re-times the running goal in place (tracker.core, pure).

- the same goal id with a higher rev replaces the trajectory: no ``preempted``, no ``accepted``, one
  ``executing`` "re-timed (rev N)", the command continuing rate-limited from the last one sent; the goal then
  ends ``succeeded`` under its own id;
- the same or a lower rev is a replay and is ignored (no event, the reference unchanged);
- positive control: another goal id preempts;
- a fleet tracker taking a cart over resubmits a retained reference of the goal it runs when its revision
  is newer, and a re-timing of the state the wire already has is news (published).
"""

from __future__ import annotations

import numpy as np
import pytest

from control import kinematics as kin
from planner.api import plan
from planner.reference.standing import standing_reference
from tracker.core import TrackerCore
from tracker.fleet.ownership import FleetOwnership
from tracker.goals import Event
from tracker.params import TrackerParams
from wire.payloads import Reference
from wire.states import GoalState

pytestmark = pytest.mark.unit

T0 = 1_000_000.0  # [s]
A_TOL = 1e-9  # [m/s] rounding on the rate limit


def _msg(goal_id: str, t0: float, ref, rev: int = 0) -> Reference:
    return Reference(goal_id=goal_id, robot="c", mode="path", t0=t0, goal=tuple(ref.goal),
                     trajectory=ref.to_json(dt=0.1), rev=rev)


class Loop:
    """An ideal cart integrating the tracker's commands exactly (fresh poses every tick)."""

    def __init__(self, core: TrackerCore, pose) -> None:
        self.core, self.k, self.s = core, 0, [*pose, 0.0, 0.0]
        self.events, self.cmds = [], []

    @property
    def now(self) -> float:
        return T0 + self.k / self.core.p.rate

    def run(self, seconds: float) -> list:
        core, dt = self.core, 1.0 / self.core.p.rate
        out = []
        for _ in range(int(round(seconds / dt))):
            now = self.now
            core.set_pose("c", now, *self.s)
            send, ev = core.tick(now)
            out += ev
            i = core.index["c"]
            v, w = (float(core.slots.cmd_v[i]), float(core.slots.cmd_w[i])) if i in send else (0.0, 0.0)
            self.cmds.append((now, v, w))
            s = self.s
            s[0], s[1], s[2] = (float(a) for a in kin.integrate_exact(s[0], s[1], s[2], v, w, dt))
            s[3], s[4] = v, w
            self.k += 1
        self.events += out
        return out


def _moving(goal_id: str = "g") -> tuple[TrackerCore, Loop]:
    core = TrackerCore(TrackerParams(tracker_id="t"))
    loop = Loop(core, (0.0, 0.0, 0.0))
    core.submit("c", _msg(goal_id, T0, plan((0.0, 0.0, 0.0), (3.0, 0.0, 0.0))))
    loop.run(2.5)  # at cruise speed by now
    assert loop.s[3] > 0.3, loop.s  # positive control: the cart is moving
    return core, loop


def test_a_higher_revision_re_times_the_goal_in_place_smoothly_and_it_succeeds_under_its_id():
    core, loop = _moving()
    p = core.p
    first = core.slots.goals[core.index["c"]]
    x, y, th, v, w = loop.s
    core.submit("c", _msg("g", loop.now, standing_reference((x, y, th), v, w, 60.0), rev=1))
    ev = loop.run(4.0)
    assert [(e.goal_id, e.state.value, e.detail) for e in ev] == [("g", "executing", "re-timed (rev 1)")]
    goal = core.slots.goals[core.index["c"]]
    assert goal is not first and goal.rev == 1 and goal.goal_id == "g"
    v_cmd = np.array([c[1] for c in loop.cmds])
    dt = 1.0 / p.rate
    assert np.abs(np.diff(v_cmd)).max() <= p.a_max * dt + A_TOL  # no jump at the switch (keep_cmd)
    assert abs(loop.s[3]) < 0.02, loop.s  # it stopped where the standing reference holds it
    stop = goal.ref.goal
    assert np.hypot(loop.s[0] - stop[0], loop.s[1] - stop[1]) < 0.05
    # the goal is rescheduled: rev 2 from where the cart stands, to the goal, under the same id
    x, y, th = loop.s[:3]
    core.submit("c", _msg("g", loop.now, plan((x, y, th), (3.0, 0.0, 0.0)), rev=2))
    ev = loop.run(15.0)
    states = [(e.goal_id, e.state.value) for e in ev]
    assert states[0] == ("g", "executing") and ev[0].detail == "re-timed (rev 2)"
    assert states[-1] == ("g", "succeeded"), states
    assert all(s in ("executing", "succeeded", "parking") for _, s in states)
    assert np.abs(np.diff(np.array([c[1] for c in loop.cmds]))).max() <= p.a_max * dt + A_TOL


def test_the_same_or_a_lower_revision_is_a_replay_and_is_ignored():
    core, loop = _moving()
    x, y, th, v, w = loop.s
    stand = standing_reference((x, y, th), v, w, 60.0)
    core.submit("c", _msg("g", loop.now, stand, rev=3))
    assert [e.detail for e in loop.run(0.1)] == ["re-timed (rev 3)"]  # positive control
    kept = core.slots.goals[core.index["c"]]
    for rev in (3, 2, 0):
        core.submit("c", _msg("g", loop.now, plan((0.0, 0.0, 0.0), (3.0, 0.0, 0.0)), rev=rev))
        assert loop.run(0.1) == [], rev
        assert core.slots.goals[core.index["c"]] is kept


def test_another_goal_id_still_preempts():
    core, loop = _moving("a")
    x, y, th = loop.s[:3]
    core.submit("c", _msg("b", loop.now, plan((x, y, th), (3.0, 1.0, 0.0)), rev=5))
    ev = loop.run(0.1)
    assert [(e.goal_id, e.state.value) for e in ev] == [("a", "preempted"), ("b", "accepted"),
                                                         ("b", "executing")]


class _Member:
    """What :class:`tracker.fleet.standby.HotStandby` reads of its fleet member (pure)."""

    def __init__(self) -> None:
        self.wire_status: dict = {}
        self.references: dict = {}

    def reference(self, robot: str) -> tuple[float, bytes] | None:
        return self.references.get(robot)

    def recently_driven(self, robot: str) -> bool:
        return True


def test_a_fleet_tracker_taking_over_runs_the_newest_revision_and_publishes_its_re_timing():
    policy = FleetOwnership("t")
    core = TrackerCore(TrackerParams(tracker_id="t"), policy=policy)
    core.set_pose("c", T0, 0.0, 0.0, 0.0, 0.0, 0.0)
    core.submit("c", _msg("g", T0, plan((0.0, 0.0, 0.0), (3.0, 0.0, 0.0))))
    core.tick(T0)  # not joined to a fleet: a plain core
    standby = policy.standby
    member = standby.member = _Member()
    member.wire_status["c"] = ("g", "executing")
    member.references["c"] = (T0, _msg("g", T0, plan((0.0, 0.0, 0.0), (3.0, 0.0, 0.0))).encode())
    assert not standby.resume_takeover("c")  # positive control: it runs that revision already
    stand = standing_reference((0.0, 0.0, 0.0), 0.0, 0.0, 60.0)
    member.references["c"] = (T0 + 0.1, _msg("g", T0 + 0.1, stand, rev=2).encode())
    assert standby.resume_takeover("c")  # the retained revision is newer: submitted
    _, ev = core.tick(T0 + 0.1)
    assert [(e.goal_id, e.state.value, e.detail) for e in ev] == [("g", "executing", "re-timed (rev 2)")]
    assert core.slots.goals[core.index["c"]].rev == 2
    assert standby.news(ev[0])  # a re-timing of the state the wire has is news
    assert not standby.news(Event("c", "g", GoalState.EXECUTING))  # a plain repeat is not


def test_revisions_do_not_restart_the_no_progress_timer():
    """A cart that does not move (stuck) gets a revision every second, each starting 1.5 m behind it (off
    its path: no tracking counts as progress): its goal still fails NO_PROGRESS once the timeout has passed
    since its last real progress.  Positive control: each revision is applied ("re-timed (rev N)")."""
    timeout = 2.0  # [s]
    core = TrackerCore(TrackerParams(tracker_id="t", no_progress_timeout=timeout))
    dt = 1.0 / core.p.rate
    ref = plan((-1.5, 0.0, 0.0), (3.0, 0.0, 0.0))
    core.set_pose("c", T0, 0.0, 0.0, 0.0, 0.0, 0.0)
    core.submit("c", _msg("g", T0, ref))
    events, rev = [], 0
    for k in range(int(4 * timeout / dt)):
        now = T0 + k * dt
        if k and k % int(round(1.0 / dt)) == 0:
            rev += 1
            core.submit("c", _msg("g", now, ref, rev=rev))
        core.set_pose("c", now, 0.0, 0.0, 0.0, 0.0, 0.0)  # stuck where it is
        events += core.tick(now)[1]
        if any(e.state == GoalState.FAILED for e in events):
            break
    retimed = [e.detail for e in events if e.detail and e.detail.startswith("re-timed")]
    assert retimed[:2] == ["re-timed (rev 1)", "re-timed (rev 2)"], retimed  # the revisions are applied
    failed = [e for e in events if e.state == GoalState.FAILED]
    assert [(e.goal_id, e.reason) for e in failed] == [("g", "NO_PROGRESS")], events
    assert now - T0 <= timeout + 1.0, now - T0  # within the timeout of its last progress (at its start)
