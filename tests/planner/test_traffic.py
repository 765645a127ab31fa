"""The traffic schedule (traffic.schedule): exact geometry, the stray bound, certified conflict tests, held
references, safe-interval resolution and the traffic scenarios, all in pure planning code."""

from __future__ import annotations

import inspect
import json
import math

import numpy as np
import pytest
from matplotlib.path import Path as MplPath

from planner.api import plan
from planner.limits import Limits
from planner.reference.codec import from_json as reference_from_json
from planner.reference.held import HeldReference, held_from_json, rest_boundaries
from planner.reference.parking import ParkingReference
from traffic.geometry import capsule_polygon, segment_distance, stray_bound
from traffic.outcome import Resolution, ScheduleStatus, WaitReason
from traffic.reservations import (
    FINAL_SWING,
    Grid,
    Reservation,
    ReservationKind,
    Track,
    motion_reservation,
    reference_track,
)
from traffic.resolve import search
from traffic.schedule import TrafficSchedule, TrafficSettings
from traffic.testing.scenarios import SCENARIOS, make_plan_fn
from traffic.testing.sim import collisions, min_clearance, run_goals

pytestmark = pytest.mark.unit

#: The planner's timings (rest to rest, curvature-continuous) when it offers a choice.
TIMINGS = ["rs_exact", "cc"] if "timing" in inspect.signature(plan).parameters else [None]
SETTINGS = TrafficSettings()
BASE = SETTINGS.base_radius  # 0.35 m
GRID = Grid(0.0, SETTINGS.dt)


def _random_refs(rng, n, limits=None, span=4.0):
    refs = []
    while len(refs) < n:
        a = (*rng.uniform(0, span, 2), rng.uniform(-math.pi, math.pi))
        b = (*rng.uniform(0, span, 2), rng.uniform(-math.pi, math.pi))
        if math.hypot(a[0] - b[0], a[1] - b[1]) > 0.3:  # both timings: rest-to-rest and curvature-continuous
            refs.append(_plan(a, b, TIMINGS[len(refs) % len(TIMINGS)], limits=limits))
    return refs


def _plan(a, b, timing=None, **kw):
    kw = {**kw, "timing": timing} if timing is not None else kw
    return plan(a, b, planner="RRTConnect", **kw)


def _dense_xy(ref, t0, t):
    s = ref.sample(np.clip(t - t0, 0.0, ref.duration))
    return np.column_stack([s.x, s.y])


# ---------------------------------------------------------------------- geometry
def test_segment_distance_is_exact_against_dense_sampling():
    rng = np.random.default_rng(0)
    s1 = rng.uniform(-2, 2, size=(400, 2, 2))
    s2 = rng.uniform(-2, 2, size=(400, 2, 2))
    s2[:50, 1] = s2[:50, 0]  # points
    d = segment_distance(s1, s2)
    u = np.linspace(0, 1, 201)
    p = s1[:, None, 0] + u[None, :, None] * (s1[:, None, 1] - s1[:, None, 0])  # (n, 201, 2)
    q = s2[:, None, 0] + u[None, :, None] * (s2[:, None, 1] - s2[:, None, 0])
    dense = np.hypot(*(p[:, :, None] - q[:, None, :]).transpose(3, 0, 1, 2)).min(axis=(1, 2))
    step = np.maximum(np.hypot(*(s1[:, 1] - s1[:, 0]).T), np.hypot(*(s2[:, 1] - s2[:, 0]).T)) / 200
    assert np.all(d <= dense + 1e-12)  # never more than any sampled pair
    assert np.all(dense - d <= step + 1e-12)  # and within the sampling step of the best one
    assert np.sum(d == 0.0) > 20  # crossings found (positive control of the crossing branch)
    assert segment_distance(np.array([[0.0, 0], [1, 1]]), np.array([[0.0, 1], [1, 0]])) == 0.0
    assert segment_distance(np.array([[0.0, 0], [1, 0]]), np.array([[0.5, 0.3], [0.5, 2]])) == pytest.approx(
        0.3
    )


