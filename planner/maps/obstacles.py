"""A planning map with extra circle obstacles: the keepouts the traffic schedule asks a new path to avoid.

The circles come from objects with ``obstacle_circle(footprint) -> (x, y, r)`` (the schedule's
:class:`traffic.keepouts.Keepout`); the map only rasterises or appends them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from planner.maps.footprint import Footprint
from planner.maps.map import DEFAULT_RESOLUTION, Map, map_from_dict


class CircleSource(Protocol):
    """Anything that names the circle a footprint must keep out of."""

    def obstacle_circle(self, fp: Footprint) -> tuple[float, float, float]:  # [m, m, m]
        ...


#: Free space around the poses and keepouts of a map built for free space [m].
FREE_SPACE_PAD = 2.0


def obstacle_map(
    world: Map | None,
    keepouts: Sequence[CircleSource],
    points: Sequence = (),
    pad: float = FREE_SPACE_PAD,
    resolution: float = 0.02,
    keep_free: Sequence = (),
) -> Map | None:
    """The planning map with the keepouts as circle obstacles (``world`` itself when there is nothing to add).

    Free space (``world`` None) gets bounds around ``points`` and the keepouts, widened by ``pad`` [m].
    A vector map gets the circles added to its obstacles; a grid map has them rasterised into its cells.
    Circles that would put a pose of ``keep_free`` (the start and goal) in collision are left out: what
    holds them is resolved in time by the schedule, which certifies the result anyway.
    """
    if not keepouts:
        return world
    fp = world.footprint if world is not None else Footprint()
    circles = keepout_circles(world, keepouts, resolution, keep_free)
    if not circles:
        return world
    if world is None:
        xs = [float(p[0]) for p in points] + [c[0] for c in circles]
        ys = [float(p[1]) for p in points] + [c[1] for c in circles]
        bounds = [min(xs) - pad, min(ys) - pad, max(xs) + pad, max(ys) + pad]
        return map_from_dict(
            {
                "bounds": bounds,
                "obstacles": [{"circle": list(c)} for c in circles],
                "footprint": fp.to_dict(),
                "resolution": resolution,
            }
        )
    if world.source == "vector":
        d = world.to_dict()
        d["obstacles"] = d["obstacles"] + [{"circle": list(c)} for c in circles]
        d["resolution"] = world.resolution
        return map_from_dict(d)
    occ = np.array(world.occupied, dtype=bool)
    ny, nx = occ.shape
    xs = world.bounds[0] + (np.arange(nx) + 0.5) * world.resolution
    ys = world.bounds[1] + (np.arange(ny) + 0.5) * world.resolution
    touch = world.resolution / math.sqrt(2.0)
    for cx, cy, r in circles:
        occ |= np.hypot(xs[None, :] - cx, ys[:, None] - cy) <= r + touch
    return Map(
        bounds=world.bounds,
        occupied=occ,
        resolution=world.resolution,
        footprint=world.footprint,
        polygons=list(world.polygons),
        circles=list(world.circles) + circles,
        source=world.source,
    )


def keepout_circles(
    world: Map | None,
    keepouts: Sequence[CircleSource],
    resolution: float = DEFAULT_RESOLUTION,
    keep_free: Sequence = (),
) -> list[tuple[float, float, float]]:
    """The map circles (x, y, r) [m] of the keepouts for ``world``'s footprint (the default one in free
    space, whose grid has ``resolution`` [m]), but those that would put a pose of ``keep_free`` in
    collision (see :func:`obstacle_map`)."""
    fp = world.footprint if world is not None else Footprint()
    res = world.resolution if world is not None else resolution
    circles = [k.obstacle_circle(fp) for k in keepouts]
    return [c for c in circles if not any(_blocks(fp, c, pose, res) for pose in keep_free)]


def _blocks(fp: Footprint, circle, pose, res: float) -> bool:
    """Whether the map check would find the footprint at ``pose`` in collision with ``circle`` alone
    (its covering circles within radius + margin + r of the centre, with the grid's slack)."""
    offsets, r_c = fp.circles()
    c, s = math.cos(float(pose[2])), math.sin(float(pose[2]))
    d = np.hypot(float(pose[0]) + c * offsets - circle[0], float(pose[1]) + s * offsets - circle[1])
    return bool(np.any(d < r_c + fp.margin + circle[2] + 3.0 * res))
