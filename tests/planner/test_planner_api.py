"""The plan() facade: typed errors, obstacle plans with a collision-free swept footprint."""

import math
from pathlib import Path

import numpy as np
import pytest

from planner.api import plan
from planner.errors import (
    ErrorCode,
    GoalInCollision,
    InvalidInput,
    NoPathFound,
    OutOfBounds,
    PlannerError,
    StartInCollision,
)
from planner.limits import Limits
from planner.maps.map import load_map, map_from_dict

pytestmark = pytest.mark.unit

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "maps"
N_MAP_PLANS = 120


def _exact_clearance(m, x, y):
    from test_planner_maps import _exact_distance

    xmin, ymin, xmax, ymax = m.bounds
    d = _exact_distance(x, y, m.polygons, m.circles)
    return np.minimum(d, np.minimum.reduce([x - xmin, xmax - x, y - ymin, ymax - y]))


def _grid_clearance(m, x, y):
    """Exact distance from points to the occupied cells (squares) of a grid map and to the bounds."""
    from scipy.spatial import cKDTree

    iy, ix = np.nonzero(m.occupied)
    h = 0.5 * m.resolution
    cxs = m.bounds[0] + (ix + 0.5) * m.resolution
    cys = m.bounds[1] + (iy + 0.5) * m.resolution
    tree = cKDTree(np.column_stack([cxs, cys]))
    d = np.full(x.shape, np.inf)
    for i, near in enumerate(tree.query_ball_point(np.column_stack([x, y]), r=1.0)):
        if near:
            dx = np.maximum(np.abs(cxs[near] - x[i]) - h, 0.0)
            dy = np.maximum(np.abs(cys[near] - y[i]) - h, 0.0)
            d[i] = np.hypot(dx, dy).min()
    xmin, ymin, xmax, ymax = m.bounds
    return np.minimum(d, np.minimum.reduce([x - xmin, xmax - x, y - ymin, ymax - y]))


def test_error_codes():
    m = load_map(EXAMPLES / "warehouse.json")
    cases = [
        (dict(start=(3.3, 1.0, 0.0), goal=(1, 1, 0)), StartInCollision, ErrorCode.START_IN_COLLISION),
        (dict(start=(1, 1, 0), goal=(5.3, 6.4, 0.0)), GoalInCollision, ErrorCode.GOAL_IN_COLLISION),
        (dict(start=(-1, 1, 0), goal=(1, 1, 0)), OutOfBounds, ErrorCode.OUT_OF_BOUNDS),
        (dict(start=(1, 1, 0), goal=(1, 99, 0)), OutOfBounds, ErrorCode.OUT_OF_BOUNDS),
        (dict(start=(1, 1), goal=(1, 2, 0)), InvalidInput, ErrorCode.INVALID_INPUT),
        (dict(start=(1, 1, float("nan")), goal=(1, 2, 0)), InvalidInput, ErrorCode.INVALID_INPUT),
        (dict(start=(1, 1, 0), goal=(1e9, 2, 0)), InvalidInput, ErrorCode.INVALID_INPUT),
        (dict(start="1,x,0", goal=(1, 2, 0)), InvalidInput, ErrorCode.INVALID_INPUT),
    ]
    for kw, cls, code in cases:
        with pytest.raises(cls) as err:
            plan(map=m, **kw)
        assert isinstance(err.value, PlannerError) and err.value.code == code
        assert "\n" not in str(err.value)
    with pytest.raises(InvalidInput) as err:
        plan((0, 0, 0), (1, 0, 0), limits={"v_max": -1})
    assert err.value.field == "v_max"
    with pytest.raises(InvalidInput):
        plan((0, 0, 0), (1, 0, 0), limits={"speed": 1})
    with pytest.raises(InvalidInput):
        plan((0, 0, 0), (1, 0, 0), turning_radius=0)
    with pytest.raises(InvalidInput):
        plan((0, 0, 0), (1, 0, 0), time_budget=-1)
    with pytest.raises(InvalidInput) as err:
        plan((0, 0, 0), (1, 0, 0), planner="Dijkstra")
    assert err.value.field == "planner"


def test_no_path_found_when_goal_is_walled_in():
    walls = [
        {"polygon": [[5, 5], [7, 5], [7, 5.2], [5, 5.2]]},
        {"polygon": [[5, 6.8], [7, 6.8], [7, 7], [5, 7]]},
        {"polygon": [[5, 5], [5.2, 5], [5.2, 7], [5, 7]]},
        {"polygon": [[6.8, 5], [7, 5], [7, 7], [6.8, 7]]},
    ]
    m = map_from_dict({"bounds": [0, 0, 10, 10], "obstacles": walls, "footprint": {"radius": 0.2}})
    with pytest.raises(NoPathFound) as err:
        plan((1, 1, 0), (6, 6, 0), map=m, time_budget=0.3)
    assert err.value.code == "NO_PATH_FOUND"


def test_free_direct_path_is_the_exact_shortest_even_with_a_map():
    m = load_map(EXAMPLES / "warehouse.json")
    free = plan((0.8, 6.0, 0.0), (2.0, 7.0, 1.0))
    on_map = plan((0.8, 6.0, 0.0), (2.0, 7.0, 1.0), map=m)
    assert on_map.segments == free.segments