def test_capsule_polygon_contains_the_capsule():
    seg = np.array([[0.2, -0.1], [1.3, 0.7]])
    ring = MplPath(np.array(capsule_polygon(seg, 0.35)))
    ang = np.linspace(0, 2 * math.pi, 200)
    for c in seg:
        pts = c + 0.35 * np.column_stack([np.cos(ang), np.sin(ang)]) * (1 - 1e-9)
        assert ring.contains_points(pts).all()
    assert not ring.contains_points(seg[1] + np.array([[0.5, 0.0]])).any()  # not the whole plane


@pytest.mark.parametrize("limits", [Limits(), Limits(v_max=1.0, a_max=1.5, j_max=4.0, omega_max=2.0)])
@pytest.mark.parametrize("h", [0.1, 0.25])
def test_stray_bound_holds_against_dense_sampling(limits, h):
    """The reference's mid-axle point stays within stray_bound(h) of each slice's chord."""
    rng = np.random.default_rng(1)
    refs = _random_refs(rng, 25, limits)
    refs.append(
        HeldReference(
            refs[0], [0.3] * (len(rest_boundaries(refs[0])) - 1), [0.5] * (len(rest_boundaries(refs[0])) - 1)
        )
    )
    refs.append(ParkingReference.within_limits((1.0, 1.0, 0.4), limits, amplitude=0.3))
    worst = 0.0
    delta = stray_bound(h, limits.v_max, limits.a_max, limits.omega_max)
    for ref in refs:
        duration = ref.duration if math.isfinite(ref.duration) else 40.0
        k = np.arange(int(math.ceil(duration / h)))
        t = (k[:, None] + np.linspace(0, 1, 41)[None, :]) * h  # (slices, 41)
        s = ref.sample(np.minimum(t, duration).ravel())
        xy = np.column_stack([s.x, s.y]).reshape(t.shape[0], 41, 2)
        dev = _point_chord(xy)
        worst = max(worst, float(dev.max()) / delta)
    assert worst <= 1.0
    assert worst > 0.1  # the bound is not vacuous: some slice comes near it


def _point_chord(xy):
    a, b = xy[:, :1, :], xy[:, -1:, :]
    d = b - a
    den = np.maximum((d * d).sum(-1), 1e-300)
    u = np.clip(((xy - a) * d).sum(-1) / den, 0, 1)
    return np.hypot(*(xy - (a + u[..., None] * d)).transpose(2, 0, 1))


def test_certification_never_clears_a_pair_that_comes_close():
    """1000 random pairs: 'clear' always means densely sampled reference carts stay >= 2 (r + margin)
    apart (so footprints >= 2 r apart with the margin to spare); 'conflict' is never far off."""
    rng = np.random.default_rng(2)
    refs = _random_refs(rng, 2000, span=3.0)
    lim = Limits()
    delta = stray_bound(GRID.dt, lim.v_max, lim.a_max, lim.omega_max)
    clear = conflict = 0
    for i in range(1000):
        ra, rb = refs[2 * i], refs[2 * i + 1]
        ta, tb = rng.uniform(0, 6, 2)
        a = motion_reservation("a", None, ra, ta, GRID, BASE)
        b = motion_reservation("b", None, rb, tb, GRID, BASE)
        gap, _ = a.gap(b, GRID.index(min(ta, tb)) - 1)
        t = np.arange(min(ta, tb) - 0.5, max(ta + ra.duration, tb + rb.duration) + 0.5, 0.01)
        dense = float(np.hypot(*(_dense_xy(ra, ta, t) - _dense_xy(rb, tb, t)).T).min())
        if gap > 0.0:
            clear += 1
            assert dense >= 2 * BASE, (i, gap, dense)
        else:
            conflict += 1
            # meeting capsules put the carts within 2 (base + delta) + 2 v_max dt at a slice start, or
            # their tails, which hold the final parking's swing, within 2 (base + swing)
            assert dense <= 2 * (BASE + delta + FINAL_SWING) + 2 * lim.v_max * GRID.dt + 1e-9, (i, gap, dense)
    assert clear > 150 and conflict > 150  # both answers are exercised


