"""The planner's keepouts and the conflict test use the same radii (traffic.keepouts).

If they disagreed, a goal could wait for ever ("blocked by cart2") behind an idle cart it could be planned
around when that cart stands near its start: the planning map would drop the cart's keepout (the start
would be in collision by the map's conservative check) while the conflict test still refused the path that
drove through it.  Both take their radii from :func:`traffic.keepouts.static_keepouts`.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.api import plan
from planner.limits import Limits
from planner.maps.footprint import Footprint
from planner.maps.obstacles import _blocks, obstacle_map
from traffic.geometry import point_segment_distance, stray_bound
from traffic.keepouts import POSE_SLACK, mover_clearance, static_keepouts, static_radius
from traffic.outcome import Resolution, ScheduleStatus
from traffic.reservations import motion_reservation
from traffic.schedule import TrafficSchedule, TrafficSettings

pytestmark = pytest.mark.unit

SETTINGS = TrafficSettings()
BASE = SETTINGS.base_radius  # 0.35 m
START = (0.0, 0.0, 0.0)
GOAL = (2.5, 0.0, 0.0)  # straight on, beyond the idle cart


def _plan_and_schedule(sched: TrafficSchedule, poses_for_keepouts):
    keep = sched.idle_keepouts("A", poses_for_keepouts)
    world = obstacle_map(None, keep, (START, GOAL), keep_free=(START, GOAL))
    kept = 0 if world is None else len(world.circles)
    ref = plan(START, GOAL, map=world, time_budget=1.0)
    return sched.schedule("A", None, ref, 0.0), ref, kept, len(keep)


@pytest.mark.parametrize("d", [0.72, 0.75])
def test_idle_cart_near_the_start_is_planned_around_not_waited_for(d):
    sched = TrafficSchedule(SETTINGS)
    sched.set_idle("B", (d, 0.0, 0.0), 0.0)  # 0.72-0.75 m ahead: not overlapping (> 0.70), in the map's slack
    assert sched.overlapping("A", START, 0.0) == []
    # the wait reproduced: keepouts made without the poses are dropped by the map, the path runs into B
    old, _, kept, n = _plan_and_schedule(sched, ())
    assert kept == 0 and n > 0
    assert old.status == ScheduleStatus.WAIT and old.blocking == ("B",)
    # the same radii for both: every keepout stays in the map, the path goes round, the schedule clears it
    out, ref, kept, n = _plan_and_schedule(sched, (START, GOAL))
    assert kept == n > 0
    assert out.status == ScheduleStatus.OK, out.detail
    s = out.reference.sample(np.linspace(0.0, out.reference.duration, 4000))
    centre_gap = float(np.hypot(np.asarray(s.x) - d, np.asarray(s.y)).min())
    print(f"idle cart {d} m ahead of the start: least centre distance {centre_gap:.3f} m")
    assert centre_gap > 2 * BASE - POSE_SLACK  # 0.62 m: footprints (0.5 m) + one tracking margin (0.1 m)
    assert ref.length > GOAL[0] + 0.05  # it went round (positive control of the detour)


def test_keepouts_cover_what_the_conflict_test_refuses_and_never_hold_the_poses():
    rng = np.random.default_rng(3)
    fp = Footprint()
    checked = 0
    for _ in range(300):
        a = rng.uniform(-1.0, 1.0, 2)
        b = a + (rng.uniform(-1.0, 1.0, 2) if rng.random() < 0.5 else 0.0)
        seg = np.array([a, b])
        radius = rng.uniform(0.3, 0.6)
        limits = Limits(
            v_max=rng.uniform(0.2, 1.5), a_max=rng.uniform(0.2, 2.0), omega_max=rng.uniform(0.5, 2)
        )
        r_move = mover_clearance(BASE, SETTINGS.dt, limits)
        stray = stray_bound(SETTINGS.dt, limits.v_max, limits.a_max, limits.omega_max)
        assert r_move >= BASE + 2 * stray  # the chord is within 2 stray of the path
        poses = [(*rng.uniform(-2.0, 2.0, 2), 0.0) for _ in range(2)]
        dist = [float(point_segment_distance(np.array(p[:2]), a, b)) for p in poses]
        if min(dist) <= radius + BASE:
            continue  # overlapping: left out by the schedule
        keep, rad = static_keepouts("B", seg, radius, r_move, poses)
        assert rad == static_radius(seg, radius, r_move, poses) <= radius
        assert rad > radius - POSE_SLACK  # never far below the reservation
        for p in poses:  # the planning map keeps every circle (no pose held)
            assert not any(_blocks(fp, k.obstacle_circle(fp), p, 0.02) for k in keep)
        # any point outside every keepout is cleared by the conflict test at the radius it uses
        pts = np.concatenate([a + rng.normal(0, 1.0, (400, 2)), b + rng.normal(0, 0.8, (400, 2))])
        outside = np.all([np.hypot(*(pts - [k.x, k.y]).T) >= k.clearance for k in keep], axis=0)
        gap = point_segment_distance(pts[outside], a, b) - rad - r_move
        assert np.all(gap >= 0.0)
        checked += 1
    assert checked > 100
    # positive control of the reduction: a pose just outside the reservation shrinks it
    seg = np.zeros((2, 2))
    assert static_radius(seg, 0.35, 0.36, [(0.73, 0.0, 0.0)]) < 0.35
    assert static_radius(seg, 0.35, 0.36, [(1.2, 0.0, 0.0)]) == 0.35


def test_certified_tracks_use_the_keepout_radii():
    sched = TrafficSchedule(SETTINGS)
    sched.set_idle("B", (0.74, 0.0, 0.0), 0.0)
    sched.set_idle("C", (3.0, 3.0, 0.0), 0.0)
    r_move = mover_clearance(BASE, SETTINGS.dt)
    tracks = dict(sched.certified_tracks("A", (START, GOAL), t0=0.0))
    keep = {k.robot: k for k in sched.idle_keepouts("A", (START, GOAL))}
    for robot in ("B", "C"):
        assert keep[robot].clearance == pytest.approx(math.hypot(tracks[robot].head_radius + r_move, 0.0))
    assert tracks["B"].head_radius < BASE and tracks["C"].head_radius == BASE


def test_a_start_within_a_standing_carts_reservation_keeps_away_from_it():
    """A cart held where it stands reserves a hull wider than its footprint (its braking); a goal starting
    inside that reservation, bodies apart, is no longer left to drive through it: the reservation is kept
    with its radius reduced, and the path never comes nearer than the start (less POSE_SLACK)."""
    from traffic.reservations import region_reservation

    sched = TrafficSchedule(SETTINGS)
    hull = ((0.75, 0.0), (1.1, 0.0))
    sched.put(region_reservation("B", "gb", *hull, 0.45, 0.0, BASE))  # the start is 0.75 m away (< 0.8)
    assert sched.overlapping("A", START, 0.0) == []  # bodies 0.25 m apart: not a collision to ignore
    out, _, kept, n = _plan_and_schedule(sched, (START, GOAL))
    assert out.status == ScheduleStatus.OK and kept == n > 0, out.detail
    s = out.reference.sample(np.linspace(0.0, out.reference.duration, 4000))
    xy = np.column_stack([s.x, s.y])
    d = point_segment_distance(xy, np.array(hull[0]), np.array(hull[1]))
    assert d.min() > 0.75 - POSE_SLACK, d.min()
    # positive control: a cart whose footprint touches the start's is left out (else both wait for ever)
    sched.put(region_reservation("B", "gb", (0.45, 0.0), (0.5, 0.0), 0.45, 0.0, BASE))
    assert sched.overlapping("A", START, 0.0) == ["B"]


# ---------------------------------------------------------------------- a cart that left the goal
#: The new goal: from the origin straight on to A; m3 parks at B, 0.45 m beside that line (centres nearer
#: than 2 BASE = 0.7 m meet, so its parked footprint is in the way).
NEW_START, A = (0.0, 0.0, 0.0), (4.0, 0.0, 0.0)
B = (2.0, 0.45, math.pi)


def _m3_parks_at_b(m3_from, t_new: float):
    """m3 reserved from t = 0 driving from ``m3_from`` to B and parked there; the new goal of robot "r"
    from NEW_START to A, timed from ``t_new`` [s]."""
    sched = TrafficSchedule(SETTINGS)
    m3 = plan(m3_from, B)
    sched.put(motion_reservation("m3", "g3", m3, 0.0, sched.grid, BASE))
    sched.set_idle("r", NEW_START, t_new)
    return sched, m3, plan(NEW_START, A)


def _assert_clear_of_m3(sched: TrafficSchedule, out, t_new: float) -> None:
    """An OK outcome, committed, meets m3 nowhere: by the schedule's exact test and by dense sampling of
    the new reference against m3's parked pose."""
    k = sched.grid.index(t_new)
    gap, _ = out.reservation.gap(sched.get("m3"), k)
    assert gap > 0.0, f"the new goal's reservation meets m3's by {gap:.3f} m"
    sched.commit(out)
    assert sched.check(t_new) == []
    s = out.reference.sample(np.linspace(0.0, out.reference.duration, 4001))
    assert float(np.hypot(s.x - B[0], s.y - B[1]).min()) > 2 * BASE


