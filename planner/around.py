"""Planning around extra circle obstacles (other carts' keepouts) on a local map, grown as the search needs.

:func:`plan_around` offers the search the windows of :func:`planner.maps.local.windows`, smallest first:
the start and goal's box widened by :data:`~planner.maps.local.LOCAL_MARGIN` (2 m), then twice that, and
so on, the last one the whole floor (a map's bounds; in free space the box of the poses and every
circle, widened by the free-space pad: the map every plan was made on before).  For each window:

1. when no circle reaches it, the path planned on the floor as it is (free space, or the loaded map:
   nothing rebuilt) is taken if its footprint stays inside the window (``LEFT_WINDOW`` when it does not);
2. else its map is built (:func:`planner.maps.local.window_map`: the floor's cells there and the circles
   that reach it, walled at its edges) and :func:`planner.maps.local.corridor` labels its free regions:
   a start and goal in one region are searched; apart, the window grows without a search
   (``NO_CONNECTION``), unless the start's or the goal's region is closed in within the window, when no
   window can join them and :class:`~planner.errors.NoPathFound` is raised at once;
3. a search that finds no path there (``NO_PATH``) passes to the next window.

A path found on a window is valid on the whole floor (:mod:`planner.maps.local`).  The searches on the
windows together get at most :data:`LOCAL_SHARE` of the time budget, one at most :data:`WINDOW_SHARE`; a
window whose grid would exceed the map cell cap (``TOO_LARGE``) or a budget spent passes straight to the
whole floor, which is always searched last, on the very map built before local maps existed, with what
remains of the budget (at least ``1 - LOCAL_SHARE`` of it).  The budget is the searches' (the time inside
``plan_fn``), as before: building a map is bounded by the map limits, not by it.  Only ``NoPathFound``
grows the window: the other planner errors (a pose in collision, a reference too long) are the whole
floor's too, and raised.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from planner.errors import NoPathFound
from planner.maps.footprint import Footprint
from planner.maps.limits import MapLimits
from planner.maps.local import (
    GROWTH,
    INSIDE_STEP,
    LOCAL_MARGIN,
    Box,
    Corridor,
    corridor,
    floor_extent,
    stays_inside,
    window_cells,
    window_circles,
    window_map,
    windows,
)
from planner.maps.map import DEFAULT_RESOLUTION, Map
from planner.maps.obstacles import FREE_SPACE_PAD, CircleSource, keepout_circles, obstacle_map

#: [-] most of the time budget the searches on local windows take together (the whole floor gets the rest).
LOCAL_SHARE = 0.5
#: [-] most of the time budget one local window's search takes.
WINDOW_SHARE = 0.25
#: [s] a local search is not started with less than this.
MIN_WINDOW_BUDGET = 0.02

#: ``plan_fn(map, time_budget) -> reference``: the search and timing on one map (None: free space) within
#: ``time_budget`` [s]; raises :class:`~planner.errors.NoPathFound` when it finds no path there.
PlanFn = Callable[[Map | None, float], Any]


class WindowOutcome(StrEnum):
    """What became of one window of :func:`plan_around`."""

    PLANNED = "planned"  # the path was found on this window
    LEFT_WINDOW = "left_window"  # no circle reaches it, but the floor's own path leaves it
    NO_CONNECTION = "no_connection"  # no free region of its map joins the start and the goal: not searched
    NO_PATH = "no_path"  # searched: no path found there
    TOO_LARGE = "too_large"  # its grid would exceed the map cell cap: on to the whole floor
    OUT_OF_TIME = "out_of_time"  # the local share of the budget is spent: on to the whole floor


@dataclass(frozen=True)
class Attempt:
    """One window offered to the search."""

    window: Box  # [m] (xmin, ymin, xmax, ymax)
    circles: int  # [-] circles drawn into its map (0: the floor as it is)
    outcome: WindowOutcome
    floor: bool = False  # True: the whole floor


@dataclass(frozen=True)
class LocalPlan:
    """The outcome of :func:`plan_around`: the reference, the map it was planned on, the windows tried."""

    reference: Any  # what ``plan_fn`` returned
    map: Map | None  # the map it was planned on (None: free space)
    attempts: tuple[Attempt, ...]  # in order; the last one PLANNED

    @property
    def window(self) -> Box:
        """[m] the window the path was found on."""
        return self.attempts[-1].window

    @property
    def circles(self) -> int:
        """[-] circle obstacles in the map the path was found on."""
        return self.attempts[-1].circles

    def summary(self) -> dict[str, Any]:
        """Plain values: the window [m], its circles, the windows tried, the outcomes, whether it was the
        whole floor, whether the path was planned in free space (no map at all)."""
        return {
            "window": [float(v) for v in self.window],
            "circles": int(self.circles),
            "windows": len(self.attempts),
            "outcomes": [a.outcome.value for a in self.attempts],
            "floor": bool(self.attempts[-1].floor),
            "free_space": self.map is None,
        }


def _inside(world: Map | None, pose) -> bool:
    return world is None or bool(world.in_bounds(float(pose[0]), float(pose[1])))


def _joins(local: Map, points: Sequence, extent) -> Corridor | int:
    """Whether the window's map ``local`` joins each of ``points`` to the next: JOINED, CUT, the start or
    the goal closed in, or the index of a via closed in (an int)."""
    out = Corridor.JOINED
    last = len(points) - 2
    for k, (p, q) in enumerate(zip(points[:-1], points[1:], strict=True)):
        joins = corridor(local, p, q, extent)
        if joins is Corridor.START_CLOSED:
            return Corridor.START_CLOSED if k == 0 else k - 1
        if joins is Corridor.GOAL_CLOSED:
            return Corridor.GOAL_CLOSED if k == last else k
        if joins is Corridor.CUT:
            out = Corridor.CUT
    return out


def plan_around(
    plan_fn: PlanFn,
    world: Map | None,
    keepouts: Sequence[CircleSource],
    start,
    goal,
    time_budget: float,
    keep_free: Sequence | None = None,
    margin: float = LOCAL_MARGIN,
    growth: float = GROWTH,
    pad: float = FREE_SPACE_PAD,
    resolution: float = DEFAULT_RESOLUTION,
    map_limits: MapLimits | None = None,
    via: Sequence = (),
) -> LocalPlan:
    """Plan from ``start`` to ``goal`` around ``keepouts`` on the smallest window that holds a path.

    Parameters
    ----------
    plan_fn : callable
        ``plan_fn(map, time_budget) -> reference`` (:data:`PlanFn`); the reference has ``path_poses(step)``.
    world : Map or None
        The floor's map (None: free space).
    keepouts : sequence
        Objects with ``obstacle_circle(footprint) -> (x, y, r)`` [m] (:mod:`planner.maps.obstacles`).
    start, goal : tuple of float
        (x [m], y [m], theta [rad]).
    time_budget : float
        [s] the whole plan's search budget, shared as the module docstring says.
    keep_free : sequence of poses, optional
        Poses the circles must not put in collision (default: the start and the goal).
    margin, growth : float
        [m] the first window's margin, [-] the factor between windows (:func:`planner.maps.local.windows`).
    pad, resolution : float
        [m] the free-space floor's pad and grid (as :func:`planner.maps.obstacles.obstacle_map`).
    map_limits : MapLimits, optional
        The cell cap of a window's grid (default :class:`MapLimits`).
    via : sequence of (x [m], y [m], ...), optional
        The poses a through-pose goal passes between ``start`` and ``goal``: every window holds them, the
        circles keep them free, and a window must join each to the next.

    Returns
    -------
    LocalPlan

    Raises
    ------
    PlannerError
        What ``plan_fn`` raises on the whole floor (``NoPathFound`` when no window held a path).
    """
    points = (start, *via, goal)
    keep_free = points if keep_free is None else keep_free
    circles = keepout_circles(world, keepouts, resolution, keep_free)
    extent = floor_extent(world, points, circles, pad)
    if not circles:
        only = Attempt(extent, 0, WindowOutcome.PLANNED, True)
        return LocalPlan(plan_fn(world, time_budget), world, (only,))
    fp = world.footprint if world is not None else Footprint()
    cap = (map_limits or MapLimits()).max_cells
    inside = all(_inside(world, p) for p in points)
    res = resolution if world is None else world.resolution
    boxes = windows(points, extent, margin, growth, res) if inside else [extent]
    attempts: list[Attempt] = []
    bare: Any = None  # the path on the floor as it is, once planned (False: none found)
    spent = [0.0]  # [s] searched on windows so far (building their maps is not the search's budget)

    def budget() -> float:
        return min(WINDOW_SHARE * time_budget, LOCAL_SHARE * time_budget - spent[0])

    def search(m: Map | None, b: float) -> Any:
        t0 = time.perf_counter()
        try:
            return plan_fn(m, b)
        finally:
            spent[0] += time.perf_counter() - t0

    for box in boxes[:-1]:
        near = window_circles(circles, box)
        if not near:
            if bare is None and budget() >= MIN_WINDOW_BUDGET:
                try:
                    bare = search(world, budget())
                except NoPathFound:
                    bare = False
            if bare is not None and bare is not False and stays_inside(bare.path_poses(INSIDE_STEP), fp, box):
                attempts.append(Attempt(box, 0, WindowOutcome.PLANNED))
                return LocalPlan(bare, world, tuple(attempts))
            missed = WindowOutcome.OUT_OF_TIME if bare is None else WindowOutcome.NO_PATH if bare is False \
                else WindowOutcome.LEFT_WINDOW
            attempts.append(Attempt(box, 0, missed))
            continue
        if window_cells(world, box, resolution) > cap:
            attempts.append(Attempt(box, len(near), WindowOutcome.TOO_LARGE))
            break
        local = window_map(world, near, box, resolution, fp)
        joins = _joins(local, points, extent)
        if joins in (Corridor.START_CLOSED, Corridor.GOAL_CLOSED):
            which = "start" if joins is Corridor.START_CLOSED else "goal"
            raise NoPathFound(f"no path: the {which} is closed in by obstacles and other carts")
        if isinstance(joins, int):
            raise NoPathFound(f"no path: via {joins} is closed in by obstacles and other carts",
                              field=f"via.{joins}")
        if joins is Corridor.CUT:
            attempts.append(Attempt(box, len(near), WindowOutcome.NO_CONNECTION))
            continue
        left = budget()
        if left < MIN_WINDOW_BUDGET:
            attempts.append(Attempt(box, len(near), WindowOutcome.OUT_OF_TIME))
            break
        try:
            ref = search(local, left)
        except NoPathFound:
            attempts.append(Attempt(box, len(near), WindowOutcome.NO_PATH))
            continue
        attempts.append(Attempt(box, len(near), WindowOutcome.PLANNED))
        return LocalPlan(ref, local, tuple(attempts))
    if world is None and inside and window_cells(None, extent, resolution) > cap:
        raise NoPathFound(
            f"no path found near the start and goal, and a map of every cart would exceed {cap} cells"
        )
    whole = obstacle_map(world, keepouts, points, pad, resolution, keep_free)
    ref = plan_fn(whole, max(time_budget - spent[0], (1.0 - LOCAL_SHARE) * time_budget))
    n = len(whole.circles) - (len(world.circles) if world is not None else 0) if whole is not None else 0
    attempts.append(Attempt(extent, n, WindowOutcome.PLANNED, True))
    return LocalPlan(ref, whole, tuple(attempts))