def test_non_finite_poses_are_refused():
    from planner.errors import InvalidInput

    sched = TrafficSchedule(SETTINGS)
    for bad in ((math.nan, 0.0, 0.0), (0.0, math.inf, 0.0)):
        with pytest.raises(InvalidInput):
            sched.set_idle("a", bad, 0.0)
    assert sched.set_idle("a", (0.0, 0.0, 0.0), 0.0).kind == ReservationKind.IDLE and len(sched) == 1


def test_idle_and_region_reservations_never_end():
    sched = TrafficSchedule(SETTINGS)
    sched.set_idle("b", (2.0, 0.0, 0.0), 0.0)
    ref = plan((0.0, 0.0, 0.0), (4.0, 0.0, 0.0))
    far = motion_reservation("a", None, ref, 1e4, sched.grid, BASE)  # long after: still blocked
    assert [c[0] for c in sched.conflicts(far, 1e4)] == ["b"]
    beside = motion_reservation("a", None, plan((0.0, 0.8, 0.0), (4.0, 0.8, 0.0)), 0.0, sched.grid, BASE)
    assert sched.conflicts(beside, 0.0) == []  # 0.8 m > 2 x 0.35 m: a lane beside it is free


# ---------------------------------------------------------------------- held references
@pytest.mark.parametrize("timing", TIMINGS)
def test_held_reference_round_trips_and_stands_still_in_holds(timing):
    ref = _plan((0.0, 0.0, 0.0), (0.0, 0.7, 0.0), timing)  # sideways: cusps
    rests = rest_boundaries(ref)
    n_runs = len(rests) - 1
    assert n_runs >= 2
    holds = [1.0] + [0.5] * (n_runs - 1)
    scales = [1.0, 0.5] + [1.0] * (n_runs - 2)
    held = HeldReference(ref, holds, scales)
    extra = (ref.segment_times[rests[2]] - ref.segment_times[rests[1]]) * (1 / 0.5 - 1)
    assert held.delay == pytest.approx(sum(holds) + extra, abs=1e-9)
    doc = json.loads(json.dumps(held.to_json(dt=0.05)))
    assert doc["traffic"]["delay"] == pytest.approx(held.delay)
    if held.has_structural_form:  # a plain trajectory document, rebuilt by the existing decoder
        assert doc["kind"] == "trajectory"
        again = reference_from_json(doc)
    else:  # the documented "held" timing
        assert doc["kind"] == "trajectory" and doc["timing"] == "held"
        again = held_from_json(doc, type(ref).from_json)
    t = np.linspace(0.0, held.duration, 4001)
    s, s2 = held.sample(t), again.sample(t)
    for k in s._fields:
        assert np.allclose(getattr(s, k), getattr(s2, k), atol=1e-9), k
    # in the first hold the reference cart stands at the start
    sh = held.sample(np.linspace(0.0, 1.0, 50))
    assert (
        np.allclose(sh.x, 0.0) and np.allclose(sh.y, 0.0) and np.all(sh.v == 0.0) and np.all(sh.omega == 0.0)
    )
    # v_r, omega_r continuous, limits kept (the slowed run at f = 0.5)
    lim = ref.limits
    dt = np.diff(t)
    assert np.all(np.abs(np.diff(s.v)) <= lim.a_max * dt + 1e-9)
    assert np.all(np.abs(np.diff(s.omega)) <= lim.alpha_max * dt + 1e-9)
    assert np.abs(s.v).max() <= lim.v_max + 1e-9 and np.abs(s.a).max() <= lim.a_max + 1e-9
    # cusps map onto the held clock: the reference is at its cusp pose then
    assert held.cusps
    for tc, x, y, _ in held.cusps:
        sc = held.sample(tc)
        assert math.hypot(sc.x - x, sc.y - y) < 1e-9
    assert held.arc_length(held.duration) == pytest.approx(ref.length)
    # the "held" timing also carries a plain base
    doc2 = {"kind": "trajectory", "timing": "held", "base": ref.to_json(), "holds": holds, "scales": scales}
    assert np.allclose(held_from_json(doc2, type(ref).from_json).sample(t).x, s.x, atol=1e-12)


