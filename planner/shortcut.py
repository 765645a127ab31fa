"""Shortcutting of a sampled Reeds-Shepp path with exact Reeds-Shepp connections.

The sampler's waypoints are densified along their own Reeds-Shepp pieces; then, from each
kept point, the farthest later point whose exact shortest Reeds-Shepp connection is
collision-free (dense swept-footprint check) is taken.  Where no shortcut is free the original
piece is kept, so the result is never worse than the input and always collision-free when the
input was.  Fewer, longer segments mean fewer rests (the reference stops at every change of
curvature), hence shorter trajectories.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from planner.geometry import Segment, end_poses, merge_segments
from planner.rs import ReedsShepp

#: Spacing of the densified waypoints along the path [m].
DENSIFY_STEP = 0.4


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
