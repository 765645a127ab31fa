"""Shortcutting of a sampled Reeds-Shepp path with exact Reeds-Shepp connections.

The sampler's waypoints are densified along their own Reeds-Shepp pieces; then, from each
kept point, the farthest later point whose exact shortest Reeds-Shepp connection is
collision-free (dense swept-footprint check) is taken.  Where no shortcut is free the original
piece is kept, so the result is never worse than the input and always collision-free when the
input was.  Fewer, longer segments mean fewer rests (the reference stops at every change of
curvature), hence shorter trajectories.

:func:`cost_shortcut` is the lattice planner's pass: the connections are the cheapest exact words priced
by its cost model (:func:`planner.paths.cost.cheapest_words`), a candidate that cannot pay even at the
obstacle-free distance is not built, and the candidates' footprints are quick-rejected together before
one is certified.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from control.kinematics import arc_step
from planner.geometry import Segment, end_poses, merge_segments
from planner.paths.cost import cheapest_words
from planner.paths.rs import ReedsShepp

#: Spacing of the densified waypoints along the path [m].
DENSIFY_STEP = 0.4
#: Waypoint spacing of the cost-priced shortcutting pass of the lattice planner [m].
SHORTCUT_SPACING = 0.3
#: Slack of the obstacle-free distance as a lower bound of an exact word's cost (OMPL's and our own
#: Reeds-Shepp lengths differ by rounding) [m].
BOUND_TOL = 1e-6


def densify(
    start, segments: list[Segment], step: float = DENSIFY_STEP, goal=None
) -> tuple[np.ndarray, list[list[Segment]]]:
    """Poses every ~``step`` [m] along the path and the original pieces between them."""
    total = sum(s.length for s in segments)
    n = max(1, math.ceil(total / step))
    cuts = np.linspace(0.0, total, n + 1)[1:-1]
    pieces: list[list[Segment]] = []
    current: list[Segment] = []
    ci = 0
    pos = 0.0  # arc length at the start of the current segment [m]
    for seg in segments:
        used = 0.0
        while ci < len(cuts) and cuts[ci] < pos + seg.length:
            part = cuts[ci] - pos - used
            if part > 0:
                current.append(Segment(seg.kappa, seg.direction, part))
            pieces.append(current)
            current = []
            used += part
            ci += 1
        rest = seg.length - used
        if rest > 0:
            current.append(Segment(seg.kappa, seg.direction, rest))
        pos += seg.length
    pieces.append(current)
    poses = [tuple(start)]
    for piece in pieces:
        poses.append(tuple(end_poses(poses[-1], piece)[-1]))
    if goal is not None:
        poses[-1] = tuple(goal)
    return np.array(poses), pieces


def shortcut(
    rs: ReedsShepp,
    start,
    goal,
    segments: list[Segment],
    is_free: Callable[[tuple, list[Segment]], bool],
    deadline: float,
) -> list[Segment]:
    """Greedy farthest-free shortcutting until ``deadline`` (time.monotonic) [s]."""
    poses, pieces = densify(start, segments, goal=goal)
    n = len(poses) - 1
    out: list[Segment] = []
    i = 0
    while i < n:
        taken = False
        if time.monotonic() < deadline:
            for j in range(n, i + 1, -1):
                if time.monotonic() >= deadline:
                    break
                segs = rs.segments(poses[i], poses[j])
                if is_free(tuple(poses[i]), segs):
                    out.extend(segs)
                    i = j
                    taken = True
                    break
        if not taken:
            out.extend(pieces[i])
            i += 1
    return merge_segments(out)


def cost_shortcut(
    planner, start, goal, segments: list[Segment], deadline: float, cpu_budget: float = math.inf
) -> list[Segment]:
    """Greedy farthest-free exact shortcuts priced by the cost model (never worse than the input).

    ``planner`` is a :class:`planner.paths.lattice.HybridAStar` (its ``model``, ``rho``, ``distance`` and
    ``first_free``).  From each waypoint (every SHORTCUT_SPACING along the path) the goal and the waypoints
    2, 4, 8, ... ahead are tried, farthest first, so that wiggles of every scale can go; ``deadline``
    (time.perf_counter) [s] and ``cpu_budget`` (processor time) [s] bound the pass.
    """
    cpu_end = time.process_time() + cpu_budget
    total = sum(s.length for s in segments)
    n = max(1, math.ceil(total / SHORTCUT_SPACING))
    cuts = np.linspace(0.0, total, n + 1)
    poses = _poses_at(start, segments, cuts)
    poses[-1] = goal
    pieces = _split(segments, cuts)
    rest_cost: dict[int, float] = {}

    def cost_from(k: int) -> float:
        """Cost of the input path from waypoint k on."""
        if k not in rest_cost:
            rest_cost[k] = planner.model.cost(merge_segments([s for p in pieces[k:] for s in p]))
        return rest_cost[k]

    out: list[Segment] = []
    i = 0
    while i < n:
        taken = False
        if time.perf_counter() < deadline and time.process_time() < cpu_end:
            base = cost_from(i)
            for j in sorted({n, *(i + 2**k for k in range(1, 12) if i + 2**k < n)}, reverse=True):
                if j <= i + 1 or j > n or time.perf_counter() >= deadline or time.process_time() >= cpu_end:
                    break
                # no exact word is cheaper than the obstacle-free distance (reverse factor >= 1, cusps
                # >= 0; Dubins when forward only): a shortcut that cannot pay is not built
                if planner.distance(poses[i], poses[j]) - BOUND_TOL + cost_from(j) > base + 1e-9:
                    continue
                words = cheapest_words(poses[i], poses[j], planner.rho, planner.model, limit=2)
                affordable = [segs for cost, segs in words if cost + cost_from(j) <= base + 1e-9]
                k = planner.first_free(poses[i], affordable)
                if k is not None:
                    out.extend(affordable[k])
                    i = j
                    taken = True
                    break
        if not taken:
            out.extend(pieces[i])
            i += 1
    return merge_segments(out)


def _poses_at(start, segments: list[Segment], cuts: np.ndarray) -> np.ndarray:
    """Poses at arc lengths ``cuts`` [m] along the path, shape (n, 3) (headings unwrapped)."""
    ends = end_poses(start, segments)
    cum = np.concatenate([[0.0], np.cumsum([s.length for s in segments])])
    idx = np.clip(np.searchsorted(cum, cuts, side="right") - 1, 0, len(segments) - 1)
    kap = np.array([s.kappa for s in segments])[idx]
    dr = np.array([s.direction for s in segments])[idx]
    loc = np.minimum(cuts - cum[idx], np.array([s.length for s in segments])[idx])
    x, y, th = arc_step(ends[idx, 0], ends[idx, 1], ends[idx, 2], dr * loc, kap * dr * loc)
    return np.column_stack([x, y, th])


def _split(segments: list[Segment], cuts: np.ndarray) -> list[list[Segment]]:
    """The path between consecutive cuts, as segment lists (one pass over cuts and segments)."""
    out: list[list[Segment]] = []
    bounds = np.concatenate([[0.0], np.cumsum([s.length for s in segments])]).tolist()
    cut = [float(c) for c in cuts]
    k = 0
    for a, b in zip(cut[:-1], cut[1:], strict=True):
        while k < len(segments) and bounds[k + 1] <= a:  # segments ending at or before a add nothing
            k += 1
        piece = []
        m = k
        while m < len(segments) and bounds[m] < b:
            lo, hi = max(a, bounds[m]), min(b, bounds[m + 1])
            if hi - lo > 1e-12:
                piece.append(Segment(segments[m].kappa, segments[m].direction, float(hi - lo)))
            m += 1
        out.append(piece)
    return out