# ---------------------------------------------------------------------- resolution
def test_goal_in_another_carts_footprint_names_the_cart():
    sched = TrafficSchedule(SETTINGS)
    sched.set_idle("b", (3.0, 0.0, 0.0), 0.0)
    out = sched.schedule("a", "g", plan((0.0, 0.0, 0.0), (3.2, 0.1, 0.0)), 0.0)
    assert out.status == ScheduleStatus.GOAL_OCCUPIED and out.blocking == ("b",) and "b" in out.detail
    ok = sched.schedule("a", "g", plan((0.0, 0.0, 0.0), (3.0, 1.0, 0.0)), 0.0)
    assert ok.status == ScheduleStatus.OK


def _crossing_pair():
    """a waits at (0, 3) to drive down through the origin; b drives slowly along y = 0 and is at the origin
    just when an unheld a would cross it."""
    sched = TrafficSchedule(SETTINGS)
    ref = plan((0.0, 3.0, -math.pi / 2), (0.0, -3.0, -math.pi / 2))
    t = np.arange(0.0, ref.duration, 0.01)
    t_a = t[np.argmin(np.abs(ref.sample(t).y))]  # a crosses y = 0
    slow = plan((3.0, 0.0, math.pi), (-3.0, 0.0, math.pi), limits=Limits(v_max=0.25))
    tb = np.arange(0.0, slow.duration, 0.01)
    t_b = tb[np.argmin(np.abs(slow.sample(tb).x))]  # b crosses x = 0
    sched.set_idle("a", (0.0, 3.0, -math.pi / 2), 0.0)
    sched.put(motion_reservation("b", "gb", slow, t_a - t_b, sched.grid, BASE))
    return sched, ref


def test_hold_at_the_start_until_the_crossing_cart_has_passed():
    sched, ref = _crossing_pair()
    unheld = motion_reservation("a", "ga", ref, 0.0, sched.grid, BASE)
    assert [c[0] for c in sched.conflicts(unheld, 0.0)] == ["b"]  # positive control: as planned, they meet
    out = sched.schedule("a", "ga", ref, 0.0)
    assert out.status == ScheduleStatus.OK and out.resolution == Resolution.HOLD
    assert out.reference.holds[0] > 1.0 and out.delay > 1.0
    assert out.reference.holds[0] == pytest.approx(out.delay, abs=0.2)  # the wait is at the start
    sched.commit(out)
    assert sched.check(0.0) == []


def test_wait_traffic_when_the_horizon_is_too_short():
    sched, ref = _crossing_pair()
    short = TrafficSchedule(TrafficSettings(horizon=1.0))
    for r in sched:
        short.put(r)
    out = short.schedule("a", "ga", ref, 0.0)
    assert out.status == ScheduleStatus.WAIT and out.reason == WaitReason.TRAFFIC and out.blocking == ("b",)
    assert out.reference is None and out.reservation is None
    assert sched.schedule("a", "ga", ref, 0.0).status == ScheduleStatus.OK  # the default 60 s horizon


def _window_track(x, y, k_from, k_to, far=(50.0, 50.0)):
    """A synthetic reservation: far away, then on (x, y) during slices [k_from, k_to), then far again."""
    n = k_to - k_from
    segs = np.tile(np.array([[x, y], [x, y]]), (n, 1, 1))
    away = np.array([far, far])
    return Track(k_from, segs, BASE, away, away, BASE)


