"""Local planning maps: the part of a floor a path between two poses can use, with the circles that reach it.

A plan around other carts (circle obstacles, :mod:`planner.maps.obstacles`) needs only the neighbourhood
of its start and goal, not every cart on the floor: a map spanning them all costs its whole grid (the
raster, the clearance field, the heuristic grid) for a path that uses a corner of it.  Here:

- :func:`windows` is the sequence of boxes a search is offered: the box around the start and the goal
  widened by :data:`LOCAL_MARGIN`, then by twice that, and so on (:data:`GROWTH`), each clipped to the
  whole floor, the last one the whole floor itself (:func:`floor_extent`);
- :func:`window_circles` keeps the circles that reach a window (within :data:`WINDOW_SLACK` of it);
- :func:`window_map` is the map of one window: a free-space window gets a grid of its own, a map's window
  is a crop of its cells (aligned with them, so each cell is the map's own), and the circles that reach
  the window are rasterised into it.

Outside its bounds a map is occupied, so a window's map is the floor walled at the window's edges: a path
valid on it is valid on the whole floor (every obstacle that reaches the window is in it, and any other
one lies beyond the wall).  :func:`stays_inside` tells when a path planned without the window's map
(free space, or the floor's own map when no circle reaches the window) keeps out of the circles anyway.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from enum import StrEnum

import numpy as np
from scipy import ndimage

from planner.maps import raster
from planner.maps.footprint import Footprint
from planner.maps.map import Map

Box = tuple[float, float, float, float]  # (xmin, ymin, xmax, ymax) [m]
Circle = tuple[float, float, float]  # (x [m], y [m], r [m])

#: [m] the first window: the start and goal's box widened by this on every side (room for the turns of a
#: Reeds-Shepp path of the default 0.5 m radius and a footprint, as the free-space map's pad).
LOCAL_MARGIN = 2.0
#: [-] each window's margin is this many times the one before.
GROWTH = 2.0
#: [m] a circle within this of a window is drawn into its map; a path kept inside the window
#: (:func:`stays_inside`) therefore clears every circle left out, with this to spare between samples.
WINDOW_SLACK = 0.1
#: [-] a window's side within this many cells of a whole number of cells has that many cells (rounding).
ROUNDING = 1e-6
#: [m] cell of :func:`corridor`'s grid (the lattice search's heuristic cell).
CORRIDOR_CELL = 0.15
#: [m] arc-length step of :func:`stays_inside` (well under :data:`WINDOW_SLACK`).
INSIDE_STEP = 0.02


def floor_extent(world: Map | None, points: Sequence, circles: Sequence[Circle], pad: float) -> Box:
    """The whole floor: a map's bounds, or in free space the box around ``points`` (x [m], y [m], ...)
    and the circles' centres widened by ``pad`` [m] (the map a plan around every circle needs)."""
    if world is not None:
        return tuple(float(b) for b in world.bounds)
    xs = [float(p[0]) for p in points] + [float(c[0]) for c in circles]
    ys = [float(p[1]) for p in points] + [float(c[1]) for c in circles]
    return (min(xs) - pad, min(ys) - pad, max(xs) + pad, max(ys) + pad)


def _covers(a: Box, b: Box) -> bool:
    """Whether box ``a`` contains box ``b``."""
    return a[0] <= b[0] and a[1] <= b[1] and a[2] >= b[2] and a[3] >= b[3]


def _snap(box: Box, extent: Box, res: float) -> Box:
    """``box`` widened to the cells of a grid of ``res`` [m] from ``extent``'s corner, clipped to it; an edge
    that reaches one of ``extent``'s is that edge exactly (the grid's last line may fall a rounding short of
    it, and a window that never covers the floor would grow without end)."""
    x0, y0 = extent[0], extent[1]

    def lo(v: float, origin: float, edge: float) -> float:
        return edge if v <= edge else max(origin + math.floor((v - origin) / res + ROUNDING) * res, edge)

    def hi(v: float, origin: float, edge: float) -> float:
        return edge if v >= edge else min(origin + math.ceil((v - origin) / res - ROUNDING) * res, edge)

    return (lo(box[0], x0, extent[0]), lo(box[1], y0, extent[1]), hi(box[2], x0, extent[2]),
            hi(box[3], y0, extent[3]))


