"""Exact capsule geometry of the traffic schedule (numpy, vectorised, no I/O).

A *capsule* is the set of points within a radius R of a segment [a, b] (a = b: a disc).  Every
reservation of :mod:`traffic.schedule` is a sequence of capsules, one per time slice, and two capsules
are disjoint iff the distance between their segments exceeds the sum of their radii.  In the plane the
distance between two segments that do not cross is attained at an end point of one of them, so
:func:`segment_distance` is exact: zero for crossing segments, else the least of four point-to-segment
distances.

The bound that makes a slice's capsule *contain* the reference cart over the whole slice is
:func:`stray_bound`: during a slice of length h the mid-axle point p(t) of the reference stays within

    delta(h) = min(v_max h / 2,  A h^2 / 8),   A = sqrt(a_max^2 + (v_max omega_max)^2)

of the chord between its end positions p(t_k), p(t_k + h).  First term: p(t) is within v_max t of
p(t_k) and within v_max (h - t) of p(t_k + h), both end points of the chord.  Second term: the error
e(t) = p(t) - q(t) against the linear interpolation q of the two end positions vanishes at both ends
and its second derivative is the reference's acceleration, |p''| = sqrt(a_r^2 + (v_r omega_r)^2) <= A
(|omega_r| <= omega_max and |v_r| <= v_max), so along any direction w, w.e(t) - A t (h - t) / 2 is
convex and vanishes at the ends, hence |e(t)| <= A t (h - t) / 2 <= A h^2 / 8.  The argument needs only
p in C^1 with p'' bounded almost everywhere: it holds through cusps, holds and segment junctions.
"""

from __future__ import annotations

import math

import numpy as np

#: Relative slack on the stray bound (floating-point rounding of the sampled end positions).
STRAY_RTOL = 1e-6
#: Sides of the polygon that outlines a capsule's round ends in the JSON (per half circle).
CAPSULE_ARC_POINTS = 8


def stray_bound(h: float, v_max: float, a_max: float, omega_max: float) -> float:
    """Largest distance [m] of the reference point from its slice chord (module docstring).

    Parameters
    ----------
    h : float
        Slice length [s].
    v_max, a_max, omega_max : float
        The reference's bounds on |v_r| [m/s], |a_r| [m/s^2] and |omega_r| [rad/s].

    Returns
    -------
    float
        ``min(v_max h / 2, A h^2 / 8) (1 + STRAY_RTOL)`` [m], ``A = hypot(a_max, v_max omega_max)``.
    """
    acc = math.hypot(a_max, v_max * omega_max)
    return min(0.5 * v_max * h, acc * h * h / 8.0) * (1.0 + STRAY_RTOL)


def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from points to segments, broadcast over leading axes.

    Parameters
    ----------
    p, a, b : ndarray, shape (..., 2)
        Points and segment ends [m]; a == b is a point.

    Returns
    -------
    ndarray, shape (...)
        [m]
    """
    return _point_segment(p[..., 0], p[..., 1], a[..., 0], a[..., 1], b[..., 0], b[..., 1])


def _point_segment(px, py, ax, ay, bx, by) -> np.ndarray:
    """:func:`point_segment_distance` on coordinate arrays (broadcast) [m]: the projection of p onto the
    segment's line, clipped to the segment."""
    dx, dy = bx - ax, by - ay
    den = dx * dx + dy * dy
    num = (px - ax) * dx + (py - ay) * dy
    pos = den > 0.0
    u = np.divide(num, den, out=np.zeros(np.broadcast(num, den).shape), where=pos)
    np.maximum(u, 0.0, out=u)  # clipped to [0, 1] (np.clip costs more per call)
    np.minimum(u, 1.0, out=u)
    return np.hypot(px - (ax + u * dx), py - (ay + u * dy))


def _cross(ox, oy, ax, ay, bx, by) -> np.ndarray:
    return (ax - ox) * (by - oy) - (ay - oy) * (bx - ox)