def test_slower_timing_when_holds_cannot_thread_two_windows():
    """c takes x = 0.8 from just after a slowed a passes (for 40 s), d takes x = 3.2 while an unslowed a
    would pass: no hold threads both within 10 s, a run at f = 0.7 does."""
    ref = plan((0.0, 0.0, 0.0), (4.5, 0.0, 0.0))
    t = np.arange(0.0, ref.duration, 0.01)
    x = ref.sample(t).x
    reach = 2 * BASE + 0.01  # centres closer than this meet

    def zone(xc):
        inside = np.flatnonzero(np.abs(x - xc) < reach)
        return t[inside[0]], t[inside[-1]]

    s1a, s1b = zone(0.8)
    s2a, s2b = zone(3.2)
    f = SETTINGS.slow_factors[0]
    c_win = (s1b / f + 0.4, s1b / f + 40.0)
    d_win = (s2a - 1.0, s2a / f - 0.4)
    assert s2a * (1 / f - 1) - 0.4 > s1b * (1 / f - 1) + 0.4  # no hold fits between the windows
    sched = TrafficSchedule(TrafficSettings(horizon=10.0))
    g = sched.grid
    for name, xc, (w0, w1), far in (("c", 0.8, c_win, (50.0, 50.0)), ("d", 3.2, d_win, (-50.0, 50.0))):
        tr = _window_track(xc, 0.0, g.index(w0), g.index(w1) + 1, far)
        sched.put(Reservation(name, None, ReservationKind.MOTION, w0, w1, (tr,), BASE))
    others = sched.others("a")
    assert search(ref, 0.0, others, g, BASE, 10.0, (1.0,)) is None
    out = sched.schedule("a", "ga", ref, 0.0)
    assert out.status == ScheduleStatus.OK and out.resolution == Resolution.SLOW, out.detail
    assert min(out.reference.scales) < 1.0
    sched.commit(out)
    assert sched.check(0.0) == []


def test_replan_around_a_cart_that_will_park_on_the_path():
    sched = TrafficSchedule(SETTINGS)
    to_mid = plan((2.0, -2.0, math.pi / 2), (2.0, 0.0, math.pi / 2))  # b ends on a's line, for ever
    sched.put(motion_reservation("b", "gb", to_mid, 0.0, sched.grid, BASE))
    sched.set_idle("a", (0.0, 0.0, 0.0), 0.0)
    ref = plan((0.0, 0.0, 0.0), (4.0, 0.0, 0.0))
    waiting = sched.schedule("a", "ga", ref, 0.0)
    assert waiting.status == ScheduleStatus.WAIT and waiting.blocking == ("b",)
    plan_fn = make_plan_fn(seed=5)

    def replan(keepouts):
        from planner.maps.obstacles import obstacle_map

        return plan_fn((0.0, 0.0, 0.0), (4.0, 0.0, 0.0), obstacle_map(None, keepouts, [(0, 0), (4, 0)]))

    out = sched.schedule("a", "ga", ref, 0.0, replan=replan)
    assert out.status == ScheduleStatus.OK and out.resolution == Resolution.REPLAN and out.replans >= 1
    assert out.reference.length > ref.length + 0.3  # a detour
    sched.commit(out)
    assert sched.check(0.0) == []


