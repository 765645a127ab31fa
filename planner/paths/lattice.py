"""Hybrid-A* over Reeds-Shepp / Dubins primitives on the clearance field (Dolgov et al. 2008; Nav2 Smac).

Nodes are continuous poses binned in (x, y, theta) cells.  A node expands by six primitives of length
``step``: arcs of curvature +-1/rho and a straight, forward and (unless reversing is forbidden) reverse.
Each primitive is collision-checked by the certificate of :meth:`planner.maps.map.Map.swept_is_free` (mean
end clearance of each footprint circle covers half its motion between samples), vectorised over the six
primitives.  A move costs its length, ``reverse_penalty`` times it in reverse and ``cusp_penalty`` per
change of direction (:class:`planner.paths.cost.CostModel`).  The heuristic is the larger of the obstacle-free
Reeds-Shepp (or Dubins) distance from OMPL and an obstacle-aware 2-D Dijkstra distance to the goal
(:mod:`planner.paths.heuristic`: a lower bound, a grid cell is blocked only when no heading can be valid
there).  Every few expansions
(more often near the goal) the cheapest free exact word to the goal is tried (analytic expansion); the
search ends with the first that is free.  The result is then shortened by exact shortcuts priced by the
same cost.
"""

from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass

import numpy as np

from control.kinematics import arc_step
from planner.errors import NoPathFound
from planner.geometry import Segment, merge_segments
from planner.maps.map import Map
from planner.paths.cost import CostModel, Reversing, cheapest_words
from planner.paths.heuristic import HEURISTIC_CELL, heuristic_grid
from planner.paths.shortcut import cost_shortcut
from planner.smoothing.clothoid import pieces_are_free, segments_to_pieces

#: Primitive length as a multiple of the xy bin [-].
STEP_FACTOR = 1.6
#: Length of the short primitives, tried where no standard one is free, as a multiple of the xy bin [-].
SHORT_FACTOR = 0.4
#: xy bin of the search [m] and heading bins.
XY_BIN = 0.2
THETA_BINS = 72
#: Spacing of the collision samples along a primitive [m].
SAMPLE_STEP = 0.04
#: An analytic expansion is tried every max(1, h / ANALYTIC_SPACING) expansions (h in metres).
ANALYTIC_SPACING = 0.5
#: Pose spacing of the quick rejection before a certified check [m].
QUICK_STEP = 0.1
#: Exact words tried per analytic expansion.
ANALYTIC_WORDS = 3
#: Weight of the heuristic (1 = A*; > 1 trades cost for speed).
HEURISTIC_WEIGHT = 1.6
#: Cost factor of a turning primitive (Nav2's non_straight_penalty, mild).
TURN_PENALTY = 1.05
#: Most node expansions of one search.
MAX_EXPANSIONS = 60_000
#: Clearance kept beyond the footprint's margin when the map allows it [m].
PREFERRED_CLEARANCE = 0.1
#: Share of the budget the search with the preferred clearance may use.
PREFERRED_SHARE = 0.5
#: Share of the budget the last search (margin alone) gets at least.
FINAL_MIN_SHARE = 0.5
#: Most expansions of the search with the preferred clearance.
PREFERRED_EXPANSIONS = 600
#: Processor time given to shortcutting [s] (within the rest of the budget): a loaded machine slows it down
#: but does not cut it short.
SHORTCUT_BUDGET = 0.04


@dataclass(frozen=True)
class SearchResult:
    """A found path and how it was found."""

    segments: list[Segment]
    expansions: int  # [-] nodes expanded
    analytic_tries: int  # [-] analytic expansions attempted
    search_time: float  # [s]


class _Primitives:
    """Local-frame samples of the motion primitives, shape (P, S) per coordinate."""

    def __init__(self, rho: float, step: float, reverse: bool) -> None:
        kappas = (1.0 / rho, 0.0, -1.0 / rho)
        dirs = (1, -1) if reverse else (1,)
        self.kappa = np.array([k for _ in dirs for k in kappas])
        self.direction = np.array([d for d in dirs for _ in kappas])
        self.length = step
        n = max(2, math.ceil(step / SAMPLE_STEP))
        s = np.linspace(0.0, step, n + 1)  # the node itself first: its interval to the next is certified too
        sig = self.direction[:, None] * s[None, :]
        self.dx, self.dy, self.dth = arc_step(0.0, 0.0, 0.0, sig, self.kappa[:, None] * sig)
        self.ds = step / n  # [m] arc between samples


