"""A park or point goal's reserved region holds every footprint the real tracker drives the cart through.

The region is :meth:`traffic.schedule.TrafficSchedule.park_region` / ``point_region`` from the cart's start
pose, as the service's admission builds it.  The motion is the real :class:`tracker.core.TrackerCore`
driving an exactly integrated cart (commands held between ticks) for seeded random goals, with what the
offline region does not model: the reference reaching the tracker up to 0.5 s after its t0, the cart's
slot among others, poses published a tick late (predicted by the tracker) with a few mm of noise, and the
tracker's parking-amplitude updates and success stop.  Every recorded pose (each tick and mid-tick) must
have its footprint (radius r) inside one of the region's capsules.

Positive control: the old straight capsule (start to goal, radius r + margin, plus the swing for park
goals) misses footprints, e.g. 0.35 m for the park to (4.0, 0.8, pi) from the origin; the old point
capsule was wide enough when widened by the law's |d|, but the admission gave it the goal's d, which is
unset (0) for a goal that leaves the law to the tracker, whose eq14 runs at d = 0.2 m.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.sweep import T0, drive, excursion
from traffic.reservations import Track
from traffic.schedule import TrafficSchedule, TrafficSettings
from wire.payloads import DEFAULT_PARK

pytestmark = pytest.mark.unit

AMPLITUDE = float(DEFAULT_PARK["amplitude"])  # [m] the service's parking amplitude
SETTINGS = TrafficSettings()
BASE = SETTINGS.base_radius  # [m] footprint + margin
MAX_DELAY = 0.5  # [s] the reference reaches the tracker this late at most (traffic.envelope.PARK_DELAYS)
N_PARK, N_POINT = 24, 16  # [-] random goals


def old_park_tracks(start, goal):
    """The straight capsule and the swing the park region was before (the positive control)."""
    u = np.array([math.cos(goal[2]), math.sin(goal[2])])
    g = np.array(goal[:2], dtype=float)
    return (Track.static(np.array([start[:2], g]), BASE),
            Track.static(np.array([g - AMPLITUDE * u, g + AMPLITUDE * u]), BASE))


def old_point_tracks(start, goal, d):
    """The capsule from the start to the goal widened by |d| [m] the point region was before."""
    return (Track.static(np.array([start[:2], goal[:2]], dtype=float), abs(d) + BASE),)


def random_goal(rng: np.random.Generator):
    start = (*rng.uniform(-1.0, 1.0, 2), rng.uniform(-math.pi, math.pi))
    r, a = rng.uniform(0.5, 5.0), rng.uniform(-math.pi, math.pi)
    goal = (start[0] + r * math.cos(a), start[1] + r * math.sin(a), rng.uniform(-math.pi, math.pi))
    return tuple(float(v) for v in start), tuple(float(v) for v in goal)


def test_the_reported_park_stays_inside_its_region_and_left_the_old_capsule():
    start, goal = (0.0, 0.0, 0.0), (4.0, 0.8, math.pi)
    sched = TrafficSchedule(SETTINGS)
    region = sched.park_region("c", None, start, goal, AMPLITUDE, T0)
    pts, end = drive("park", start, goal, np.random.default_rng(0), noisy=False)
    assert end == "succeeded"
    assert excursion(pts, old_park_tracks(start, goal)) > 0.3  # positive control: 0.35 m out
    assert excursion(pts, region.tracks) <= 0.0


def test_random_park_goals_stay_inside_their_regions():
    rng = np.random.default_rng(20)
    sched = TrafficSchedule(SETTINGS)
    new, old = [], []
    for _ in range(N_PARK):
        start, goal = random_goal(rng)
        region = sched.park_region("c", None, start, goal, AMPLITUDE, T0)
        pts, end = drive("park", start, goal, rng, delay=float(rng.uniform(0.0, MAX_DELAY)))
        assert end is not None, (start, goal)
        new.append(excursion(pts, region.tracks))
        old.append(excursion(pts, old_park_tracks(start, goal)))
    assert sum(o > 0.05 for o in old) >= 3, old  # positive control: the straight capsule is left
    assert max(new) <= 0.0, (max(new), new)


def test_random_point_goals_stay_inside_their_regions():
    rng = np.random.default_rng(21)
    sched = TrafficSchedule(SETTINGS)
    new, old = [], []
    for _ in range(N_POINT):
        start, goal = random_goal(rng)
        region = sched.point_region("c", None, start, goal, None, T0)  # the law's own d, as admission asks
        pts, end = drive("point", start, goal, rng)
        assert end is not None, (start, goal)
        new.append(excursion(pts, region.tracks))
        old.append(excursion(pts, old_point_tracks(start, goal, 0.0)))  # admission's d for a default law
    assert sum(o > 0.05 for o in old) >= 3, old  # positive control
    assert max(new) <= 0.0, (max(new), new)


def test_a_path_ending_outside_tolerance_parks_inside_the_paths_tail():
    """A path goal whose cart ends its path off the goal (up to 5 cm along and across it, 0.1 rad) parks with
    the swing of ``PATH_PARK`` the service sends: every footprint lies inside the path track's tail (the
    end +- the swing along the goal heading, radius footprint + margin), and it parks.  The path is a short
    straight into the goal whose reference has ended when the tracker gets it, the cart placed off the goal:
    its parking starts at once.  Positive control: the tail as it was (the end's footprint alone, the swing
    left to the margin) misses footprints."""
    from planner.api import plan
    from planner.reference.codec import to_json
    from traffic.reservations import FINAL_SWING, Grid, reference_track
    from wire.payloads import PATH_PARK

    rng = np.random.default_rng(7)
    worst, worst_old, took = -math.inf, -math.inf, []
    for _ in range(8):
        goal = (*rng.uniform(-2.0, 2.0, 2), rng.uniform(-math.pi, math.pi))
        c, s = math.cos(goal[2]), math.sin(goal[2])
        ref = plan((goal[0] - 0.3 * c, goal[1] - 0.3 * s, goal[2]), goal)  # 0.3 m straight into the goal
        track = reference_track(ref, T0, Grid(SETTINGS.dt), BASE)
        assert math.dist(*track.tail) == pytest.approx(2 * FINAL_SWING)
        along, across, dth = rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(-0.1, 0.1)
        cart = (goal[0] + along * c - across * s, goal[1] + along * s + across * c, goal[2] + dth)
        pts, end = drive("path", cart, goal, np.random.default_rng(int(rng.integers(1 << 30))), seconds=60.0,
                         trajectory=to_json(ref), park=dict(PATH_PARK), delay=float(ref.duration) + 0.2)
        assert end == "succeeded"
        took.append(pts.shape[0] / 100.0)  # [s] two points a tick at 50 Hz
        worst = max(worst, excursion(pts, (Track.static(track.tail, track.tail_radius),)))
        worst_old = max(worst_old, excursion(pts, (Track.static(track.tail.mean(axis=0)[None].repeat(2, 0),
                                                                track.tail_radius),)))
    assert worst <= 0.0, (worst, took)
    assert worst_old > 0.05, worst_old  # positive control: the swing leaves the end's footprint
    assert max(took) < 30.0, took  # [s] and it parks
