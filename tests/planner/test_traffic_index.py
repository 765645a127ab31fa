"""The space-time index of the reservations (traffic.index) against brute force on random floors.

The schedule asks the index which robots may come near a goal and runs its exact test on those only; the
run checks classify chunk pairs by bounding discs before testing slice pairs.  Both must give exactly the
answers of testing everything: here the indexed schedule is compared with one whose index answers every
robot, and the run check with a direct test of every departure against every slice.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest

from planner.api import plan
from traffic.geometry import capsule_gap
from traffic.index import CELL_SIZE, CHUNK_SLICES, MAX_ENTRY_CELLS, ReservationIndex
from traffic.outcome import ScheduleStatus
from traffic.reservations import (
    Reservation,
    ReservationKind,
    Track,
    idle_reservation,
    motion_reservation,
    region_reservation,
)
from traffic.resolve import RunSearch, StackedTracks, _motion_free, search
from traffic.schedule import TrafficSchedule, TrafficSettings

pytestmark = pytest.mark.unit

SETTINGS = TrafficSettings()
BASE = SETTINGS.base_radius  # 0.35 m
FLOOR = 9.0  # [m] side of the random floors: small, so that carts meet
SPAN = 5.0  # [m] a random goal lies within this box around its start


class ScanIndex(ReservationIndex):
    """Brute force: every robot is a candidate of every query."""

    def near(self, boxes, k_lo, k_hi=math.inf, exclude=()):
        return [r for r in self if r not in exclude]


def _pose(rng, around=None):
    if around is None:
        xy = rng.uniform(0.0, FLOOR, 2)
    else:
        xy = np.clip(np.asarray(around[:2]) + rng.uniform(-SPAN / 2, SPAN / 2, 2), 0.0, FLOOR)
    return (float(xy[0]), float(xy[1]), float(rng.uniform(-math.pi, math.pi)))


def _ref(rng):
    while True:
        a = _pose(rng)
        b = _pose(rng, a)
        if math.hypot(a[0] - b[0], a[1] - b[1]) > 0.5:
            return plan(a, b, planner="RRTConnect")


def _floor(rng, n_motion=9, n_idle=3, n_region=2):
    """Random reservations (motions at random times, idle carts, static regions) as (robot, res) in order."""
    grid = TrafficSchedule(SETTINGS).grid
    out = []
    for i in range(n_motion):
        out.append(motion_reservation(f"m{i}", None, _ref(rng), float(rng.uniform(-5.0, 10.0)), grid, BASE))
    for i in range(n_idle):
        out.append(idle_reservation(f"i{i}", _pose(rng), 0.0, BASE))
    for i in range(n_region):
        a = _pose(rng)
        out.append(region_reservation(f"g{i}", None, a, _pose(rng, a), BASE + 0.2, 0.0, BASE))
    return out


#: The default index and a fine one, whose cells and chunks are small enough that a query box too small or
#: a slice range too short would miss a robot.
INDEXES = [(CELL_SIZE, CHUNK_SLICES), (0.1, 1)]


def _pair(reservations, cell=CELL_SIZE, chunk=CHUNK_SLICES):
    """The same reservations in an indexed schedule and a brute-force one."""
    fast, slow = TrafficSchedule(SETTINGS), TrafficSchedule(SETTINGS)
    fast.index = ReservationIndex(cell, chunk)
    slow.index = ScanIndex()
    for res in reservations:
        fast.put(res)
        slow.put(res)
    return fast, slow


def _answer(out):
    """Everything a schedule outcome says."""
    ref = out.reference
    return (
        out.status,
        out.resolution,
        out.blocking,
        out.reason,
        None if ref is None else (tuple(np.round(ref.holds, 12)), tuple(ref.scales), round(ref.duration, 9)),
    )


@pytest.mark.parametrize("cell, chunk", INDEXES)
def test_indexed_schedule_answers_as_brute_force_on_random_floors(cell, chunk):
    rng = np.random.default_rng(21)
    statuses = []
    narrowed = []
    for _floor_no in range(4):
        fast, slow = _pair(_floor(rng), cell, chunk)
        for _ in range(12):
            ref, t0 = _ref(rng), float(rng.uniform(0.0, 6.0))
            a, b = fast.schedule("new", None, ref, t0), slow.schedule("new", None, ref, t0)
            assert _answer(a) == _answer(b)
            if a.reservation is not None:
                assert fast.conflicts(a.reservation, t0) == slow.conflicts(b.reservation, t0)
                name = f"n{len(statuses)}"  # the floor fills up: later goals meet earlier ones
                fast.put(dataclasses.replace(a.reservation, robot=name))
                slow.put(dataclasses.replace(b.reservation, robot=name))
            statuses.append(a.resolution or a.status)
            k = fast.grid.index(t0)
            track = a.reservation.tracks[0] if a.reservation is not None else None
            if track is not None:
                narrowed.append(len(fast.near("new", (track,), k)) < len(fast))
    seen = {str(s).upper() for s in statuses}
    # positive controls: goals ran free, were held, waited and found their goal occupied
    assert {"NONE", "HOLD", "WAIT", "GOAL_OCCUPIED"} <= seen, seen
    assert any(narrowed)  # and the index did leave robots out


@pytest.mark.parametrize("cell, chunk", INDEXES)
def test_conflicts_through_the_index_are_the_brute_force_conflicts(cell, chunk):
    rng = np.random.default_rng(7)
    met = 0
    for _ in range(6):
        floor = _floor(rng, n_motion=12)
        fast, _slow = _pair(floor, cell, chunk)
        for _ in range(15):
            t = float(rng.uniform(-2.0, 12.0))
            res = motion_reservation("q", None, _ref(rng), t, fast.grid, BASE)
            k = fast.grid.index(t)
            brute = []
            for other in floor:
                g, kk = res.gap(other, k)
                if g <= 0.0:
                    brute.append((other.robot, g, kk))
            assert fast.conflicts(res, t) == brute
            met += len(brute)
            # occupants and overlapping, both ways
            pose, start = res.reference.goal, res.reference.start
            assert fast.occupants("q", pose, t, start) == _slow.occupants("q", pose, t, start)
            assert fast.overlapping("q", start, t) == _slow.overlapping("q", start, t)
    assert met > 20  # positive control: the random floors do conflict


def _brute_free(template: np.ndarray, r_me: float, tracks, lo: int, length: int) -> np.ndarray:
    """free[q] by testing every template slice against every track's capsule of the same window slice."""
    m = template.shape[0]
    free = np.zeros(length, dtype=bool)
    wins = [tr.window(lo, length + m) for tr in tracks]
    for q in range(length - m):
        free[q] = all(
            bool(np.all(capsule_gap(template, r_me, s[q : q + m], r[q : q + m]) > 0.0)) for s, r in wins
        )
    return free


