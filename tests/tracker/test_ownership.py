"""The core's ownership policy (tracker.ownership, pure): the default owns every cart; a policy decides
what a tick sends and reports, which goals skip the start-time check, and how the tracker stops."""

from __future__ import annotations

import numpy as np
import pytest

from tracker.core import TrackerCore
from tracker.ownership import Ownership, SoleOwnership
from tracker.params import TrackerParams
from wire.payloads import Reference

pytestmark = pytest.mark.unit

T0 = 1_000_000.0  # [s]


def _point(robot: str, goal_id: str, t0: float) -> Reference:
    return Reference(goal_id=goal_id, robot=robot, mode="point", t0=t0, goal=(1.0, 0.0, 0.0))


class OnlyA(Ownership):
    """Speaks for robot "a" only; continues goal "old" whatever its t0; records the calls."""

    def __init__(self) -> None:
        self.calls: list[str] = []
        self.core = None

    def attach(self, core) -> None:
        self.core = core

    def before_tick(self, now: float) -> None:
        self.calls.append("before")

    def after_tick(self, send, events):
        self.calls.append("after")
        a = self.core.index.get("a")
        return send[send == a], [ev for ev in events if ev.robot == "a"]

    def continues(self, goal) -> bool:
        return goal.goal_id == "old"

    def shutdown(self, now, stop):
        self.calls.append("shutdown")
        return np.zeros(0, dtype=int), []


def test_the_default_policy_owns_every_cart():
    core = TrackerCore(TrackerParams(tracker_id="t"))
    assert isinstance(core.policy, SoleOwnership)
    for r in ("a", "b"):
        core.set_pose(r, T0, 0.0, 0.0, 0.0, 0.0, 0.0)
        core.submit(r, _point(r, "g" + r, T0))
    send, events = core.tick(T0)
    assert sorted(core.robots[i] for i in send.tolist()) == ["a", "b"]
    assert {ev.robot for ev in events} == {"a", "b"}
    pol = core.policy
    assert pol.wants("b") and pol.may_report("b") and pol.cmd_epochs(send) is None
    assert pol.speaks(send).tolist() == [True, True] and pol.take_quiet() == []
    send, events = core.shutdown(T0 + 0.02)
    assert send.size == 2 and [ev.reason for ev in events] == ["TRACKER_SHUTDOWN"] * 2


def test_a_policy_filters_the_tick_exempts_continued_goals_and_owns_the_shutdown():
    pol = OnlyA()
    core = TrackerCore(TrackerParams(tracker_id="t"), policy=pol)
    assert pol.core is core
    for r in ("a", "b"):
        core.set_pose(r, T0, 0.0, 0.0, 0.0, 0.0, 0.0)
    stale = T0 - 10 * core.p.ref_past_max  # refused unless continued
    core.submit("a", _point("a", "old", stale))
    core.submit("b", _point("b", "new", T0))
    send, events = core.tick(T0)
    assert pol.calls == ["before", "after"]
    assert [core.robots[i] for i in send.tolist()] == ["a"]
    assert [(ev.goal_id, ev.state.value) for ev in events] == [("old", "accepted"), ("old", "executing")]
    assert core.telemetry_state(core.index["b"]) == ("executing", "new")  # run, not reported
    stale_b = _point("b", "late", stale)
    core.submit("b", stale_b)  # positive control: a goal not continued is checked
    core.tick(T0 + 0.02)
    assert core.telemetry_state(core.index["b"]) == ("executing", "new")
    send, events = core.shutdown(T0 + 0.04)
    assert send.size == 0 and events == [] and pol.calls[-1] == "shutdown"
    assert core.telemetry_state(core.index["a"]) == ("executing", "old")  # the policy did not stop it
