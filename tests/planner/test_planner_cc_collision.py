"""1000 random default plans (cost-aware, curvature-continuous) on five maps: every footprint circle stays
clear of the obstacles, measured on the obstacles' own geometry (not the planner's clearance field)."""

import json
import math

import numpy as np
import pytest
from matplotlib.path import Path as MplPath

from harness import ROOT
from planner.api import plan
from planner.errors import NoPathFound
from planner.limits import Limits
from planner.maps.map import load_map, map_from_dict

pytestmark = pytest.mark.unit

EXAMPLES = "examples/maps"
LIMITS = Limits(v_max=1.0, a_max=0.5, j_max=1.0, omega_max=1.2, alpha_max=1.5)
N_PLANS = 1000
#: Planning budget [s]: a cap (plans take tens of ms), generous for a loaded machine.
BUDGET = 3.0
#: Path spacing of the independent check [m].
CHECK_STEP = 0.01
#: 16 x 12 m, four obstacles
OBSTACLES_MAP = json.loads((ROOT / "examples/maps/obstacles-16x12.json").read_text())
MAZE = json.loads((ROOT / "examples/maps/maze.json").read_text())


def _segment_distance(px, py, a, b):
    d = b - a
    t = np.clip(((px - a[0]) * d[0] + (py - a[1]) * d[1]) / float(d @ d), 0.0, 1.0)
    return np.hypot(px - (a[0] + t * d[0]), py - (a[1] + t * d[1]))


def true_clearance(world, x, y) -> np.ndarray:
    """Distance [m] from points to the obstacles and the map's edge, from the obstacles' geometry: exact for
    vector maps; for a grid map, to the occupied cells as squares (centre distance - half diagonal)."""
    xmin, ymin, xmax, ymax = world.bounds
    d = np.minimum.reduce([x - xmin, xmax - x, y - ymin, ymax - y])
    if world.source == "vector":
        for cx, cy, r in world.circles:
            d = np.minimum(d, np.hypot(x - cx, y - cy) - r)
        for poly in world.polygons:
            inside = MplPath(poly).contains_points(np.column_stack([x, y]))
            e = np.min(
                [_segment_distance(x, y, poly[k], poly[(k + 1) % len(poly)]) for k in range(len(poly))],
                axis=0,
            )
            d = np.minimum(d, np.where(inside, -e, e))
        return d
    from scipy.spatial import cKDTree

    iy, ix = np.nonzero(world.occupied)
    centres = np.column_stack([xmin + (ix + 0.5) * world.resolution, ymin + (iy + 0.5) * world.resolution])
    dist, _ = cKDTree(centres).query(np.column_stack([x, y]))
    return np.minimum(d, dist - world.resolution / math.sqrt(2.0))


def footprint_clear(world, poses: np.ndarray) -> float:
    """Least true clearance minus radius and margin over the footprint circles at the poses [m]."""
    offsets, radius = world.footprint.circles()
    worst = math.inf
    for o in offsets:
        cx = poses[:, 0] + o * np.cos(poses[:, 2])
        cy = poses[:, 1] + o * np.sin(poses[:, 2])
        worst = min(worst, float(true_clearance(world, cx, cy).min()))
    return worst - radius - world.footprint.margin


def test_the_independent_check_sees_a_collision():
    world = map_from_dict(OBSTACLES_MAP)
    x = np.linspace(2.0, 7.0, 200)  # straight through the wall at x = 4..4.6
    poses = np.column_stack([x, np.full_like(x, 3.0), np.zeros_like(x)])
    assert footprint_clear(world, poses) < -0.3
    assert footprint_clear(world, poses[:10]) > 0.0  # positive control: the free part is free


@pytest.mark.parametrize("seed", [0])
def test_1000_random_plans_are_collision_free(seed):
    worlds = [
        map_from_dict(OBSTACLES_MAP),
        load_map(f"{EXAMPLES}/warehouse.json"),
        load_map(f"{EXAMPLES}/room.yaml"),
        map_from_dict(MAZE),
    ]
    rng = np.random.default_rng(seed)
    planned = failed = cusped = 0
    worst = math.inf
    for k in range(N_PLANS):
        world = worlds[k % len(worlds)]
        xmin, ymin, xmax, ymax = world.bounds
        while True:
            p = rng.uniform([xmin, ymin, -math.pi], [xmax, ymax, math.pi])
            # three goals in four within ~3 m (direct paths and short searches), one anywhere
            if k % 4:
                q = p + np.concatenate([rng.normal(0.0, 1.5, 2), [rng.uniform(-math.pi, math.pi)]])
            else:
                q = rng.uniform([xmin, ymin, -math.pi], [xmax, ymax, math.pi])
            ok = world.in_bounds(q[0], q[1]) and world.is_valid(*p)[0] and world.is_valid(*q)[0]
            if ok:
                break
        try:
            ref = plan(p, q, map=world, limits=LIMITS, time_budget=BUDGET)
        except NoPathFound:
            failed += 1
            continue
        planned += 1
        cusped += bool(ref.cusps)
        poses = ref.path_poses(CHECK_STEP)
        worst = min(worst, footprint_clear(world, poses))
        assert worst >= 0.0, f"plan {k} from {p} to {q} comes {-worst:.4f} m too close"
        end = ref.sample(ref.duration)
        assert (end.x, end.y) == (q[0], q[1])
    assert planned >= 0.95 * N_PLANS, (planned, failed)
    assert cusped > 0  # the sample includes manoeuvres