def test_run_check_matches_every_departure_tested_directly():
    rng = np.random.default_rng(5)
    grid = TrafficSchedule(SETTINGS).grid
    forbidden = partly = 0
    for i in range(16):
        tracks = [
            motion_reservation("x", None, _ref(rng), float(rng.uniform(-3.0, 8.0)), grid, BASE).tracks[0]
            for _ in range(4)
        ]
        if i % 2:
            tracks.append(Track.static(np.array([_pose(rng)[:2]] * 2), BASE))
        ref = _ref(rng)
        tau = np.arange(0.0, ref.duration, grid.dt * float(rng.choice([1.0, 0.5])))
        s = ref.sample(tau)
        pts = np.column_stack([s.x, s.y])
        template = np.stack([pts[:-1], pts[1:]], axis=1)
        lo, length = int(rng.integers(-20, 40)), 300
        r_me = BASE + 0.001
        got = _motion_free(template, r_me, StackedTracks(tracks, lo, length))
        want = _brute_free(template, r_me, tracks, lo, length)
        assert np.array_equal(got, want)
        forbidden += int((~want[: length - template.shape[0]]).sum())
        partly += int(want.any() and not want[: length - template.shape[0]].all())
    assert forbidden > 100 and partly >= 3  # positive control: departures are forbidden, others are not


