"""The obstacle-aware 2-D heuristic of the lattice search: Dijkstra distances on a grid of cells.

A cell is blocked only when no heading of the footprint can be valid anywhere in it, and the distance of
a cell is reduced by the half diagonal, so the distance is a lower bound of the length of every free path
from a pose in the cell to the goal (an admissible heuristic for :mod:`planner.paths.lattice`).  One grid
per map and extra clearance, cached while the map lives.
"""

from __future__ import annotations

import math
import weakref

import numpy as np

from planner.maps.map import Map

#: Cell of the 2-D heuristic grid [m].
HEURISTIC_CELL = 0.15


class HeuristicGrid:
    """Per-map, per-footprint data shared by every search on that map: the 2-D heuristic graph."""

    def __init__(self, world: Map, extra: float) -> None:
        from scipy.sparse import coo_matrix

        offsets, radius = world.footprint.circles()
        self.need = radius + world.footprint.margin + extra  # [m] clearance a circle needs
        xmin, ymin, xmax, ymax = world.bounds
        h = HEURISTIC_CELL
        self.nx = max(1, math.ceil((xmax - xmin) / h))
        self.ny = max(1, math.ceil((ymax - ymin) / h))
        self.origin = (xmin, ymin)
        xs = xmin + (np.arange(self.nx) + 0.5) * h
        ys = ymin + (np.arange(self.ny) + 0.5) * h
        gx, gy = np.meshgrid(xs, ys)
        c = world.clearance_at(gx, gy)
        # blocked for every heading: some circle centre lies within |o| of M, and a point of the cell
        # within h/sqrt(2) of its centre
        near = float(np.min(np.abs(offsets)))
        free = c >= self.need - near - h / math.sqrt(2.0)
        self.free = free
        idx = np.arange(self.nx * self.ny).reshape(self.ny, self.nx)
        rows = []
        cols = []
        w = []
        for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
            i0, i1 = max(0, -dy), self.ny - max(0, dy)
            j0, j1 = max(0, -dx), self.nx - max(0, dx)
            ia = idx[i0:i1, j0:j1]
            ib = idx[i0 + dy : i1 + dy, j0 + dx : j1 + dx]
            ok = free[i0:i1, j0:j1] & free[i0 + dy : i1 + dy, j0 + dx : j1 + dx]
            rows.append(ia[ok])
            cols.append(ib[ok])
            w.append(np.full(int(ok.sum()), h * math.hypot(dx, dy)))
        r, cc, ww = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
        n = self.nx * self.ny
        self.graph = coo_matrix(
            (np.concatenate([ww, ww]), (np.concatenate([r, cc]), np.concatenate([cc, r]))), shape=(n, n)
        ).tocsr()

    def cell(self, x: float, y: float) -> int:
        """The flat index of the cell holding the point (x, y) [m], clamped to the grid."""
        ix = min(self.nx - 1, max(0, int((x - self.origin[0]) / HEURISTIC_CELL)))
        iy = min(self.ny - 1, max(0, int((y - self.origin[1]) / HEURISTIC_CELL)))
        return iy * self.nx + ix

    def distances(self, goal) -> np.ndarray:
        """[m] lower bound of the obstacle-aware distance from each cell to the goal, shape (ny, nx)."""
        from scipy.sparse.csgraph import dijkstra

        d = dijkstra(self.graph, indices=self.cell(goal[0], goal[1]), directed=True)  # the graph is symmetric
        # a pose anywhere in a cell is within h/sqrt(2) of its centre
        return np.maximum(0.0, d - HEURISTIC_CELL * math.sqrt(2.0)).reshape(self.ny, self.nx)


_GRIDS: dict[tuple[int, float], tuple[weakref.ref, HeuristicGrid]] = {}


def heuristic_grid(world: Map, extra: float) -> HeuristicGrid:
    """The heuristic grid of ``world``, cached while the map lives.

    Parameters
    ----------
    world : Map
        The planning map (its footprint and clearance field).
    extra : float
        Clearance [m] a footprint circle needs beyond its radius and the footprint's margin.

    Returns
    -------
    HeuristicGrid
        Cells of :data:`HEURISTIC_CELL` over the map's bounds, shape (ny, nx), and their free graph.
    """
    key = (id(world), float(extra))
    hit = _GRIDS.get(key)
    if hit is not None and hit[0]() is world:
        return hit[1]
    grid = HeuristicGrid(world, extra)
    _GRIDS[key] = (weakref.ref(world, lambda _r, k=key: _GRIDS.pop(k, None)), grid)
    return grid
