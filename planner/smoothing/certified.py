"""From a collision-free Reeds-Shepp path to a certified curvature-continuous reference (``timing="cc"``).

1. :func:`planner.smoothing.smooth.smooth_segments` replaces every change of curvature inside a run by a
   clothoid of the sharpness :func:`default_sharpness` (exact end pose).
2. The result is kept when its deviation from the Reeds-Shepp path is at most ``max_deviation`` and its
   swept footprint is certified free (:func:`planner.smoothing.clothoid.pieces_are_free`); otherwise one more
   junction is left sharp (a rest) and the path is smoothed again — the junction nearest the collision,
   or next to the shortest segment — down to the Reeds-Shepp path itself, which was certified already.
3. :func:`planner.timing.piece.time_pieces` times it (rests at cusps, the goal and sharp junctions only),
   and the samples are verified against the limits and for continuity (:func:`verify`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from planner.caps import span_caps
from planner.geometry import Segment, end_poses
from planner.limits import Limits
from planner.maps.map import Map
from planner.reference.cc import CCTrajectory
from planner.smoothing.clothoid import Piece, piece_starts, pieces_are_free, sample_pieces, segments_to_pieces
from planner.smoothing.smooth import deviation, merge_pieces, smooth_segments, split_at_anchors
from planner.timing.bound import check_duration
from planner.timing.piece import SHARPNESS_SHARE, time_pieces

#: Largest accepted deviation of the smoothed path from the Reeds-Shepp path [m].
DEFAULT_MAX_DEVIATION = 0.3
#: Straights at least this long [m] are cut in their middle: chunks on either side are smoothed apart.
ANCHOR_MIN = 1.0
#: Arcs of the smoothed path may tighten up to this factor over 1/rho where the clothoids need it (next
#: to a rest, the clothoid's entry is less curved than the Reeds-Shepp arc); the timing keeps
#: omega_r and alpha_r within the limits whatever the curvature.
KAPPA_OVERSHOOT = 1.5
#: Sharpness factors tried in turn on a chunk that does not smooth at the default sharpness (sharper
#: clothoids stay closer to the Reeds-Shepp path; the timing slows down through them).
SHARPER = (1.0, 2.0, 4.0, 8.0)
#: Relative tolerance of the limit checks on the samples.
VERIFY_RTOL = 1e-6
#: Sample period of the verification [s].
VERIFY_DT = 0.01


def default_sharpness(limits: Limits, rho: float) -> float:
    """[1/m^2] clothoid sharpness: the largest at which the arc speed min(v_max, omega_max rho) can be kept
    through a clothoid (sharpness * v^2 = SHARPNESS_SHARE * alpha_max)."""
    v_arc = min(limits.v_max, limits.omega_max * rho)
    return SHARPNESS_SHARE * limits.alpha_max / (v_arc * v_arc)


def _junctions(segments: list[Segment]) -> list[int]:
    return [i for i in range(len(segments) - 1) if segments[i].direction == segments[i + 1].direction]


def smooth_certified(
    start,
    goal,
    segments: list[Segment],
    world: Map | None,
    sigma: float,
    kappa_max: float,
    max_deviation: float = DEFAULT_MAX_DEVIATION,
    breaks: Sequence[int] = (),
    keep_cuts: bool = False,
) -> tuple[list[Piece], float, int, list[float]]:
    """Smoothed pieces, their deviation [m], the number of junctions left sharp and the arc length [m]
    along the pieces of each cut at ``breaks`` (in order).  With ``keep_cuts`` every cut is a junction
    of two pieces (the straight halves on either side stay two pieces: a speed cap may change there).

    The path is cut at ``breaks`` (indices into ``segments``: a cut before each; both sides of a cut
    must be straight), then in the middle of its long straights
    (:func:`planner.smoothing.smooth.split_at_anchors`), and each chunk is smoothed and certified on its
    own, so a correction stays local and the pose at every cut is kept exactly (the vias of a
    through-pose goal, :mod:`planner.via`).  ``segments`` must be collision-free already (they are the
    last resort).
    """
    pieces: list[Piece] = []
    dev = 0.0
    sharp = 0
    cuts: list[float] = []
    merged: list[Piece] = []  # with keep_cuts: the chunks before the last cut, each merged on its own
    bounds = [0, *sorted(set(int(b) for b in breaks if 0 < b < len(segments))), len(segments)]
    poses = end_poses(start, segments)
    for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
        if lo == hi:
            continue
        if lo > 0:
            cuts.append(float(sum(p.length for p in merged) + sum(p.length for p in pieces)))
            if keep_cuts:
                merged, pieces = merged + merge_pieces(pieces), []
        for c_start, c_end, segs in split_at_anchors(poses[lo], segments[lo:hi], ANCHOR_MIN):
            p, d, k = _smooth_chunk(c_start, c_end, segs, world, sigma, kappa_max, max_deviation)
            pieces.extend(p)
            dev = max(dev, d)
            sharp += k
    return merged + merge_pieces(pieces), dev, sharp, cuts


def _try_smooth(start, goal, segments, world, sigma, kappa_max, max_deviation, cuts=frozenset()):
    """(pieces, deviation, collision) of one smoothing attempt; pieces None when it failed."""
    pieces = smooth_segments(start, goal, segments, sigma, kappa_max, cuts=cuts)
    if pieces is None:
        return None, math.inf, False
    dev = deviation(start, segments, pieces)
    if dev > max_deviation:
        return None, dev, False
    if world is not None and not pieces_are_free(world, start, pieces):
        return pieces, dev, True
    return pieces, dev, False


def _smooth_chunk(start, goal, segments, world, sigma, kappa_max, max_deviation, split: bool = True):
    """Smooth one chunk: at the sharpness ``sigma``, then sharper (SHARPER), then cut at every straight
    (parts smoothed alike), then leaving junctions sharp one at a time.  Returns (pieces, deviation,
    junctions left sharp)."""
    collided = None
    for factor in SHARPER:
        pieces, dev, hit = _try_smooth(start, goal, segments, world, sigma * factor, kappa_max, max_deviation)
        if pieces is not None and not hit:
            return pieces, dev, 0
        if hit and collided is None:
            collided = pieces
    if split:
        parts = split_at_anchors(start, segments, 0.0)
        if len(parts) > 1:
            out: list[Piece] = []
            dev = 0.0
            sharp = 0
            for c_start, c_end, segs in parts:
                p, d, k = _smooth_chunk(c_start, c_end, segs, world, sigma, kappa_max, max_deviation, False)
                out.extend(p)
                dev, sharp = max(dev, d), sharp + k
            return out, dev, sharp
    joints = _junctions(segments)
    cuts: set[int] = set()
    while True:
        remaining = [j for j in joints if j not in cuts]
        if not remaining:
            break
        j = _nearest_junction(world, start, segments, collided, remaining) if collided is not None else None
        if j is None:  # leave sharp the junction next to the shortest segment
            j = min(remaining, key=lambda i: min(segments[i].length, segments[i + 1].length))
        cuts.add(j)
        for factor in SHARPER:
            pieces, dev, hit = _try_smooth(
                start, goal, segments, world, sigma * factor, kappa_max, max_deviation, frozenset(cuts)
            )
            if pieces is not None and not hit:
                return pieces, dev, len(cuts)
            collided = pieces if hit else collided
    return segments_to_pieces(segments), 0.0, len(joints)


def _nearest_junction(world: Map, start, segments, pieces, remaining: list[int]) -> int | None:
    """The remaining junction closest (in x, y) to the point of least clearance on the smoothed path."""
    if not remaining:
        return None
    from planner.geometry import end_poses

    poses = sample_pieces(start, pieces, 0.5 * world.resolution)[0]
    c = world.footprint_clearance(poses[:, 0], poses[:, 1], poses[:, 2])
    worst = poses[int(np.argmin(c)), :2]
    ends = end_poses(start, segments)[1:-1]  # junction i sits at ends[i]
    return min(remaining, key=lambda i: float(np.hypot(*(ends[i, :2] - worst))))


def verify(ref: CCTrajectory, limits: Limits, v_caps: np.ndarray | None = None) -> None:
    """Check the limits (and ``v_caps``, shape (len(ref.pieces),) [m/s], each piece's speed cap; None:
    none) and the continuity of v_r, omega_r on dense samples; raise AssertionError-free ``ValueError``
    naming the first violation."""
    if ref.duration <= 0.0:
        return
    n = max(2, math.ceil(ref.duration / VERIFY_DT))
    t = np.linspace(0.0, ref.duration, n + 1)
    knots = ref.segment_times
    t = np.unique(
        np.concatenate([t, knots, np.clip(knots - 1e-9, 0, None), np.clip(knots + 1e-9, None, ref.duration)])
    )
    v, omega, a, alpha = ref.rates(t)  # as ref.sample(t) gives them (the poses are not needed here)
    checks = (
        ("v_max", np.abs(v), limits.v_max),
        ("omega_max", np.abs(omega), limits.omega_max),
        ("a_max", np.abs(a), limits.a_max),
        ("alpha_max", np.abs(alpha), limits.alpha_max),
    )
    for name, vals, lim in checks:
        if not np.all(np.isfinite(vals)) or float(np.max(vals)) > lim * (1 + VERIFY_RTOL) + 1e-12:
            raise ValueError(f"trajectory exceeds {name}: {float(np.max(vals)):.6g} > {lim:.6g}")
    if v_caps is not None:
        piece = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, len(v_caps) - 1)
        over = np.abs(v) - np.asarray(v_caps, dtype=float)[piece] * (1 + VERIFY_RTOL) - 1e-12
        if np.any(over > 0.0):
            k = int(np.argmax(over))
            raise ValueError(f"trajectory exceeds its leg's speed cap: {abs(float(v[k])):.6g} > "
                             f"{float(v_caps[piece[k]]):.6g} at t = {float(t[k]):.3f} s")
    # continuity: between consecutive samples |dv| <= a_max dt, |domega| <= alpha_max dt (plus rounding)
    dt = np.diff(t)
    for name, vals, rate in (("v_r", v, limits.a_max), ("omega_r", omega, limits.alpha_max)):
        jump = np.abs(np.diff(vals)) - rate * dt * (1 + VERIFY_RTOL)
        if np.any(jump > 1e-7):
            raise ValueError(f"{name} jumps by {float(np.max(jump)):.3g} somewhere")
    end = piece_starts(ref.start, ref.pieces)[-1]
    if math.hypot(end[0] - ref.goal[0], end[1] - ref.goal[1]) > 1e-6:
        raise ValueError("the pieces do not end at the goal")


def cc_reference(
    start,
    goal,
    segments: list[Segment],
    limits: Limits,
    rho: float,
    world: Map | None = None,
    sharpness: float | None = None,
    max_deviation: float = DEFAULT_MAX_DEVIATION,
    info: dict | None = None,
    max_duration: float | None = None,
    breaks: Sequence[int] = (),
    leg_v_max: Sequence[float] | None = None,
) -> CCTrajectory:
    """The curvature-continuous reference along a (collision-free) Reeds-Shepp path.

    Parameters
    ----------
    start, goal : (x [m], y [m], theta [rad])
    segments : list of Segment
        Collision-free path from start to goal.
    limits : Limits
    rho : float
        [m] turning radius of ``segments`` (arcs may take up to 1/rho).
    world : Map, optional
        The swept footprint of the smoothed path is certified against it.
    sharpness : float, optional
        [1/m^2] clothoid sharpness, default :func:`default_sharpness`.
    max_deviation : float
        [m] largest accepted distance from the Reeds-Shepp path.
    info : dict, optional
        Extras stored in the trajectory (``plan`` in its JSON).
    max_duration : float, optional
        [s] a timed reference longer than this raises ReferenceTooLong before it is verified (the
        verification samples it every :data:`VERIFY_DT`).
    breaks : sequence of int
        Indices into ``segments`` where the path is cut before smoothing, the pose there kept exactly
        (:func:`smooth_certified`); both sides of a cut straight.
    leg_v_max : sequence of float, optional
        [m/s] the speed cap of each stretch between the cuts (``len(breaks) + 1`` of them, each at most
        ``limits.v_max``; :mod:`planner.caps`); None: ``limits.v_max`` throughout.

    Raises
    ------
    planner.timing.segment.TimingError, ValueError
        Timing or verification failed (not expected; signals a bug).
    planner.errors.ReferenceTooLong
        Longer than ``max_duration``.
    """
    sigma = default_sharpness(limits, rho) if sharpness is None else float(sharpness)
    kappa_max = KAPPA_OVERSHOOT / rho
    pieces, dev, sharp, cuts = smooth_certified(start, goal, segments, world, sigma, kappa_max,
                                                max_deviation, breaks, keep_cuts=leg_v_max is not None)
    v_caps = _piece_caps(pieces, cuts, leg_v_max)
    profiles = time_pieces(pieces, limits, v_caps)
    extra = dict(info or {})
    extra.update({"sharpness": sigma, "sharp_junctions": sharp})
    ref = CCTrajectory(start, goal, pieces, profiles, limits, rho, segments, dev, extra)
    if max_duration is not None:
        check_duration(float(ref.duration), max_duration, segments)
    verify(ref, limits, v_caps)
    return ref


def _piece_caps(pieces: list[Piece], cuts: list[float],
                leg_v_max: Sequence[float] | None) -> np.ndarray | None:
    """[m/s] each piece's speed cap, shape (len(pieces),): the least of ``leg_v_max`` over its span, the
    stretches changing at ``cuts`` [m] (:func:`planner.caps.span_caps`); None without caps."""
    return None if leg_v_max is None else span_caps(cuts, leg_v_max, [p.length for p in pieces])
