"""Local planning maps (planner.around, planner.maps.local): a plan around other carts' keepouts is made on
the neighbourhood of its start and goal, grown as the search needs, not on a map that spans every cart.

The map sizes are asserted, never the wall time (bench/localmap.py times it).
"""

from __future__ import annotations

import numpy as np
import pytest

from planner.api import plan
from planner.around import WindowOutcome, plan_around
from planner.errors import NoPathFound, PlannerError
from planner.limits import Limits
from planner.maps.local import LOCAL_MARGIN, Corridor, corridor, crop, window_circles, window_map, windows
from planner.maps.map import Map, map_from_dict
from planner.maps.obstacles import keepout_circles, obstacle_map
from service.planning import PlanRequest, plan_job
from traffic.keepouts import Keepout

pytestmark = pytest.mark.unit

START = (0.0, 0.0, 0.0)
GOAL = (5.0, 1.0, 0.0)
#: [s] the search budget: ample (a search ends when it finds its path), so no window fails for want of a CPU
BUDGET = 8.0
#: [m] clearance of a keepout (a map circle of 0.3 m for the default 0.25 m footprint and 0.05 m margin).
CLEARANCE = 0.6
FAR = Keepout(70.0, 0.0, CLEARANCE, "far")  # an idle cart 70 m away


def plan_fn(start, goal):
    def fn(world, budget):
        return plan(start, goal, map=world, time_budget=budget)

    return fn


def wall(x: float, y0: float, y1: float) -> list[Keepout]:
    """Keepouts every 0.3 m from (x, y0) to (x, y1): a wall no footprint passes (circles of 0.3 m)."""
    return [Keepout(x, float(y), CLEARANCE, f"w{i}") for i, y in enumerate(np.arange(y0, y1 + 1e-9, 0.3))]


def free_on(world: Map | None, ref) -> bool:
    """Whether the footprint is valid on ``world`` (None: free space) at every centimetre of the path."""
    if world is None:
        return True
    p = ref.path_poses(0.01)
    return bool(world.is_valid(p[:, 0], p[:, 1], p[:, 2]).all())


def test_an_idle_cart_70_m_away_leaves_a_free_space_goal_on_free_space():
    local = plan_around(plan_fn(START, GOAL), None, [FAR], START, GOAL, BUDGET)
    assert local.map is None and local.circles == 0  # planned as with no cart at all
    assert [a.outcome for a in local.attempts] == [WindowOutcome.PLANNED]
    x0, y0, x1, y1 = local.window
    assert x1 - x0 <= GOAL[0] + 2 * LOCAL_MARGIN + 1e-9 and y1 - y0 <= GOAL[1] + 2 * LOCAL_MARGIN + 1e-9
    alone = plan(START, GOAL, time_budget=BUDGET)
    assert local.reference.length == pytest.approx(alone.length)
    # positive control: the map of every cart, as a replan built it before, spans 70 m
    everything = obstacle_map(None, [FAR], (START, GOAL), keep_free=(START, GOAL))
    assert everything.bounds[2] - everything.bounds[0] > 70.0 and len(everything.circles) == 1


def test_the_service_plan_job_plans_a_far_cart_on_a_local_map():
    far = ((FAR.x, FAR.y, FAR.clearance),)
    req = PlanRequest(START, GOAL, None, Limits(), None, BUDGET, keepouts=far)
    out = plan_job(req)
    assert out["ok"], out
    pm = out["planning_map"]
    assert pm["circles"] == 0 and not pm["floor"]
    assert pm["window"][2] - pm["window"][0] < 10.0  # not the 74 m of a map spanning the cart
    # positive control: a cart on the way is in the map the path is planned on
    near = ((2.5, 0.5, CLEARANCE),)
    out = plan_job(PlanRequest(START, GOAL, None, req.limits, None, BUDGET, keepouts=near + far))
    assert out["ok"], out
    assert out["planning_map"]["circles"] == 1 and out["planning_map"]["window"][2] < 10.0


def test_carts_across_a_floor_too_large_for_one_map_leave_the_plan_local():
    # carts 70 m apart each way: a map spanning them has 3700 x 3700 cells, beyond the 9e6 cap
    keep = ((70.0, 70.0, CLEARANCE), (-1.0, 70.0, CLEARANCE), (2.5, 0.5, CLEARANCE))
    out = plan_job(PlanRequest(START, GOAL, None, Limits(), None, BUDGET, keepouts=keep))
    assert out["ok"], out
    assert out["planning_map"]["circles"] == 1 and not out["planning_map"]["floor"]
    # positive control: the map of every cart is refused
    with pytest.raises(PlannerError):
        obstacle_map(None, [Keepout(x, y, c, "") for x, y, c in keep], (START, GOAL))