@pytest.mark.parametrize(
    "map_name, planner, budget",
    [
        ("warehouse.json", "RRTConnect", 1.0),
        ("room.yaml", "RRTConnect", 1.0),
        ("warehouse.json", "AORRTC", 0.25),
    ],
)
def test_obstacle_plans_are_collision_free_and_respect_limits(map_name, planner, budget):
    m = load_map(EXAMPLES / map_name)
    rng = np.random.default_rng(11)
    limits = Limits(v_max=0.6, a_max=0.5, j_max=1.0, omega_max=0.8, alpha_max=0.8)
    xmin, ymin, xmax, ymax = m.bounds
    done = 0
    while done < (N_MAP_PLANS // 2 if planner == "RRTConnect" else 6):
        poses = rng.uniform([xmin, ymin, -math.pi], [xmax, ymax, math.pi], size=(2, 3))
        if not m.is_valid(poses[:, 0], poses[:, 1], poses[:, 2]).all():
            continue
        try:
            kw = {"limits": limits, "time_budget": budget, "planner": planner, "timing": "rs_exact"}
            ref = plan(poses[0], poses[1], map=m, **kw)
        except NoPathFound:
            continue
        done += 1
        t = np.unique(np.concatenate([np.linspace(0.0, ref.duration, 4000), ref.segment_times]))
        s = ref.sample(t)
        dt = np.diff(t)
        assert np.all(np.abs(np.diff(s.v)) <= limits.a_max * dt + 1e-9)  # v_r continuous
        assert np.all(np.abs(np.diff(s.omega)) <= limits.alpha_max * dt + 1e-9)  # omega_r continuous
        # the pose follows the geometric path: compare with the path at the travelled arc length
        from planner.paths.rs import poses_at_fractions

        frac = ref.arc_length(t[::40]) / ref.length
        geo = poses_at_fractions(ref.start, ref.segments, frac)
        assert np.hypot(s.x[::40] - geo[:, 0], s.y[::40] - geo[:, 1]).max() <= 1e-3
        assert np.abs(s.v).max() <= limits.v_max + 1e-6 and np.abs(s.a).max() <= limits.a_max + 1e-6
        assert np.abs(s.omega).max() <= limits.omega_max + 1e-6
        assert np.abs(s.alpha).max() <= limits.alpha_max + 1e-6
        # swept footprint, dense in arc length, against the true obstacle geometry
        along = ref.path_poses(step=0.1 * m.resolution)
        offsets, r = m.footprint.circles()
        cx = (along[:, 0:1] + np.cos(along[:, 2:3]) * offsets[None, :]).ravel()
        cy = (along[:, 1:2] + np.sin(along[:, 2:3]) * offsets[None, :]).ravel()
        true = _exact_clearance(m, cx, cy) if (m.polygons or m.circles) else _grid_clearance(m, cx, cy)
        assert true.min() >= r + m.footprint.margin - 1e-9
        s0, s1 = ref.sample(0.0), ref.sample(ref.duration)
        assert (s0.x, s0.y) == (poses[0, 0], poses[0, 1]) and (s1.x, s1.y) == (poses[1, 0], poses[1, 1])


def test_map_argument_forms(tmp_path):
    d = {"bounds": [0, 0, 5, 5], "obstacles": [], "footprint": {"radius": 0.2}}
    a = plan((1, 1, 0), (4, 4, 1), map=d)
    b = plan((1, 1, 0), (4, 4, 1), map=str(EXAMPLES / "warehouse.json"))
    assert a.length > 0 and b.length > 0
    with pytest.raises(InvalidInput):
        plan((1, 1, 0), (4, 4, 1), map=42)


def test_shortcutting_keeps_the_path_free_and_never_longer():
    from planner.api import path_is_free
    from planner.paths.rs import ReedsShepp
    from planner.paths.search import plan_states
    from planner.paths.shortcut import densify, shortcut

    m = load_map(EXAMPLES / "warehouse.json")
    rs = ReedsShepp(0.5)
    start, goal = (1.0, 1.0, 1.57), (11.0, 6.0, 0.0)
    wp = plan_states(m, rs, start, goal, 0.5, planner="RRTConnect")
    segs = [s for p, q in zip(wp[:-1], wp[1:], strict=True) for s in rs.segments(p, q)]
    assert path_is_free(m, start, segs)
    # densify cuts the path without changing it
    poses, pieces = densify(start, segs, goal=goal)
    assert sum(s.length for pc in pieces for s in pc) == pytest.approx(sum(s.length for s in segs), abs=1e-9)
    import time

    short = shortcut(rs, start, goal, segs, lambda p, ss: path_is_free(m, p, ss), time.monotonic() + 2.0)
    assert path_is_free(m, start, short)
    assert sum(s.length for s in short) <= sum(s.length for s in segs) + 1e-9
    from planner.geometry import end_poses

    end = end_poses(start, short)[-1]
    assert math.hypot(end[0] - goal[0], end[1] - goal[1]) < 1e-6