def windows(
    points: Sequence,
    extent: Box,
    margin: float = LOCAL_MARGIN,
    growth: float = GROWTH,
    resolution: float | None = None,
) -> list[Box]:
    """The boxes a search around ``points`` is offered, smallest first, the last one ``extent`` itself.

    Parameters
    ----------
    points : sequence of poses
        (x [m], y [m], ...): the start and the goal.
    extent : tuple of float
        [m] the whole floor (:func:`floor_extent`).
    margin : float
        [m] the first window's margin around the points' box (> 0).
    growth : float
        [-] the factor between consecutive margins (> 1).
    resolution : float, optional
        [m] when given, each window is widened to whole cells of the grid of this resolution from
        ``extent``'s corner (the whole floor's map's grid: a window's cells are then the floor's own).

    Returns
    -------
    list of (xmin, ymin, xmax, ymax)
        [m] each clipped to ``extent``; a window that would cover ``extent`` is ``extent``.
    """
    if not (margin > 0.0 and growth > 1.0):
        raise ValueError(f"windows need margin > 0 and growth > 1, got {margin!r}, {growth!r}")
    xs = [float(p[0]) for p in points]
    ys = [float(p[1]) for p in points]
    out: list[Box] = []
    m = float(margin)
    while True:
        box = (
            max(min(xs) - m, extent[0]),
            max(min(ys) - m, extent[1]),
            min(max(xs) + m, extent[2]),
            min(max(ys) + m, extent[3]),
        )
        if resolution is not None:
            box = _snap(box, extent, resolution)
        if _covers(box, extent) or box[2] <= box[0] or box[3] <= box[1]:
            out.append(tuple(extent))
            return out
        out.append(box)
        m *= growth


def window_circles(circles: Sequence[Circle], window: Box, slack: float = WINDOW_SLACK) -> list[Circle]:
    """The circles (x, y, r) [m] whose disc comes within ``slack`` [m] of the box ``window``."""
    out = []
    for c in circles:
        dx = max(window[0] - c[0], 0.0, c[0] - window[2])
        dy = max(window[1] - c[1], 0.0, c[1] - window[3])
        if math.hypot(dx, dy) <= c[2] + slack:
            out.append(tuple(c))
    return out


def _cells_of(world: Map, window: Box) -> tuple[Box, np.ndarray]:
    """The bounds [m] and a copy of the occupied cells of ``world`` that cover ``window`` [m]."""
    res = world.resolution
    ny, nx = world.occupied.shape
    x0, y0 = world.bounds[0], world.bounds[1]
    i0 = min(max(math.floor((window[0] - x0) / res + ROUNDING), 0), nx - 1)
    j0 = min(max(math.floor((window[1] - y0) / res + ROUNDING), 0), ny - 1)
    i1 = max(min(math.ceil((window[2] - x0) / res - ROUNDING), nx), i0 + 1)
    j1 = max(min(math.ceil((window[3] - y0) / res - ROUNDING), ny), j0 + 1)
    bounds = (
        x0 + i0 * res,
        y0 + j0 * res,
        world.bounds[2] if i1 == nx else x0 + i1 * res,
        world.bounds[3] if j1 == ny else y0 + j1 * res,
    )
    return bounds, np.array(world.occupied[j0:j1, i0:i1], dtype=bool)


def _polygons_in(polygons: Sequence[np.ndarray], box: Box) -> list[np.ndarray]:
    """The polygons (k, 2) [m] whose bounding box meets ``box`` [m]."""
    out = []
    for p in polygons:
        lo, hi = p.min(axis=0), p.max(axis=0)
        if lo[0] <= box[2] and hi[0] >= box[0] and lo[1] <= box[3] and hi[1] >= box[1]:
            out.append(p)
    return out


def crop(world: Map, window: Box) -> Map:
    """The cells of ``world`` that cover ``window`` [m], as a map of their own (the same cells, the same
    footprint; the polygons and circles kept for plots are the ones whose box meets the window)."""
    return window_map(world, (), window, world.resolution)


def window_map(
    world: Map | None,
    circles: Sequence[Circle],
    window: Box,
    resolution: float,
    footprint: Footprint | None = None,
) -> Map:
    """The planning map of ``window`` [m]: the floor's cells there (a crop of ``world``, :func:`crop`; free
    space when ``world`` is None, a grid of ``resolution`` [m] and ``footprint``) with ``circles``
    (x, y, r) [m] rasterised in (pass the ones that reach the window, :func:`window_circles`)."""
    if world is None:
        bounds = tuple(window)
        occ = np.zeros((_cells(window[3] - window[1], resolution), _cells(window[2] - window[0], resolution)),
                       dtype=bool)
        res, fp, polygons, kept, source = resolution, footprint or Footprint(), [], [], "vector"
    else:
        bounds, occ = _cells_of(world, window)
        res, fp, source = world.resolution, world.footprint, world.source
        polygons, kept = _polygons_in(world.polygons, bounds), window_circles(world.circles, bounds, 0.0)
    touch = res / math.sqrt(2.0)
    for cx, cy, r in circles:
        raster.fill_circle(occ, bounds[0], bounds[1], res, cx, cy, r, touch)
    return Map(bounds=bounds, occupied=occ, resolution=res, footprint=fp, polygons=polygons,
               circles=kept + [tuple(c) for c in circles], source=source)