def test_one_search_shared_by_the_hold_and_slow_stages_answers_as_a_search_per_stage():
    """The schedule builds one :class:`RunSearch` (the window of the slowest scale, the rest points, the runs'
    capsules and the departures tested, shared) and asks it for holds alone, then for slower runs: each
    answer is the one a search of its own (its own window) gives."""
    rng = np.random.default_rng(13)
    slow = (1.0, *SETTINGS.slow_factors)
    seen = {"hold": 0, "slow only": 0, "neither": 0}  # on random floors
    for _floor_no in range(4):
        sched = TrafficSchedule(SETTINGS)
        for res in _floor(rng, n_motion=6, n_idle=1, n_region=1):
            sched.put(res)
        for i in range(8):  # carts standing on a spot for a while: windows a hold may not thread
            xy, k = _pose(rng)[:2], int(rng.integers(0, 150))
            segs = np.tile(np.array([xy, xy]), (int(rng.integers(20, 200)), 1, 1))
            away = np.array([[-50.0, -50.0 - i], [-50.0, -50.0 - i]])
            track = Track(k, segs, BASE, away, away, BASE)
            sched.put(Reservation(f"w{i}", None, ReservationKind.MOTION, k * 0.1, (k + len(segs)) * 0.1,
                                  (track,), BASE))
        for _ in range(12):
            ref, t0 = _ref(rng), float(rng.uniform(0.0, 6.0))
            horizon = float(rng.choice([3.0, 10.0, 60.0]))
            others = sched.certified_tracks("new", (ref.start, ref.goal), ref.limits, t0=t0)
            shared = RunSearch(ref, t0, others, sched.grid, BASE, horizon, slow)
            hold, slower = shared.timing((1.0,)), shared.timing(slow)
            assert hold == search(ref, t0, others, sched.grid, BASE, horizon, (1.0,))
            assert slower == search(ref, t0, others, sched.grid, BASE, horizon, slow)
            seen["hold" if hold else "slow only" if slower else "neither"] += 1
    # a timing only a slower run finds: two carts standing on the path in windows no hold threads
    ref = plan((0.0, 0.0, 0.0), (4.5, 0.0, 0.0))
    t = np.arange(0.0, ref.duration, 0.01)
    x = np.asarray(ref.sample(t).x)
    near = [t[np.abs(x - xc) < 2 * BASE + 0.01] for xc in (0.8, 3.2)]  # when a's footprint is at 0.8, 3.2
    f = SETTINGS.slow_factors[0]
    wins = [(near[0][-1] / f + 0.4, near[0][-1] / f + 40.0), (near[1][0] - 1.0, near[1][0] / f - 0.4)]
    sched = TrafficSchedule(TrafficSettings(horizon=10.0))
    for i, (xc, (w0, w1)) in enumerate(zip((0.8, 3.2), wins, strict=True)):
        k0, k1 = sched.grid.index(w0), sched.grid.index(w1) + 1
        away = np.array([[50.0, 50.0 * (-1) ** i]] * 2)
        track = Track(k0, np.tile(np.array([[xc, 0.0], [xc, 0.0]]), (k1 - k0, 1, 1)), BASE, away, away, BASE)
        sched.put(Reservation(f"s{i}", None, ReservationKind.MOTION, w0, w1, (track,), BASE))
    others = sched.certified_tracks("a", (ref.start, ref.goal), ref.limits, t0=0.0)
    shared = RunSearch(ref, 0.0, others, sched.grid, BASE, 10.0, slow)
    hold, slower = shared.timing((1.0,)), shared.timing(slow)
    assert hold is None and slower is not None and min(slower.scales) < 1.0
    assert hold == search(ref, 0.0, others, sched.grid, BASE, 10.0, (1.0,))
    assert slower == search(ref, 0.0, others, sched.grid, BASE, 10.0, slow)
    # positive controls: timings found by holds, and none
    assert seen["hold"] > 0 and seen["neither"] > 0, seen


def test_the_index_is_kept_incrementally():
    rng = np.random.default_rng(3)
    floor = _floor(rng, n_motion=10)
    live = ReservationIndex()
    for res in floor:
        live.put(res)
    # replace half, remove a few, re-add one: the same answers as an index built from scratch
    grid = TrafficSchedule(SETTINGS).grid
    current = {r.robot: r for r in floor}
    for name in list(current)[::2]:
        current[name] = motion_reservation(name, None, _ref(rng), float(rng.uniform(0.0, 5.0)), grid, BASE)
        live.put(current[name])
    for name in ("m1", "i0"):
        live.remove(name)
        del current[name]
    current["m1"] = idle_reservation("m1", _pose(rng), 0.0, BASE)
    live.put(current["m1"])
    fresh = ReservationIndex()
    order = [r for r in live]  # the order of first addition (as a dict keeps it)
    assert order == list(current)
    for name in order:
        fresh.put(current[name])
    assert live._cells == fresh._cells
    for _ in range(50):
        c = rng.uniform(0.0, FLOOR, 2)
        box = np.array([[c[0] - 0.5, c[1] - 0.5, c[0] + 0.5, c[1] + 0.5]])
        k = float(rng.integers(-50, 200))
        assert live.near(box, k, k + 10) == fresh.near(box, k, k + 10)
    assert "i0" not in live and live.near(np.array([[-1e3, -1e3, 1e3, 1e3]]), -math.inf) == order


