"""A held cart's reservation (traffic.held): it keeps its footprint where it stands while held and the
rest of its reservation shifts later by the hold; the tracker's own re-timing (tracker.retime) stays in it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.api import plan
from tracker.retime import retime_remaining
from traffic.geometry import point_segment_distance
from traffic.held import HOLD_LOOKAHEAD, HeldCarts, hold_hull, resumed_motion, silent_region
from traffic.reservations import Grid, ReservationKind, motion_reservation
from traffic.schedule import TrafficSchedule, TrafficSettings

pytestmark = pytest.mark.unit

SETTINGS = TrafficSettings()
BASE = SETTINGS.base_radius
GRID = Grid(0.0, SETTINGS.dt)
T0 = 100.0  # [s] the goal's start


@pytest.fixture(scope="module")
def ref():
    return plan((0.0, 0.0, 0.0), (3.0, 1.5, 0.0))


def _inside(res, t, xy) -> np.ndarray:
    """Whether each reference point (t [s], xy [m]) lies in its slice's capsules, less the footprint."""
    k = np.array([GRID.index(v) for v in t])
    ok = np.zeros(len(t), dtype=bool)
    for tr in res.tracks:
        segs, rad = tr.window(int(k.min()), int(k.max() - k.min()) + 1)
        s = segs[k - k.min()]
        d = point_segment_distance(xy, s[:, 0], s[:, 1])
        ok |= d <= rad[k - k.min()] - BASE + 1e-9
    return ok


@pytest.mark.parametrize("tau_p, lag", [(3.0, 0.12), (5.0, 0.0), (1.0, 0.3)])
def test_the_trackers_retimed_reference_stays_inside_the_resumed_reservation(ref, tau_p, lag):
    s = ref.sample(tau_p - lag / 0.5)  # the cart lags its paused reference point
    cart = (float(s.x), float(s.y))
    t_r = T0 + tau_p + 2.5  # held 2.5 s
    retimed = retime_remaining(ref, tau_p, cart[0], cart[1], 0.0, ref.limits.a_max)
    hull, r_hull = hold_hull(ref, tau_p, cart, 0.0, BASE, GRID.dt)
    res = resumed_motion("A", "g", ref, tau_p - lag / 0.5 - 0.05, tau_p, t_r, t_r, GRID, BASE, hull, r_hull)
    t = t_r + np.arange(0.0, retimed.duration + 3.0, 0.01)
    rs = retimed.sample(np.clip(t - t_r, 0.0, retimed.duration))
    xy = np.column_stack([rs.x, rs.y])
    inside = _inside(res, t, xy)
    assert inside.all(), t[~inside][:5]
    # positive control: the reservation as first made (not shifted by the hold) misses the re-timed cart
    first = motion_reservation("A", "g", ref, T0, GRID, BASE)
    assert not _inside(first, t, xy).all()
    assert res.kind == ReservationKind.MOTION and res.t_end > T0 + ref.duration + 2.5


def test_held_carts_follow_a_hold_and_its_resume(ref):
    sched = TrafficSchedule(SETTINGS, origin=0.0)
    cur = motion_reservation("A", "g", ref, T0, sched.grid, BASE)
    sched.put(cur)
    held = HeldCarts(sched.grid, BASE)
    since = T0 + 3.0
    s = ref.sample(3.0)
    tel = {
        "goal_id": "g",
        "state": "executing",
        "pose": (float(s.x) - 0.1, float(s.y), 0.0),
        "reference": (float(s.x), float(s.y), 0.0),
        "cmd": (0.1, 0.0),
        "held": {"reason": "BEHIND", "since": since, "duration": 0.1, "total": 0.1},
    }
    new = held.note("A", tel, cur, since + 0.1)
    assert new is not None and new.kind == ReservationKind.MOTION
    # while held the cart is reserved where it stands (the hull now, the path point nearest it after)
    h = held.holds["A"]
    k_now = sched.grid.index(since + 0.1)
    stand = ref.sample(h.tau_lo)
    n = sched.grid.index(since + 0.1 + HOLD_LOOKAHEAD) - k_now
    covered = np.zeros(n, dtype=bool)
    for tr in new.tracks:
        seg, rad = tr.window(k_now, 1)
        assert point_segment_distance(np.array(tel["pose"][:2]), seg[0, 0], seg[0, 1]) <= rad[0] - BASE
        segs, rads = tr.window(k_now + 1, n)
        d = point_segment_distance(np.array([float(stand.x), float(stand.y)]), segs[:, 0], segs[:, 1])
        covered |= d <= rads - BASE + 1e-9
    assert covered.all()
    assert held.note("A", tel, new, since + 0.2) is None  # nothing to change yet
    again = held.note("A", tel, new, since + 0.1 + 0.6 * HOLD_LOOKAHEAD)  # the hold lasts: extended
    assert again is not None and again.t_end > new.t_end
    assert held.expire("A", since + 0.2) is None
    stale = held.expire("A", since + 5.0)  # reports stopped: the cart is not known to move on
    assert stale is not None and stale.kind == ReservationKind.REGION and math.isinf(stale.t_end)
    # a pose hold: where the cart stands, no end; its resume: the rest of the path shifted
    tel2 = {**tel, "held": {"reason": "POSE_STALE", "since": since + 6.0, "duration": 0.0, "total": 0.0}}
    region = held.note("A", tel2, new, since + 6.0)
    assert region.kind == ReservationKind.REGION and math.isinf(region.t_end)
    resumed = held.note("A", {**tel2, "held": None}, region, since + 9.0)
    assert resumed is not None and resumed.kind == ReservationKind.MOTION and resumed.t_start <= since + 9.0
    assert held.holds == {}
    assert held.note("A", {**tel2, "held": None}, resumed, since + 9.1) is None  # no hold: nothing to do