def window_cells(world: Map | None, window: Box, resolution: float) -> int:
    """[-] cells of :func:`window_map`'s grid over ``window`` [m] (checked against the map limits before
    it is built)."""
    res = resolution if world is None else world.resolution
    return (_cells(window[2] - window[0], res) + 1) * (_cells(window[3] - window[1], res) + 1)


def _cells(length: float, res: float) -> int:
    """[-] cells of ``res`` [m] over ``length`` [m] (a length of whole cells up to rounding is that many)."""
    return max(1, math.ceil(length / res - ROUNDING))


def stays_inside(poses: np.ndarray, footprint: Footprint, window: Box) -> bool:
    """Whether the footprint at every pose (n, 3) [m, m, rad] lies inside ``window`` [m], margin included.

    Sampled every :data:`INSIDE_STEP` of arc length, a path that passes keeps its footprint within
    :data:`WINDOW_SLACK` of the window between the samples, so it clears every circle
    :func:`window_circles` left out.
    """
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    offsets, r_c = footprint.circles()
    reach = r_c + footprint.margin
    cx = poses[:, 0:1] + np.cos(poses[:, 2:3]) * offsets[None, :]
    cy = poses[:, 1:2] + np.sin(poses[:, 2:3]) * offsets[None, :]
    return bool(
        np.all(cx - reach >= window[0]) and np.all(cy - reach >= window[1])
        and np.all(cx + reach <= window[2]) and np.all(cy + reach <= window[3])
    )


class Corridor(StrEnum):
    """Whether a window's map can join a start and a goal (:func:`corridor`)."""

    JOINED = "joined"  # one free region holds both: a path may exist, the search tells
    CUT = "cut"  # apart, but each region reaches an edge a larger window moves: growing may join them
    START_CLOSED = "start_closed"  # the start's region is closed in within the window: no window joins them
    GOAL_CLOSED = "goal_closed"  # the goal's, likewise


def corridor(world: Map, start, goal, floor: Box, cell: float = CORRIDOR_CELL) -> Corridor:
    """Whether the map ``world`` of a window can hold a path from ``start`` to ``goal`` (x [m], y [m], ...).

    Cells of ``cell`` [m] are blocked where no heading of the footprint can be valid anywhere in them by the
    map's own check (clearance at the cell's centre below what the covering circle nearest M needs, less
    the cell's half diagonal and the clearance field's own slack of a map cell's diagonal), and free
    regions are 8-connected: a path's mid-axle point only crosses free cells.  A region that comes within
    the footprint's reach, two map cells' diagonals and two cells of an edge of the window that is not one
    of ``floor``'s edges [m] may go on beyond it (the edge's wall, not an obstacle, may be what blocks it
    there); a region that does not is closed in by obstacles every larger window holds too (its cells are
    the floor's own: :func:`windows` with the floor's resolution, or :func:`crop`).
    """
    offsets, radius = world.footprint.circles()
    need = radius + world.footprint.margin - float(np.min(np.abs(offsets)))
    x0, y0, x1, y1 = world.bounds
    nx, ny = _cells(x1 - x0, cell), _cells(y1 - y0, cell)
    xs = x0 + (np.arange(nx) + 0.5) * cell
    ys = y0 + (np.arange(ny) + 0.5) * cell
    gx, gy = np.meshgrid(xs, ys)
    slack = cell / math.sqrt(2.0) + math.sqrt(2.0) * world.resolution
    free = world.clearance_at(gx, gy) >= need - slack
    labels, _ = ndimage.label(free, structure=np.ones((3, 3), dtype=bool))

    def region(p) -> int:
        i = min(max(int((float(p[0]) - x0) / cell), 0), nx - 1)
        j = min(max(int((float(p[1]) - y0) / cell), 0), ny - 1)
        return int(labels[j, i])

    a, b = region(start), region(goal)
    if a and a == b:
        return Corridor.JOINED
    # beyond the footprint's reach and the clearance field's slack, a wall does not change a cell's state
    band = radius + world.footprint.margin + 2.0 * math.sqrt(2.0) * world.resolution + 2.0 * cell
    near = np.zeros_like(free)
    if x0 > floor[0]:
        near |= gx < x0 + band
    if y0 > floor[1]:
        near |= gy < y0 + band
    if x1 < floor[2]:
        near |= gx > x1 - band
    if y1 < floor[3]:
        near |= gy > y1 - band
    for r, closed in ((a, Corridor.START_CLOSED), (b, Corridor.GOAL_CLOSED)):
        if r and not np.any(near & (labels == r)):
            return closed
    return Corridor.CUT