def test_a_head_that_has_left_the_goal_does_not_shrink_the_parked_tail():
    """m3 drove from A (the new goal) to B and stands there; its head at A is over.  The goal pose on A must
    not reduce the tail's radius: the new goal, whose straight path passes B, is never scheduled through
    the parked m3 (it waits, or a replan goes around)."""
    sched, m3, ref = _m3_parks_at_b((A[0], A[1], math.pi), 0.0)
    t_new = m3.duration + 1.0  # m3 has arrived: its head (before slice 0) is long past
    out = sched.schedule("r", "g", ref, t_new)
    if out.status == ScheduleStatus.OK:  # say how far through m3 it was scheduled
        _assert_clear_of_m3(sched, out, t_new)
    assert out.status == ScheduleStatus.WAIT and out.blocking == ("m3",), (out.status, out.resolution)
    tracks = dict(sched.certified_tracks("r", (ref.start, ref.goal), ref.limits, t0=t_new))
    assert tracks["m3"].tail_radius == BASE  # the tail is far from both poses: not reduced
    # a replan around what m3 still holds (its parked tail: the head at A is over and left out, else the
    # goal would lie in a keepout) goes around and meets m3 nowhere
    keep = sched.blocker_keepouts(("m3",), ref.start, ref.goal, ref.limits, t0=t_new)
    assert keep and all(math.hypot(k.x - A[0], k.y - A[1]) > k.clearance for k in keep)

    def replan(keepouts):
        world = obstacle_map(None, keepouts, (NEW_START, A), keep_free=(NEW_START, A))
        return plan(NEW_START, A, map=world, time_budget=1.0)

    out = sched.schedule("r", "g", ref, t_new, replan=replan)
    assert out.status == ScheduleStatus.OK and out.resolution == Resolution.REPLAN, out.detail
    _assert_clear_of_m3(sched, out, t_new)