def test_park_and_point_goals_reserve_what_they_sweep():
    sched = TrafficSchedule(SETTINGS)
    res = sched.reserve_park("p", "gp", (-1.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.3, 0.0)
    assert res.kind == ReservationKind.REGION and math.isinf(res.t_end)
    assert all(tr.is_static for tr in res.tracks)

    def crossing_at(x, y0=-3.0, y1=3.0):
        ref = plan((x, y0, math.pi / 2), (x, y1, math.pi / 2))
        return motion_reservation("q", None, ref, 0.0, sched.grid, BASE)

    # along the goal heading: at least the oscillation (amplitude + footprint + margin), for ever, and
    # exactly what the region's capsules reach
    cross = crossing_at(0.0).tracks[0].radius
    reach = max(float(tr.head[:, 0].max()) + tr.head_radius for tr in res.tracks)
    assert reach >= 0.3 + BASE
    for d, meets in ((reach + cross - 0.01, True), (reach + cross + 0.01, False)):
        assert bool(sched.conflicts(crossing_at(d), 0.0)) is meets
    # across it little more than the footprint and margin (from straight behind, the way in is straight)
    side = max(float(np.abs(tr.head[:, 1]).max()) + tr.head_radius for tr in res.tracks)
    assert side < BASE + 0.1
    lane = side + BASE + 0.01
    assert not sched.conflicts(
        motion_reservation("q", None, plan((-3.0, lane, 0.0), (3.0, lane, 0.0)), 0.0, sched.grid, BASE), 0.0
    )
    assert sched.conflicts(crossing_at(-0.5), 0.0)  # the way in from (-1, 0) is reserved too
    sched.reserve_point("n", "gn", (5.0, 0.0, 0.0), (7.0, 0.0, 0.0), 0.2, 0.0)
    assert [c[0] for c in sched.conflicts(crossing_at(6.0), 0.0)] == ["n"]


def test_release_keeps_the_cart_reserved_where_it_stops_and_frees_the_rest():
    sched = TrafficSchedule(SETTINGS)
    ref = plan((0.0, 0.0, 0.0), (6.0, 0.0, 0.0))
    sched.put(motion_reservation("a", "ga", ref, 0.0, sched.grid, BASE))
    goal_visit = motion_reservation(
        "b", None, plan((6.0, -3.0, math.pi / 2), (6.0, 3.0, math.pi / 2)), 20.0, sched.grid, BASE
    )
    assert sched.conflicts(goal_visit, 20.0)  # a's tail holds its goal
    s = ref.sample(4.0)
    sched.release("a", 4.0, (s.x, s.y, s.theta), speed=s.v)
    assert not sched.conflicts(goal_visit, 20.0)  # released
    stop = motion_reservation(
        "b", None, plan((s.x, -3.0, math.pi / 2), (s.x, 3.0, math.pi / 2)), 20.0, sched.grid, BASE
    )
    assert sched.conflicts(stop, 20.0)  # but where it stops stays reserved


def test_traffic_json_is_ready_for_the_route():
    sched, _ = _crossing_pair()
    doc = json.loads(json.dumps(sched.to_json(0.0), allow_nan=False))
    by = {r["robot"]: r for r in doc["reservations"]}
    assert by["a"]["kind"] == "idle" and by["a"]["t_end"] is None
    assert by["b"]["kind"] == "motion" and by["b"]["t_end"] > by["b"]["t_start"]
    fp = by["b"]["footprints"]
    assert len(fp["t"]) == len(fp["x"]) == len(fp["y"]) > 10 and fp["x"][0] == pytest.approx(3.0)
    assert by["b"]["radius"] > BASE and {r["role"] for r in by["b"]["regions"]} == {"head", "tail"}
    ring = np.array(by["a"]["regions"][0]["polygon"])
    assert ring.shape[1] == 2 and np.allclose(ring[0], ring[-1])


def test_reference_track_covers_the_whole_motion():
    ref = plan((0.0, 0.0, 0.0), (2.0, 1.0, 0.5))
    t0 = 3.05
    tr = reference_track(ref, t0, GRID, BASE)
    assert GRID.time(tr.k0) <= t0 and GRID.time(tr.k1) >= t0 + ref.duration
    assert np.allclose(tr.tail.mean(axis=0), ref.goal[:2]) and np.allclose(tr.head[0], ref.start[:2])
    # the tail: the goal +- the final parking's swing along the goal heading
    u = np.array([math.cos(ref.goal[2]), math.sin(ref.goal[2])])
    assert np.allclose(tr.tail[1] - tr.tail[0], 2 * FINAL_SWING * u)


# ------------------------------------------------------------------------- the traffic scenarios
@pytest.mark.parametrize("name", ["crossing", "corridor", "random"])
def test_scenarios_resolve_without_a_collision(name):
    sc = SCENARIOS[name]()
    plan_fn = make_plan_fn(seed=11)
    res = run_goals(sc.starts, sc.jobs, plan_fn, sc.world, SETTINGS)
    assert res.succeeded, [(g.robot, g.status, g.detail) for g in res.goals]
    clearance, pair, when = min_clearance(res, SETTINGS.footprint_radius)
    print(
        f"{name}: {len(res.goals)} goals, makespan {res.makespan:.2f} s, min footprint clearance "
        f"{clearance:.3f} m ({pair[0]}-{pair[1]} at {when:.2f} s)"
    )
    assert clearance >= 2 * SETTINGS.margin - 0.01  # the margins themselves stay free
    assert res.schedule.check(res.makespan) == []
    # positive control: the same goals without the schedule collide
    alone = run_goals(sc.starts, sc.jobs, plan_fn, sc.world, SETTINGS, coordinate=False)
    assert collisions(alone, SETTINGS.footprint_radius) > 0