def test_a_blocked_corridor_grows_the_window_to_the_detour():
    goal = (6.0, 0.0, 0.0)
    keep = wall(3.0, -5.0, 5.0) + [FAR, Keepout(40.0, 10.0, CLEARANCE, "far2")]
    local = plan_around(plan_fn(START, goal), None, keep, START, goal, BUDGET)
    outcomes = [a.outcome for a in local.attempts]
    # the 2 m and 4 m windows are cut by the wall; the 8 m one holds the way round its end
    assert outcomes == [WindowOutcome.NO_CONNECTION, WindowOutcome.NO_CONNECTION, WindowOutcome.PLANNED]
    assert not local.attempts[-1].floor and local.circles == len(wall(3.0, -5.0, 5.0))
    assert local.map.bounds[2] < 20.0 and local.map.bounds[3] < 10.0  # the far carts stay out of it
    ref = local.reference
    assert float(np.abs(ref.path_poses(0.05)[:, 1]).max()) > 5.0  # round the wall's end
    everything = obstacle_map(None, keep, (START, goal), keep_free=(START, goal))
    assert free_on(everything, ref)  # valid on the map of every cart
    # positive control: the first window's map has no way through (not just a heuristic's word)
    first = local.attempts[0].window
    small = window_map(None, window_circles(keepout_circles(None, keep), first), first, 0.02)
    with pytest.raises(NoPathFound):
        plan(START, goal, map=small, time_budget=0.3)


@pytest.mark.parametrize("source", ["vector", "grid"])
def test_a_goal_on_a_map_keeps_to_its_obstacles_and_bounds(source):
    # a 60 x 8 m floor; a shelf (polygon) and a row of carts between the start and the goal, a cart far off
    world = map_from_dict({
        "bounds": [-1.0, -4.0, 59.0, 4.0],
        "obstacles": [{"polygon": [[2.6, -4.0], [3.4, -4.0], [3.4, -1.0], [2.6, -1.0]]}],
    })
    if source == "grid":  # the same cells as a ROS map's occupancy grid
        world = Map(bounds=world.bounds, occupied=world.occupied, resolution=world.resolution, source="grid")
    goal = (6.0, 0.0, 0.0)
    keep = wall(3.0, -1.0, 2.6) + [Keepout(50.0, 0.0, CLEARANCE, "far")]
    local = plan_around(plan_fn(START, goal), world, keep, START, goal, BUDGET)
    assert not local.attempts[-1].floor and local.circles == len(wall(3.0, -1.0, 2.6))
    b = local.map.bounds
    assert b[0] >= world.bounds[0] and b[1] >= world.bounds[1] and b[3] <= world.bounds[3]
    assert b[2] < 20.0  # a window, not the 60 m floor
    assert len(local.map.polygons) == (1 if source == "vector" else 0) and local.map.source == source
    everything = obstacle_map(world, keep, (START, goal), keep_free=(START, goal))
    assert free_on(everything, local.reference)  # the shelf, the carts, the floor's edge
    assert float(local.reference.path_poses(0.05)[:, 1].max()) > 2.6  # between the carts and the wall


def test_a_crop_is_the_maps_own_cells():
    rng = np.random.default_rng(4)
    occ = rng.random((200, 300)) < 0.05
    world = Map(bounds=(1.0, -2.0, 7.0, 2.0), occupied=occ, resolution=0.02, source="grid")
    part = crop(world, (2.013, -1.0, 4.5, 1.99))
    i0, j0 = round((part.bounds[0] - 1.0) / 0.02), round((part.bounds[1] + 2.0) / 0.02)
    ny, nx = part.occupied.shape
    assert np.array_equal(part.occupied, occ[j0:j0 + ny, i0:i0 + nx])
    assert part.bounds[0] <= 2.013 and part.bounds[2] >= 4.5 and part.bounds[3] >= 1.99
    whole = crop(world, (-5.0, -5.0, 20.0, 20.0))
    assert whole.bounds == world.bounds and np.array_equal(whole.occupied, occ)


def test_windows_grow_to_the_whole_floor():
    boxes = windows((START, (5.0, 1.0)), (-10.0, -10.0, 40.0, 12.0))
    assert boxes[0] == (-2.0, -2.0, 7.0, 3.0)
    assert boxes[1] == (-4.0, -4.0, 9.0, 5.0)
    assert boxes[-1] == (-10.0, -10.0, 40.0, 12.0)
    margins = [b[2] - 5.0 for b in boxes[:-1]]
    assert margins == [2.0 * 2**k for k in range(len(margins))]


@pytest.mark.parametrize("extent", [(-8.266, -5.096, 0.084, 2.34), (-0.939, -8.467, 9.66, 6.283),
                                    (-5.525, -3.209, 1.925, 7.553)])
def test_windows_on_a_grid_end_on_a_floor_whose_edge_the_grid_misses_by_a_rounding(extent):
    """Floors whose far edge a grid of 0.05 m from their corner reaches only within a rounding: the windows
    still end with the floor itself (they grew without end, one box a step, until memory ran out)."""
    lo, hi = extent[:2], extent[2:]
    x = extent[0] + 0.05 * np.ceil((hi[0] - lo[0]) / 0.05)
    y = extent[1] + 0.05 * np.ceil((hi[1] - lo[1]) / 0.05)
    assert (x, y) != (hi[0], hi[1])  # positive control: the grid's last line is not the floor's edge
    boxes = windows(((lo[0] + 1.0, lo[1] + 1.0), (lo[0] + 2.0, lo[1] + 1.5)), extent, resolution=0.05)
    assert len(boxes) < 10 and boxes[-1] == extent
    for b in boxes:
        assert extent[0] <= b[0] < b[2] <= extent[2] and extent[1] <= b[1] < b[3] <= extent[3]