class HybridAStar:
    """One search problem: map, turning radius, cost model.

    Parameters
    ----------
    world : Map
    rho : float
        [m] turning radius.
    model : CostModel
    extra : float
        [m] clearance demanded on top of the footprint's margin.
    """

    def __init__(self, world: Map, rho: float, model: CostModel, extra: float = 0.0) -> None:
        from ompl import base as ob

        self.world = world
        self.extra = float(extra)
        self.rho = float(rho)
        self.model = model
        self.forbidden = model.reversing is Reversing.FORBIDDEN
        self.grid = heuristic_grid(world, self.extra)
        self.offsets, self.radius = world.footprint.circles()
        self.need = self.radius + world.footprint.margin + self.extra
        self._one_centre = bool(self.offsets.size == 1 and self.offsets[0] == 0.0)
        self._clear_flat = world.clearance.ravel()  # [m] the clearance raster, row-major
        self._gny, self._gnx = world.clearance.shape
        self._ox, self._oy = world.grid_origin  # [m]
        self._inv_res = 1.0 / world.resolution  # [1/m]
        self._idx_max = np.array([[self._gnx - 1], [self._gny - 1]])  # largest column, row index
        # the standard primitives, and short ones for a node none of whose standard moves is free
        self.sets = [self._primitive_set(STEP_FACTOR * XY_BIN), self._primitive_set(SHORT_FACTOR * XY_BIN)]
        space = ob.DubinsStateSpace(self.rho) if self.forbidden else ob.ReedsSheppStateSpace(self.rho)
        self._space = space
        self._a = space.allocState()
        self._b = space.allocState()
        self._c = space.allocState()
        self._d = space.allocState()

    def _primitive_set(self, length: float) -> _Primitives:
        pr = _Primitives(self.rho, length, reverse=not self.forbidden)
        rate = np.sqrt(1.0 + (self.offsets[None, :] * pr.kappa[:, None]) ** 2)  # (P, m)
        # (P, m) [m] how far a circle may move between two samples.  The certificate: the two end clearances
        # (lower bounds of a 1-Lipschitz distance, minus the need) sum to at least that motion, so the
        # clearance stays >= (c_a + c_b - motion) / 2 >= 0 all along, the ends included.
        pr.motion = pr.ds * rate
        pr.motion_3d = pr.motion[:, None, :]  # (P, 1, m)
        factor = np.where(pr.direction > 0, 1.0, self.model.reverse_factor if not self.forbidden else np.inf)
        pr.step_cost = factor * pr.length * np.where(pr.kappa != 0.0, TURN_PENALTY, 1.0)
        pr.step_cost_list = pr.step_cost.tolist()  # the same as Python floats (the search's inner loop)
        pr.direction_list = pr.direction.tolist()
        # footprint circle centres of every sample in the node's frame, (2, P * (S + 1) * m) [m]: one
        # rotation and one shift put them on the map
        lx = pr.dx[..., None] + np.cos(pr.dth)[..., None] * self.offsets
        ly = pr.dy[..., None] + np.sin(pr.dth)[..., None] * self.offsets
        pr.centres_shape = lx.shape  # (P, S + 1, m)
        pr.centres = np.stack([lx.ravel(), ly.ravel()])
        pr.end_dx, pr.end_dy, pr.end_dth = (a[:, -1].tolist() for a in (pr.dx, pr.dy, pr.dth))
        return pr

    def _primitive_clearance(self, pr: _Primitives, x: float, y: float, c: float, s: float) -> np.ndarray:
        """[m] clearance beyond the need of every footprint circle at every sample of the primitives of
        ``pr`` from the node (x, y) [m] with heading cosine / sine (c, s), shape (P, S + 1, m)."""
        w = np.array([[c, -s], [s, c]]) @ pr.centres
        w += np.array([[x - self._ox], [y - self._oy]])  # the node in the raster frame [m]
        idx = (w * self._inv_res).astype(np.intp)  # truncation then clipping, as in _clearance
        np.maximum(idx, 0, out=idx)
        np.minimum(idx, self._idx_max, out=idx)
        flat = idx[1] * self._gnx
        flat += idx[0]
        return (self._clear_flat.take(flat) - self.need).reshape(pr.centres_shape)

    def distance(self, p, q) -> float:
        """[m] obstacle-free Reeds-Shepp (Dubins when forward only) distance from pose p to pose q."""
        self._c.setXY(float(p[0]), float(p[1]))
        self._c.setYaw(float(p[2]))
        self._d.setXY(float(q[0]), float(q[1]))
        self._d.setYaw(float(q[2]))
        return float(self._space.distance(self._c, self._d))

    def _h_exact(self, x: float, y: float, th: float) -> float:
        self._a.setXY(x, y)
        self._a.setYaw(th)
        return float(self._space.distance(self._a, self._b))

    def quick_clearance(self, start, seg_lists: list[list[Segment]], step: float = QUICK_STEP) -> np.ndarray:
        """[m] least clearance beyond the footprint, its margin and the extra clearance of the poses every
        <= ``step`` along each candidate path (segment ends included), shape (L,), +inf for an empty one.

        A quick rejection only (one vectorised pass over all candidates): a path passes with a clearance
        >= 0 and still needs :meth:`certified`."""
        x0s = []
        y0s = []
        th0s = []
        kap = []
        dirs = []
        hs = []
        ns = []
        counts = np.zeros(len(seg_lists), dtype=np.int64)
        for li, segs in enumerate(seg_lists):
            x, y, th = float(start[0]), float(start[1]), float(start[2])
            for sg in segs:
                n = max(1, math.ceil(sg.length / step))
                x0s.append(x)
                y0s.append(y)
                th0s.append(th)
                kap.append(sg.kappa)
                dirs.append(sg.direction)
                hs.append(sg.length / n)
                ns.append(n)
                counts[li] += n
                sigma = sg.direction * sg.length
                half = 0.5 * sg.kappa * sigma
                chord = sigma * (math.sin(half) / half if abs(half) > 1e-9 else 1.0 - half * half / 6.0)
                x += chord * math.cos(th + half)
                y += chord * math.sin(th + half)
                th += 2.0 * half
        out = np.full(len(seg_lists), np.inf)
        if not ns:
            return out
        n_arr = np.asarray(ns)
        rep = np.repeat(np.arange(n_arr.size), n_arr)
        first = np.cumsum(n_arr) - n_arr
        along = (np.arange(rep.size) - first[rep] + 1) * np.asarray(hs)[rep]  # [m] from the segment start
        sig = np.asarray(dirs, dtype=float)[rep] * along
        px, py, pth = arc_step(
            np.asarray(x0s)[rep], np.asarray(y0s)[rep], np.asarray(th0s)[rep], sig, np.asarray(kap)[rep] * sig
        )
        c = self._clearance(px, py, pth).min(axis=-1)  # (N,)
        has = counts > 0
        out[has] = np.minimum.reduceat(c, (np.cumsum(counts) - counts)[has])
        return out

    def _clearance(self, px: np.ndarray, py: np.ndarray, pth: np.ndarray) -> np.ndarray:
        """[m] clearance beyond the need (radius + margin + extra) of each footprint circle at poses of any
        shape (...) -> (..., m).  Points off the grid read its padded, occupied outer ring (negative)."""
        if self._one_centre:
            cx, cy = px[..., None], py[..., None]
        else:
            cx = px[..., None] + np.cos(pth)[..., None] * self.offsets
            cy = py[..., None] + np.sin(pth)[..., None] * self.offsets
        # truncation, then clipping: a point just below 0 lands in cell 0 either way (as with floor)
        ix = ((cx - self._ox) * self._inv_res).astype(np.intp)
        iy = ((cy - self._oy) * self._inv_res).astype(np.intp)
        np.maximum(ix, 0, out=ix)
        np.minimum(ix, self._gnx - 1, out=ix)
        np.maximum(iy, 0, out=iy)
        np.minimum(iy, self._gny - 1, out=iy)
        iy *= self._gnx
        iy += ix
        return self._clear_flat.take(iy) - self.need

    def certified(self, start, segs: list[Segment]) -> bool:
        """Certified swept check of a segment list with the extra clearance (Lipschitz bound between
        half-cell samples, :func:`planner.smoothing.clothoid.pieces_are_free`)."""
        return pieces_are_free(self.world, start, segments_to_pieces(segs), extra=self.extra)

    def first_free(self, start, candidates: list[list[Segment]]) -> int | None:
        """Index of the first candidate path whose swept footprint is certified free (quick rejection of
        all of them at once first), or None."""
        if not candidates:
            return None
        quick = self.quick_clearance(start, candidates)
        for k in np.flatnonzero(quick >= 0.0):
            if self.certified(start, candidates[int(k)]):
                return int(k)
        return None

    def _analytic(self, pose, goal) -> list[Segment] | None:
        words = [segs for _, segs in cheapest_words(pose, goal, self.rho, self.model, limit=ANALYTIC_WORDS)]
        k = self.first_free(pose, words)
        return None if k is None else words[k]

    def search(self, start, goal, time_budget: float, max_expansions: int = MAX_EXPANSIONS) -> SearchResult:
        """Cheapest path found from ``start`` to ``goal`` (both valid poses).

        Raises
        ------
        NoPathFound
            The open list ran dry (then its ``exhausted`` is True), or the budget or ``max_expansions`` ran
            out.
        """
        t_begin = time.perf_counter()
        deadline = t_begin + time_budget
        start = tuple(float(v) for v in start)
        goal = tuple(float(v) for v in goal)
        direct = self._analytic(start, goal)
        if direct is not None:
            return SearchResult(merge_segments(direct), 0, 1, time.perf_counter() - t_begin)
        self._b.setXY(goal[0], goal[1])
        self._b.setYaw(goal[2])
        h2d = self.grid.distances(goal)
        if not np.isfinite(h2d.flat[self.grid.cell(start[0], start[1])]):
            raise NoPathFound("the start and the goal are not connected (no corridor wide enough)")
        h2d_flat = h2d.ravel()
        grid = self.grid
        hx0, hy0 = grid.origin
        hnx, hny = grid.nx, grid.ny

        def h2d_at(px: float, py: float) -> float:
            """[m] the 2-D heuristic at a point (as HeuristicGrid.cell, inlined)."""
            ix = min(hnx - 1, max(0, int((px - hx0) / HEURISTIC_CELL)))
            iy = min(hny - 1, max(0, int((py - hy0) / HEURISTIC_CELL)))
            return float(h2d_flat[iy * hnx + ix])

        xs, ys, ths, gs, parents, dirs = [start[0]], [start[1]], [start[2]], [0.0], [-1], [0]
        prims_of: list[tuple[int, int]] = [(-1, -1)]
        best: dict[tuple[int, int, int], float] = {}
        h0 = max(self._h_exact(*start), float(h2d_flat[self.grid.cell(start[0], start[1])]))
        heap = [(HEURISTIC_WEIGHT * h0, 0)]
        closed: set[tuple[int, int, int]] = set()
        expansions = tries = 0
        tbin = THETA_BINS / (2.0 * math.pi)
        cusp = self.model.cusp_cost if not self.forbidden else 0.0
        while heap:
            if expansions >= max_expansions or (expansions % 16 == 0 and time.perf_counter() > deadline):
                break
            _, i = heapq.heappop(heap)
            x, y, th = xs[i], ys[i], ths[i]
            key = (int(x // XY_BIN), int(y // XY_BIN), int((th % (2.0 * math.pi)) * tbin))
            if key in closed:
                continue
            closed.add(key)
            expansions += 1
            h_here = h2d_at(x, y)
            if expansions % max(1, int(h_here / ANALYTIC_SPACING)) == 0 or h_here < 2.0 * self.sets[0].length:
                tries += 1
                tail = self._analytic((x, y, th), goal)
                if tail is not None:
                    segs = merge_segments(self._backtrack(i, parents, prims_of) + tail)
                    return SearchResult(segs, expansions, tries, time.perf_counter() - t_begin)
            c, s = math.cos(th), math.sin(th)
            for si in range(len(self.sets)):
                pr = self.sets[si]
                cl = self._primitive_clearance(pr, x, y, c, s)  # (P, S + 1, m), sample 0 the node
                # certificate between consecutive samples, from the node on (all samples >= 0 follows)
                ok = (cl[:, 1:] + cl[:, :-1] >= pr.motion_3d).all(axis=(1, 2))
                if ok.any():
                    break
            for k in np.flatnonzero(ok).tolist():
                ex, ey = pr.end_dx[k], pr.end_dy[k]
                nx_, ny_, nth = x + c * ex - s * ey, y + s * ex + c * ey, th + pr.end_dth[k]
                nkey = (int(nx_ // XY_BIN), int(ny_ // XY_BIN), int((nth % (2.0 * math.pi)) * tbin))
                if nkey in closed:
                    continue
                d = pr.direction_list[k]
                g = gs[i] + pr.step_cost_list[k] + (cusp if dirs[i] != 0 and dirs[i] != d else 0.0)
                if g >= best.get(nkey, math.inf):
                    continue
                best[nkey] = g
                h = max(self._h_exact(nx_, ny_, nth), h2d_at(nx_, ny_))
                if not math.isfinite(h):
                    continue
                xs.append(nx_)
                ys.append(ny_)
                ths.append(nth)
                gs.append(g)
                parents.append(i)
                prims_of.append((si, k))
                dirs.append(d)
                heapq.heappush(heap, (g + HEURISTIC_WEIGHT * h, len(xs) - 1))
        err = NoPathFound(
            f"no collision-free path found ({expansions} expansions in {time.perf_counter() - t_begin:.3f} s)"
        )
        err.exhausted = not heap  # the open list ran dry (not the budget): no path on this lattice
        raise err

    def _backtrack(self, i: int, parents: list[int], prims_of: list[tuple[int, int]]) -> list[Segment]:
        out = []
        while parents[i] >= 0:
            si, k = prims_of[i]
            pr = self.sets[si]
            out.append(Segment(float(pr.kappa[k]), int(pr.direction[k]), pr.length))
            i = parents[i]
        return out[::-1]


def lattice_path(
    world: Map,
    start,
    goal,
    rho: float,
    model: CostModel,
    time_budget: float,
    max_expansions: int = MAX_EXPANSIONS,
) -> tuple[list[Segment], dict]:
    """Cost-aware collision-free Reeds-Shepp path: Hybrid-A* then exact shortcuts.

    The search first keeps :data:`PREFERRED_CLEARANCE` more than the footprint's margin from the
    obstacles (room for the curvature-continuous smoothing, and a path an operator prefers); where that
    fails (start, goal or a passage too tight), it searches again with the margin alone (each search at
    most ``max_expansions`` expansions).

    Returns
    -------
    segments : list of Segment
    info : dict
        ``expansions``, ``analytic_tries``, ``search_time`` [s], ``shortcut_time`` [s],
        ``extra_clearance`` [m].

    Raises
    ------
    NoPathFound
    """
    t0 = time.perf_counter()
    deadline = t0 + time_budget
    slack = float(
        world.footprint_clearance([start[0], goal[0]], [start[1], goal[1]], [start[2], goal[2]]).min()
    )
    extras = [PREFERRED_CLEARANCE, 0.0] if slack >= PREFERRED_CLEARANCE else [0.0]
    last: NoPathFound | None = None
    for n, extra in enumerate(extras):
        planner = HybridAStar(world, rho, model, extra)
        preferred = n < len(extras) - 1
        # the last search keeps a floor of the budget even if a loaded machine slowed the ones before
        remaining = max(
            deadline - time.perf_counter(), 0.0 if preferred else FINAL_MIN_SHARE * time_budget, 1e-3
        )
        try:
            if preferred:
                cap = min(PREFERRED_EXPANSIONS, max_expansions)
                res = planner.search(start, goal, PREFERRED_SHARE * remaining, cap)
            else:
                res = planner.search(start, goal, remaining, max_expansions)
        except NoPathFound as exc:
            last = exc
            continue
        t1 = time.perf_counter()
        segs = res.segments
        if res.expansions > 0:
            segs = cost_shortcut(planner, start, goal, segs, deadline, SHORTCUT_BUDGET)
        info = {
            "expansions": res.expansions,
            "analytic_tries": res.analytic_tries,
            "search_time": res.search_time,
            "shortcut_time": time.perf_counter() - t1,
            "extra_clearance": extra,
        }
        return segs, info
    raise last if last is not None else NoPathFound("no collision-free path found")


__all__ = ["HybridAStar", "SearchResult", "lattice_path"]
