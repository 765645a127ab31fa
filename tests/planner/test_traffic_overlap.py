"""A goal whose start footprint a passing cart's reservation already meets (traffic.schedule).

Found while chasing a collision of ``refcart up`` with twenty random goals: a cart's next goal can be posted
while another cart drives by within the reserved distance of it (centres < 2 (r + margin) apart: reference
carts may pass with 0.2 m of clearance, and a standing cart's reservation is replaced by its measured pose
when its goal succeeds, a little off the reference's end).  :meth:`TrafficSchedule.overlapping` named the
passing cart, and the new goal left it out *entirely*: its path was timed as if the other cart were not there
and could drive into it.  Now the new cart is held at its start until the passing cart's reservation has
left its start disc, and is timed against that cart from then on.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.api import plan
from planner.limits import Limits
from traffic.outcome import Resolution, ScheduleStatus
from traffic.reservations import motion_reservation
from traffic.schedule import TrafficSchedule, TrafficSettings

pytestmark = pytest.mark.unit

SETTINGS = TrafficSettings()
BASE = SETTINGS.base_radius  # 0.35 m
A_START = (0.0, 0.6, -math.pi / 2)  # a stands 0.6 m beside b's lane (b passes 0.1 m inside a's reservation)
A_GOAL = (0.0, -2.0, -math.pi / 2)  # straight down across b's lane


def _b_passing(sched: TrafficSchedule):
    """b drives slowly along y = 0 and is 0.2 m short of a's start at t = 0."""
    ref = plan((-3.0, 0.0, 0.0), (3.0, 0.0, 0.0), limits=Limits(v_max=0.3))
    tb = np.arange(0.0, ref.duration, 0.01)
    t_at = tb[np.argmin(np.abs(ref.sample(tb).x + 0.2))]  # b at x = -0.2
    res = sched.put(motion_reservation("b", "gb", ref, -t_at, sched.grid, BASE))
    return ref, -t_at, res


def _moving_distances(a_ref, a_t0, b_ref, b_t0):
    """Centre distances [m] of the two reference carts at every 5 ms while a has left its start."""
    t = np.arange(a_t0, a_t0 + a_ref.duration, 0.005)
    sa = a_ref.sample(np.clip(t - a_t0, 0.0, a_ref.duration))
    sb = b_ref.sample(np.clip(t - b_t0, 0.0, b_ref.duration))
    moved = np.hypot(sa.x - A_START[0], sa.y - A_START[1]) > 1e-3
    return np.hypot(sa.x - sb.x, sa.y - sb.y)[moved]


def test_a_goal_from_beside_a_passing_cart_waits_for_it_instead_of_ignoring_it():
    sched = TrafficSchedule(SETTINGS)
    b_ref, b_t0, _ = _b_passing(sched)
    sched.set_idle("a", A_START, 0.0)
    assert sched.overlapping("a", A_START, 0.0) == ["b"]  # b's reservation is on a's start footprint
    a_ref = plan(A_START, A_GOAL)
    unheld = motion_reservation("a", None, a_ref, 0.0, sched.grid, BASE)
    assert "b" in [c[0] for c in sched.conflicts(unheld, 0.0)]  # positive control: as planned, a hits b
    assert _moving_distances(a_ref, 0.0, b_ref, b_t0).min() < 2 * SETTINGS.footprint_radius

    out = sched.schedule("a", "ga", a_ref, 0.0)
    assert out.status == ScheduleStatus.OK and out.resolution == Resolution.HOLD, out.detail
    assert out.reference.holds[0] > 1.0  # held at its start while b goes by
    d = _moving_distances(out.reference, 0.0, b_ref, b_t0)
    assert d.min() > 2 * BASE - 1e-3, d.min()  # once a moves, the reservations never meet
    sched.commit(out)
    k_go = sched.grid.index(out.reference.holds[0])
    assert sched.get("a").gap(sched.get("b"), k_go)[0] > 0.0


def test_a_passing_cart_that_already_left_changes_nothing():
    sched = TrafficSchedule(SETTINGS)
    _b_passing(sched)
    far = (0.0, 3.0, -math.pi / 2)  # well away from b's lane: no overlap, no hold needed to start
    sched.set_idle("a", far, 0.0)
    assert sched.overlapping("a", far, 0.0) == []
    out = sched.schedule("a", "ga", plan(far, (2.5, 3.0, 0.0)), 0.0)
    assert out.status == ScheduleStatus.OK and out.resolution == Resolution.NONE and out.delay == 0.0


def test_a_park_goal_beside_a_passing_cart_waits_until_it_has_gone():
    sched = TrafficSchedule(SETTINGS)
    _b_passing(sched)
    sched.set_idle("a", A_START, 0.0)
    region = sched.park_region("a", None, A_START, (0.0, -1.0, -math.pi / 2), 0.3, 0.0)  # across b's lane
    assert {c[0] for c in sched.conflicts(region, 0.0)} == {"b"}  # positive control
    assert {c[0] for c in sched.region_conflicts(region, A_START, 0.0)} == {"b"}  # no longer left out
    # a standing cart touching the start is still left out (a collision the schedule cannot undo)
    sched.set_idle("c", (0.4, 0.6, 0.0), 0.0)
    assert "c" in sched.overlapping("a", A_START, 0.0)
    assert "c" not in [c[0] for c in sched.region_conflicts(region, A_START, 0.0)]