def _tel(gid, pose, refpose, held=None) -> dict:
    return {"goal_id": gid, "state": "executing", "held": held, "pose": tuple(pose),
            "reference": tuple(refpose), "cmd": (0.0, 0.0)}


def test_a_silent_tracker_holds_the_rest_of_the_path_until_it_speaks_and_its_resume_stays_reserved(ref):
    """A tracker reports its cart 2 s into the path, then stops for 8 s (its cart runs on its last command
    for 0.5 s, then stands).  Found silent, the cart holds the rest of its path with no end: the plan run on
    as timed and the cart standing are both inside.  When the tracker speaks again (no hold: it re-timed
    from the cart), its re-timed reference stays inside the reservation that follows."""
    held = HeldCarts(GRID, BASE)
    cur = motion_reservation("A", "g", ref, T0, GRID, BASE)
    tau = 2.0
    s = ref.sample(tau)
    at = (float(s.x), float(s.y))
    held.note("A", _tel("g", at, at), cur, T0 + tau)
    assert held.silent("A", cur, T0 + tau + 0.4) is None  # not silent yet (control)
    region = held.silent("A", cur, T0 + tau + 0.6)
    assert region is not None and region.kind == ReservationKind.REGION and math.isinf(region.t_end)
    assert held.holds["A"].reason == "SILENT" and held.silent("A", region, T0 + tau + 1.0) is None
    t_rest = np.arange(tau, ref.duration, 0.01)
    rs = ref.sample(t_rest)
    plan_on = np.column_stack([rs.x, rs.y])  # the plan run on as timed, at any time
    for t_abs in (T0 + tau + 1.0, T0 + tau + 30.0):
        assert _inside(region, np.full(len(t_rest), t_abs), plan_on).all()
    # positive control: the motion as planned has left the rest of the path by then (it is at its goal)
    late = np.full(len(t_rest), T0 + ref.duration + 1.0)
    assert not _inside(cur, late, plan_on).all()
    # the tracker speaks again: it re-timed from where the cart stands (0.5 s further on its last command)
    s = ref.sample(tau + 0.5)
    cart = (float(s.x), float(s.y))
    t_r = T0 + tau + 8.0
    retimed = retime_remaining(ref, tau, cart[0], cart[1], 0.0, ref.limits.a_max)
    r0 = retimed.sample(0.0)
    res = held.note("A", _tel("g", cart, (float(r0.x), float(r0.y))), region, t_r)
    assert res is not None and res.kind == ReservationKind.MOTION and "A" not in held.holds
    t = t_r + np.arange(0.0, retimed.duration + 3.0, 0.01)
    xs = retimed.sample(np.clip(t - t_r, 0.0, retimed.duration))
    inside = _inside(res, t, np.column_stack([xs.x, xs.y]))
    assert inside.all(), t[~inside][:5]


@pytest.mark.parametrize("past", [0.0, 5.0])
def test_a_silent_region_of_a_cart_at_its_path_end_holds_the_hull_and_the_goal(ref, past):
    """A tracker gone silent once its cart's reference time has reached the end (the rest of the path is
    a point): the region is the hull and the goal pose, not an error (a POST was answered 500 so)."""
    end = float(ref.duration) + past
    g = ref.sample(float(ref.duration))
    hull = np.array([[g.x - 0.1, g.y], [g.x, g.y]])
    res = silent_region("cart1", "g", ref, end, hull, 0.3, 10.0, 0.25)
    assert res.kind == ReservationKind.REGION and math.isinf(res.t_end)
    assert len(res.tracks) == 2 and np.allclose(res.tracks[1].head, [[g.x, g.y], [g.x, g.y]])
    # positive control: from mid-path the rest of the path is cut into chords
    assert len(silent_region("cart1", "g", ref, float(ref.duration) / 2, hull, 0.3, 10.0, 0.25).tracks) > 2
