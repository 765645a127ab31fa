"""A path goal continued from elsewhere (a fleet takeover, re-sync or resume) whose reference time is already
past its end while the cart stands 0.9 m short of the goal: the tracker re-times it from the cart's pose and
follows the planned path, it never starts parking straight at the goal from there.

Driven offline through the fleet ownership policy (:class:`tracker.fleet.ownership.FleetOwnership`, no
member yet: it runs every goal it is given) and its standby's ``continue_goal``, the path every fleet
continuation takes into the core.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from tracker_offline import T0, Step, ref_msg, run

from planner.api import plan
from tracker.core import TrackerCore
from tracker.fleet.ownership import FleetOwnership
from tracker.goals import Event
from tracker.params import TrackerParams
from wire.states import GoalState, Reason

pytestmark = pytest.mark.unit

#: [m] straight-line distance from the cart to the goal when the goal is continued
SHORT = 0.9
#: [m] final position error of a succeeded goal
FINAL_TOL = 0.02


@pytest.fixture(scope="module")
def ref():
    return plan((0.0, 0.0, 0.0), (1.5, 1.5, math.pi / 2))  # a quarter turn: a chord leaves the path


def _nearest(ref, xy: np.ndarray) -> np.ndarray:
    """[m] distance of each point of ``xy`` (N, 2) to the planned path (sampled every 5 ms)."""
    s = ref.sample(np.linspace(0.0, ref.duration, int(ref.duration / 0.005)))
    pts = np.column_stack([s.x, s.y])
    return np.hypot(*(xy[:, None, :] - pts[None, :, :]).transpose(2, 0, 1)).min(axis=1)


def _short_of_goal(ref) -> tuple[float, tuple[float, float, float]]:
    """(planned time [s], pose) of the last path point at least SHORT from the goal."""
    tt = np.linspace(0.0, ref.duration, 4001)
    s = ref.sample(tt)
    d = np.hypot(np.asarray(s.x) - ref.goal[0], np.asarray(s.y) - ref.goal[1])
    k = int(np.flatnonzero(d >= SHORT)[-1])
    return float(tt[k]), (float(s.x[k]), float(s.y[k]), float(s.theta[k]))


def _continued(ref, t0: float, start, seconds: float, script=None):
    policy = FleetOwnership("t")
    core = TrackerCore(TrackerParams(tracker_id="t"), policy=policy)
    msg = ref_msg("c", "g", "path", ref.goal, t0=t0, trajectory=ref.to_json(dt=0.1))
    r = run(core, "c", start, seconds, script, at={0.0: lambda: policy.standby.continue_goal("c", msg)})
    return core, r


def _parkings(r) -> list[str]:
    return [e.detail or "" for e in r.events if e.state.value == "parking"]


def test_a_goal_continued_past_its_end_0_9_m_short_is_re_timed_not_parked_straight(ref):
    t_c, start = _short_of_goal(ref)
    t0 = T0 - ref.duration - 2.0  # its reference time is 2 s past the path's end when it is continued
    core, r = _continued(ref, t0, start, ref.duration + 6.0)
    assert math.hypot(start[0] - ref.goal[0], start[1] - ref.goal[1]) == pytest.approx(SHORT, abs=0.01)
    assert _parkings(r) == [], _parkings(r)  # no parking run from 0.9 m away
    assert r.t_ref[0] < ref.duration - t_c + 0.1, r.t_ref[0]  # the clock restarted at the cart
    off = _nearest(ref, np.array([(x, y) for _, x, y in r.path]))
    assert off.max() < core.p.reservation_margin / 2, off.max()  # the cart follows the planned path
    assert r.ends() == [("succeeded", None)], r.events
    assert math.hypot(r.state[0] - ref.goal[0], r.state[1] - ref.goal[1]) < FINAL_TOL
    print(f"continued {T0 - t0 - ref.duration:.1f} s past its end, {SHORT} m short: cart at most "
          f"{off.max():.4f} m off the path")
    # positive control: the straight chord to the goal leaves this path by more than the margin bound used
    chord = np.linspace(start[:2], ref.goal[:2], 50)
    assert _nearest(ref, chord).max() > core.p.reservation_margin / 2


def test_a_continued_goal_with_no_fresh_pose_is_held_and_re_timed_from_the_cart_when_poses_come(ref):
    _, start = _short_of_goal(ref)
    t0 = T0 - ref.duration - 2.0
    core, r = _continued(ref, t0, start, ref.duration + 7.0,
                         lambda t: Step(publish=t >= 1.0))  # poses only after 1 s
    assert any(h is not None and h["reason"] == "POSE_STALE" for h in r.held[:40])
    assert _parkings(r) == [], _parkings(r)
    off = _nearest(ref, np.array([(x, y) for _, x, y in r.path]))
    assert off.max() < core.p.reservation_margin / 2, off.max()
    assert r.ends() == [("succeeded", None)], r.events


def test_a_goal_continued_with_its_cart_on_its_reference_keeps_its_clock(ref):
    """Positive control: a cart within the margin of its reference point is not re-timed."""
    t_c, start = _short_of_goal(ref)
    t0 = T0 - t_c  # its reference time is where the cart stands
    core, r = _continued(ref, t0, start, 0.5)
    i = core.index["c"]
    assert core.slots.goals[i].retimed == 0
    assert r.t_ref[-1] == pytest.approx(t_c + 0.5 - 1.0 / core.p.rate, abs=1e-6)  # the owner's clock
    assert _parkings(r) == []


def test_a_goal_whose_end_this_tracker_published_is_never_continued_again(ref):
    """A goal this fleet tracker reported ended (here failed POSE_STALE, as in the chaos run) is not taken
    again by a later continuation (takeover resume, re-sync), nor by one already queued when its end was
    published; another goal is (positive control)."""
    _, start = _short_of_goal(ref)
    policy = FleetOwnership("t")
    core = TrackerCore(TrackerParams(tracker_id="t"), policy=policy)
    sb = policy.standby
    gone = Event("c", "g", GoalState.FAILED, Reason.POSE_STALE.value, "held 3.018 s > hold_grace 3 s")
    queued = ref_msg("c", "q", "path", ref.goal, t0=T0 - 60.0, trajectory=ref.to_json(dt=0.1))
    sb.continue_goal("c", queued)  # queued before its end is published
    sb.reported([gone, Event("c", "q", GoalState.FAILED, Reason.POSE_STALE.value, None)])
    assert sb.reported_ends == {"g": "failed POSE_STALE", "q": "failed POSE_STALE"}
    sb.continue_goal("c", ref_msg("c", "g", "path", ref.goal, t0=T0 - 60.0, trajectory=ref.to_json(dt=0.1)))
    core.set_pose("c", T0, *start, 0.0, 0.0)
    _, events = core.tick(T0)
    assert events == [] and core.slots.goals[core.index["c"]] is None
    sb.continue_goal("c", ref_msg("c", "h", "path", ref.goal, t0=T0 - 60.0, trajectory=ref.to_json(dt=0.1)))
    _, events = core.tick(T0 + 0.02)
    assert [(e.goal_id, e.state) for e in events] == [("h", GoalState.ACCEPTED), ("h", GoalState.EXECUTING)]