def test_corridor_tells_a_cut_window_from_a_joined_one_and_a_closed_goal():
    keep = keepout_circles(None, wall(3.0, -5.0, 5.0))
    floor = (-2.0, -7.0, 42.0, 12.0)
    goal = (6.0, 0.0, 0.0)

    def joins(box, circles=keep, g=goal):
        return corridor(window_map(None, window_circles(circles, box), box, 0.02), START, g, floor)

    assert joins((-2.0, -2.0, 8.0, 2.0)) is Corridor.CUT  # the wall spans the window: a larger one may pass
    assert joins((-2.0, -7.0, 8.0, 7.0)) is Corridor.JOINED  # round the wall's ends
    ring = keepout_circles(None, [
        Keepout(goal[0] + 1.1 * np.cos(t), goal[1] + 1.1 * np.sin(t), CLEARANCE, "ring")
        for t in np.linspace(0.0, 2 * np.pi, 12, endpoint=False)
    ])
    assert joins((-2.0, -3.0, 9.0, 3.0), ring) is Corridor.GOAL_CLOSED
    assert joins((-2.0, -3.0, 9.0, 3.0), ring, (6.0, 2.5, 0.0)) is Corridor.JOINED  # outside the ring
    # a window whose edge cuts the ring leaves the goal's region open beyond it
    assert joins((-2.0, -3.0, 6.5, 3.0), ring) is Corridor.CUT
    with pytest.raises(NoPathFound, match="goal is closed in"):
        plan_around(plan_fn(START, goal), None, [FAR] + [
            Keepout(goal[0] + 1.1 * np.cos(t), goal[1] + 1.1 * np.sin(t), CLEARANCE, "ring")
            for t in np.linspace(0.0, 2 * np.pi, 12, endpoint=False)
        ], START, goal, BUDGET)


def _random_floor(seed: int):
    """A 10 x 10 m floor (free space or a map with two shelves), 4-14 idle carts, one of them sometimes
    ringed by carts at its goal; the start and goal valid on the floor."""
    rng = np.random.default_rng(seed)
    world = None
    if seed % 2:
        world = map_from_dict({
            "bounds": [-1.0, -1.0, 11.0, 11.0],
            "obstacles": [
                {"polygon": [[3.0, 2.0], [3.5, 2.0], [3.5, 8.0], [3.0, 8.0]]},
                {"polygon": [[6.5, 0.0], [7.0, 0.0], [7.0, 6.0], [6.5, 6.0]]},
            ],
        })
    while True:
        start = (*rng.uniform(0.0, 10.0, 2), rng.uniform(-np.pi, np.pi))
        goal = (*rng.uniform(0.0, 10.0, 2), rng.uniform(-np.pi, np.pi))
        if world is None or (world.is_valid(*start)[0] and world.is_valid(*goal)[0]):
            break
    keep = [Keepout(*rng.uniform(0.0, 10.0, 2), CLEARANCE, f"c{i}") for i in range(int(rng.integers(4, 15)))]
    if seed % 3 == 0:  # the goal ringed by carts: no way in
        a = np.linspace(0.0, 2 * np.pi, 12, endpoint=False)
        keep += [Keepout(goal[0] + 1.1 * np.cos(t), goal[1] + 1.1 * np.sin(t), CLEARANCE, "ring") for t in a]
    keep.append(Keepout(*rng.uniform(15.0, 20.0, 2), CLEARANCE, "far"))
    return world, start, goal, keep


def _outcome(fn, *args, **kwargs):
    """``fn(*args, **kwargs)``, or the code of the planner error it raises."""
    try:
        return fn(*args, **kwargs)
    except PlannerError as exc:
        return exc.code


def test_local_maps_agree_with_the_map_of_every_cart_on_random_floors():
    budget = 1.0  # [s] for both (a ringed goal costs the map of every cart this much)
    agree = []
    for seed in range(12):
        world, start, goal, keep = _random_floor(seed)
        everything = obstacle_map(world, keep, (start, goal), keep_free=(start, goal))
        old = _outcome(plan, start, goal, map=everything, time_budget=budget)
        new = _outcome(plan_around, plan_fn(start, goal), world, keep, start, goal, budget)
        old_ok, new_ok = not isinstance(old, str), not isinstance(new, str)
        assert old_ok == new_ok, (seed, old, new)
        if new_ok:
            assert free_on(everything, new.reference), seed
        else:
            assert new == old, seed
        agree.append(new_ok)
    assert any(agree) and not all(agree)  # both answers occur (a positive control of the comparison)