def segment_distance(s1: np.ndarray, s2: np.ndarray) -> np.ndarray:
    """Exact distance between segments, broadcast over leading axes.

    Parameters
    ----------
    s1, s2 : ndarray, shape (..., 2, 2)
        Segments as (start, end) points [m]; a degenerate segment is a point.

    Returns
    -------
    ndarray, shape (...)
        [m]; 0 where the segments cross or touch.
    """
    ax, ay, bx, by = s1[..., 0, 0], s1[..., 0, 1], s1[..., 1, 0], s1[..., 1, 1]
    cx, cy, dx, dy = s2[..., 0, 0], s2[..., 0, 1], s2[..., 1, 0], s2[..., 1, 1]
    dist = np.minimum(
        np.minimum(_point_segment(ax, ay, cx, cy, dx, dy), _point_segment(bx, by, cx, cy, dx, dy)),
        np.minimum(_point_segment(cx, cy, ax, ay, bx, by), _point_segment(dx, dy, ax, ay, bx, by)),
    )
    o1, o2 = _cross(ax, ay, bx, by, cx, cy), _cross(ax, ay, bx, by, dx, dy)
    o3, o4 = _cross(cx, cy, dx, dy, ax, ay), _cross(cx, cy, dx, dy, bx, by)
    crossing = (o1 * o2 < 0.0) & (o3 * o4 < 0.0)
    return np.where(crossing, 0.0, dist)


def capsule_gap(s1: np.ndarray, r1: np.ndarray, s2: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """Gap between capsules [m]: segment distance minus both radii; <= 0 means they meet.

    Parameters
    ----------
    s1, s2 : ndarray, shape (..., 2, 2)
    r1, r2 : ndarray, shape (...) or broadcastable [m]
    """
    return segment_distance(s1, s2) - r1 - r2


def chunk_discs(segs: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Bounding discs of consecutive chunks of ``size`` segments (a broad phase for capsule tests).

    Parameters
    ----------
    segs : ndarray, shape (n, 2, 2)
        [m] segments, n >= 1.
    size : int
        Segments per chunk (the last chunk may be shorter).

    Returns
    -------
    centres : ndarray, shape (ceil(n / size), 2)
        [m] centre of each chunk's end-point bounding box.
    radii : ndarray, shape (ceil(n / size),)
        [m] distance from the centre to the farthest end point of the chunk (every segment of the chunk
        lies in the disc: a disc is convex).
    """
    n = segs.shape[0]
    c = -(-n // size)
    pad = np.concatenate([segs, np.repeat(segs[-1:], c * size - n, axis=0)]).reshape(c, 2 * size, 2)
    centres = 0.5 * (pad.min(axis=1) + pad.max(axis=1))
    radii = np.hypot(*(pad - centres[:, None, :]).transpose(2, 0, 1)).max(axis=1)
    return centres, radii


def capsule_polygon(
    seg: np.ndarray, radius: float, arc_points: int = CAPSULE_ARC_POINTS
) -> list[list[float]]:
    """Closed outline [[x, y], ...] [m] of a capsule, circumscribing it (the polygon contains it).

    The round ends are drawn with vertices at ``radius / cos(pi / (2 arc_points))`` so that every
    edge stays outside the true arc; a disc (a == b) becomes a regular polygon.
    """
    a, b = np.asarray(seg[0], dtype=float), np.asarray(seg[1], dtype=float)
    d = b - a
    length = float(np.hypot(d[0], d[1]))
    heading = math.atan2(d[1], d[0]) if length > 0.0 else 0.0
    rr = radius / math.cos(math.pi / (2 * arc_points))
    pts: list[list[float]] = []
    for centre, base in ((b, heading - 0.5 * math.pi), (a, heading + 0.5 * math.pi)):
        for k in range(arc_points + 1):
            ang = base + math.pi * k / arc_points
            pts.append([float(centre[0] + rr * math.cos(ang)), float(centre[1] + rr * math.sin(ang))])
    pts.append(pts[0])
    return pts


def capsule_circles(
    seg: np.ndarray, radius: float, spacing: float | None = None
) -> list[tuple[float, float, float]]:
    """Circles (x, y, r) [m] whose union contains the capsule (for a planning map's obstacles).

    Centres every ``spacing`` (default radius / 2) along the segment, each of radius
    ``hypot(radius, spacing / 2)``: any point of the capsule lies within ``radius`` of a segment
    point, itself within ``spacing / 2`` of a centre along the segment.
    """
    a, b = np.asarray(seg[0], dtype=float), np.asarray(seg[1], dtype=float)
    length = float(np.hypot(*(b - a)))
    spacing = 0.5 * radius if spacing is None else spacing
    n = max(1, math.ceil(length / spacing))
    step = length / n
    r = math.hypot(radius, 0.5 * step)
    u = np.linspace(0.0, 1.0, n + 1)
    return [(float(a[0] + t * (b[0] - a[0])), float(a[1] + t * (b[1] - a[1])), r) for t in u]