def test_a_head_still_held_is_reduced_alone():
    """Before m3 has left A the goal pose on A reduces the head's radius (the pose stays valid for the
    planning map), never the tail's: each end has its own radius."""
    sched, m3, ref = _m3_parks_at_b((A[0], A[1], math.pi), -5.0)
    out = sched.schedule("r", "g", ref, -5.0)  # m3's parked tail stays in the way for ever
    if out.status == ScheduleStatus.OK:
        _assert_clear_of_m3(sched, out, -5.0)
    assert out.status == ScheduleStatus.WAIT and out.blocking == ("m3",), (out.status, out.resolution)
    tr = dict(sched.certified_tracks("r", (ref.start, ref.goal), ref.limits, t0=-5.0))["m3"]
    assert tr.head_radius < BASE and tr.tail_radius == BASE


def test_positive_control_a_parked_tail_in_the_way_without_a_head_reduction_blocks():
    """The same new goal with m3 coming from far away (no reduction at all): the parked tail is in the way,
    the goal waits for it; and as planned the new goal would meet m3 (the check above can fail)."""
    sched, m3, ref = _m3_parks_at_b((2.0, 3.0, -math.pi / 2), 0.0)
    t_new = m3.duration + 1.0
    unheld = motion_reservation("r", "g", ref, t_new, sched.grid, BASE)
    assert unheld.gap(sched.get("m3"), sched.grid.index(t_new))[0] < 0.0
    out = sched.schedule("r", "g", ref, t_new)
    assert out.status == ScheduleStatus.WAIT and out.blocking == ("m3",)