def test_a_huge_region_is_a_candidate_everywhere_and_nothing_is_lost():
    sched = TrafficSchedule(SETTINGS)
    radius = (
        math.sqrt(MAX_ENTRY_CELLS) * 2.0
    )  # [m] a disc whose box covers more cells than an entry is filed under
    sched.put(region_reservation("big", None, (0.0, 0.0), (0.0, 0.0), radius, 0.0, BASE))
    sched.set_idle("far", (500.0, 500.0, 0.0), 0.0)
    ref = plan((5.0, 0.0, 0.0), (7.0, 0.0, 0.0))
    assert sched.near("new", (motion_reservation("new", None, ref, 0.0, sched.grid, BASE).tracks[0],), 0) == [
        "big"
    ]
    out = sched.schedule("new", None, ref, 0.0)
    assert out.status == ScheduleStatus.GOAL_OCCUPIED and out.blocking == ("big",)
    sched.remove("big")
    assert sched.schedule("new", None, ref, 0.0).status == ScheduleStatus.OK
    assert len(sched.index) == 1


def test_far_away_and_huge_coordinates_stay_exact():
    """Poses far beyond any floor are clamped into the grid's edge cells, never lost nor overflowing."""
    sched = TrafficSchedule(SETTINGS)
    brute = TrafficSchedule(SETTINGS)
    brute.index = ScanIndex()
    for s in (sched, brute):
        s.set_idle("far", (1e15, -1e15, 0.0), 0.0)
        s.set_idle("farther", (1e15 + 0.5, -1e15, 0.0), 0.0)
        s.put(region_reservation("wide", None, (-1e12, 0.0), (1e12, 0.0), BASE, 0.0, BASE))
    probe = idle_reservation("probe", (1e15 + 0.2, -1e15, 0.0), 0.0, BASE)
    assert sched.conflicts(probe, 0.0) == brute.conflicts(probe, 0.0)
    assert [c[0] for c in sched.conflicts(probe, 0.0)] == ["far", "farther"]  # positive control
    near = idle_reservation("probe", (3.0, 0.2, 0.0), 0.0, BASE)
    assert [c[0] for c in sched.conflicts(near, 0.0)] == ["wide"]
    index = ReservationIndex()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow in a cast or a key
        index.put(idle_reservation("edge", (1e300, -1e300, 0.0), 0.0, BASE))
        assert index.near(np.array([[1e299, -1e301, 1e301, -1e299]]), 0.0) == ["edge"]
        assert index.near(np.array([[0.0, 0.0, 1.0, 1.0]]), 0.0) == []


def test_a_copy_of_the_schedule_answers_from_its_own_snapshot_of_the_index():
    """The service schedules on a copy off its event loop while the loop changes the schedule."""
    rng = np.random.default_rng(11)
    floor = _floor(rng, n_motion=10)
    sched, brute = _pair(floor)
    snap = sched.copy()
    snap_index = {k: dict(v) for k, v in snap.index._cells.items()}
    ref, t0 = _ref(rng), 1.0
    want = _answer(brute.schedule("new", None, ref, t0))
    assert _answer(snap.schedule("new", None, ref, t0)) == want
    for res in floor[::2]:  # the original changes: robots move and leave
        sched.put(idle_reservation(res.robot, _pose(rng), 2.0, BASE))
    for res in floor[1::4]:
        sched.remove(res.robot)
    assert {k: dict(v) for k, v in snap.index._cells.items()} == snap_index  # the snapshot is untouched
    assert _answer(snap.schedule("new", None, ref, t0)) == want
    assert len(snap.index) == len(floor) and len(sched.index) == len(sched)
    # positive control: the snapshot knows the floor (a goal onto an idle cart finds it occupied)
    idle = next(r for r in floor if r.robot.startswith("i"))
    pose = tuple(idle.tracks[0].head[0]) + (0.0,)
    out = snap.schedule("new", None, plan((pose[0] + 1.0, pose[1], 0.0), pose), t0)
    assert out.status == ScheduleStatus.GOAL_OCCUPIED and idle.robot in out.blocking
