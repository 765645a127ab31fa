"""Safe-interval scheduling of one timed path against the reservations already made (no I/O).

Prioritised planning, first come first served: the reservations made before are fixed, the new goal's
path is fixed, and what is chosen is *when* the reference cart travels each run between two of its rest
points (:func:`planner.reference.held.rest_boundaries`).  This is Safe Interval Path Planning (Phillips &
Likhachev 2011) on a one-dimensional graph: the states are (rest point i, slice), a rest point may be
occupied only in the slices where its footprint is free (its safe intervals), and an edge is a run
departing at a grid time whose swept capsules are free, optionally time-scaled by a factor f (slower
timing).  One forward sweep over the slices gives every reachable arrival at every rest point; the
earliest arrival at the goal from which the goal stays free for ever (every reservation ends static)
is taken; backtracking then takes at each rest point the latest arrival compatible with the chosen
departure, so waiting is moved as early in the path as it can go (at the start when possible).
Departures after the first wait are on the slice grid, so the
result is optimal up to one slice per rest point.  The chosen holds and scales are written into a
:class:`planner.reference.held.HeldReference`, whose own track is then checked exactly (the certificate).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planner.reference.held import HeldReference, rest_boundaries
from planner.reference.trajectory import ReferenceTrajectory
from traffic.geometry import capsule_gap, chunk_discs, point_segment_distance, stray_bound
from traffic.reservations import Grid, Track, reference_track

#: Extra radius [m] of the new cart's capsules in the search, so the exact certificate of the result
#: (sampled through the held reference, rounding differently) cannot flip at a touching contact.
SEARCH_SLACK = 1e-7
#: Largest search window [slices].
MAX_WINDOW = 40_000
#: Slices per bounding disc at each level of the run checks' broad phase (each divides the one before; the
#: first is the broad phase proper, below the last the slice pairs are tested exactly).
NARROW_LEVELS = (16, 4, 1)
#: Slice pairs tested exactly at once.
PAIR_BATCH = 65_536
#: [m] two chunks count as apart or as all meeting only this far beyond the bound (so rounding cannot make
#: an exact test of one of their slice pairs disagree).
DISC_SLACK = 1e-9


@dataclass(frozen=True)
class Timing:
    """A conflict-free timing of a path: holds before each run [s], time scales of each run, arrival [s]."""

    holds: tuple[float, ...]
    scales: tuple[float, ...]
    arrival: float  # [s] absolute time at which the reference cart is at rest at the goal


def direct_conflicts(
    track: Track, others: Sequence[tuple[str, Track]], k_from: int
) -> list[tuple[str, float, int]]:
    """(robot, gap [m], slice) of every other track the given one meets from ``k_from`` on (the static ones,
    a region's capsules, in one call: :func:`traffic.reservations.track_gap` for each, vectorised).

    The moving tracks pass a broad phase first (:func:`_near_slices`): a track is tested exactly in the
    slices where one of its pieces comes near one of ``track``'s only, with the answer :func:`track_gap`
    gives (in every other slice the two capsules are apart)."""
    out = []
    static = [(robot, tr) for robot, tr in others if tr.is_static]
    moving = [(robot, tr) for robot, tr in others if not tr.is_static]
    which, ks = _near_slices(track, [tr for _, tr in moving], k_from)
    if ks.size:
        sa, ra = track.capsules(ks)
        cut = np.flatnonzero(np.diff(which)) + 1  # each track's slices: which is sorted
        starts = np.concatenate([[0], cut])
        parts = [moving[int(i)][1].capsules(k) for i, k in zip(which[starts], np.split(ks, cut), strict=True)]
        sb = np.concatenate([p[0] for p in parts])
        rb = np.concatenate([p[1] for p in parts])
        gap = capsule_gap(sa, ra, sb, rb)
        least = np.minimum.reduceat(gap, starts)  # per track, and its first slice (track_gap's argmin)
        seg = np.repeat(np.arange(starts.size), np.diff(np.concatenate([starts, [gap.size]])))
        hit = np.flatnonzero(gap == least[seg])
        _, first = np.unique(seg[hit], return_index=True)
        for j, i in enumerate(hit[first].tolist()):
            if least[j] <= 0.0:
                out.append((moving[int(which[i])][0], float(least[j]), int(ks[i])))
    if static:
        lo = k_from  # track_gap's window against a track held at every slice
        hi = max(track.k1, lo) + 1
        seg, rad = track.window(lo, hi - lo)
        caps = np.stack([tr.head for _, tr in static])
        rads = np.array([tr.head_radius for _, tr in static])
        gap = capsule_gap(seg[:, None], rad[:, None], caps[None], rads[None])  # (slices, static tracks)
        first = np.argmin(gap, axis=0)
        for j in np.flatnonzero(gap[first, np.arange(len(static))] <= 0.0):
            out.append((static[j][0], float(gap[first[j], j]), lo + int(first[j])))
    return out


def _near_slices(track: Track, others: Sequence[Track], k_from: int) -> tuple[np.ndarray, np.ndarray]:
    """(which, slices): the slices, sorted by track then slice, in which a piece of ``others[which]``
    (:meth:`Track.pieces`) and one of ``track``'s are held together from ``k_from`` on with their bounding
    discs meeting (with :data:`DISC_SLACK`), within :func:`track_gap`'s window of the two tracks (a slice
    before it stands for it: both tracks are in their heads; one after it likewise in their tails).  In any
    other slice from ``k_from`` on the two capsules are apart."""
    none = np.zeros(0, dtype=np.int64)
    if not others:
        return none, none
    a_lo, a_hi, a_c, a_r = track.pieces(NARROW_LEVELS[0])
    parts = [tr.pieces(NARROW_LEVELS[0]) for tr in others]
    b_lo = np.concatenate([p[0] for p in parts])
    b_hi = np.concatenate([p[1] for p in parts])
    b_c = np.concatenate([p[2] for p in parts])
    b_r = np.concatenate([p[3] for p in parts])
    owner = np.repeat(np.arange(len(others)), [p[0].shape[0] for p in parts])
    a_lo = np.maximum(a_lo, float(k_from))
    # first the pieces held from k_from on within reach of the box of all of track's discs
    box_lo = (a_c - a_r[:, None]).min(axis=0) - DISC_SLACK
    box_hi = (a_c + a_r[:, None]).max(axis=0) + DISC_SLACK
    cand = np.flatnonzero(
        (b_hi > k_from)
        & np.all(b_c + b_r[:, None] >= box_lo, axis=1)
        & np.all(b_c - b_r[:, None] <= box_hi, axis=1)
    )
    b_lo, b_hi, b_c, b_r, owner = b_lo[cand], b_hi[cand], b_c[cand], b_r[cand], owner[cand]
    x = np.maximum(a_lo[:, None], b_lo[None, :])  # (pa, pb) [slices] the common slices x <= k < y
    y = np.minimum(a_hi[:, None], b_hi[None, :])
    d = np.hypot(a_c[:, None, 0] - b_c[None, :, 0], a_c[:, None, 1] - b_c[None, :, 1])
    ia, ib = np.nonzero((x < y) & (d <= a_r[:, None] + b_r[None, :] + DISC_SLACK))
    if ia.size == 0:
        return none, none
    x, y, who = x[ia, ib], y[ia, ib], owner[ib]
    k0 = np.array([tr.k0 for tr in others], dtype=np.int64)[who]
    k1 = np.array([tr.k1 for tr in others], dtype=np.int64)[who]
    lo = np.maximum(k_from, np.minimum(track.k0, k0) - 1)  # track_gap's window [lo, hi) of each pair
    hi = np.maximum(np.maximum(track.k1, k1), lo) + 1
    xs = np.minimum(np.maximum(x, lo), hi - 1).astype(np.int64)
    ys = np.maximum(np.minimum(y, hi), xs + 1).astype(np.int64)
    n = ys - xs
    first = np.concatenate([[0], np.cumsum(n)[:-1]])
    ks = np.repeat(xs - first, n) + np.arange(int(n.sum()))  # every slice of every range
    who = np.repeat(who, n)
    span = int(ks.max() - ks.min()) + 1
    key = np.unique(who * span + (ks - ks.min()))  # sorted by track, then slice, each once
    return key // span, key % span + ks.min()


class StackedTracks:
    """Several tracks' capsules in flat arrays, seen from window slice 0 = absolute slice ``lo``, so that a
    run's check is a fixed number of array operations whatever the number of tracks.

    Parameters
    ----------
    tracks : sequence of Track
    lo : int
        [slices] absolute slice of window slice 0.
    length : int
        [slices] window length.
    levels : tuple of int
        Slices per bounding disc at each level (:data:`NARROW_LEVELS`).
    """

    def __init__(self, tracks: Sequence[Track], lo: int, length: int, levels: tuple[int, ...] = ()) -> None:
        levels = levels or NARROW_LEVELS
        n = len(tracks)
        self.length = int(length)
        self.h0 = np.array([tr.k0 - lo for tr in tracks], dtype=np.int64)  # (N,) window slice of motion start
        self.n = np.array([tr.k1 - tr.k0 for tr in tracks], dtype=np.int64)  # (N,) motion slices
        self.l0 = np.maximum(0, -self.h0)  # (N,) first track-local motion slice in the window
        self.l1 = np.minimum(self.n, self.length - self.h0)  # (N,) end of those
        self.radius = np.array([tr.radius for tr in tracks], dtype=float)  # (N,) [m] motion capsule radius
        # head (window slices j < h0) and tail (j >= h0 + n) capsules: (2N, 2, 2) [m], radii (2N,) [m]
        caps = [tr.head for tr in tracks] + [tr.tail for tr in tracks]
        self.caps = np.array(caps, dtype=float).reshape(-1, 2, 2)
        radii = [tr.head_radius for tr in tracks] + [tr.tail_radius for tr in tracks]
        self.cap_r = np.array(radii, dtype=float)
        self.cap_lo = np.concatenate([np.zeros(n, dtype=np.int64), np.maximum(self.h0 + self.n, 0)])
        self.cap_hi = np.concatenate(
            [np.minimum(self.h0, self.length), np.full(n, self.length, dtype=np.int64)]
        )
        moving = [i for i in range(n) if tracks[i].k1 > tracks[i].k0 and self.l1[i] > self.l0[i]]
        self.off = np.zeros(n, dtype=np.int64)  # (N,) offset of each track's motion slices in segs
        sizes = [int(self.n[i]) for i in moving]
        self.off[moving] = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64) if moving else []
        self.segs = (  # (S, 2, 2) [m] every motion chord
            np.concatenate([tracks[i].segs for i in moving]) if moving else np.zeros((0, 2, 2))
        )
        # per level: disc centres (C, 2) [m], radii (C,) [m] (capsule radius included), track (C,), and the
        # offset of each track's first disc (N,)
        self.discs: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        for size in levels:
            cs = [tracks[i].chunk_discs(size) for i in moving]
            counts = [c[0].shape[0] for c in cs]
            first = np.zeros(n, dtype=np.int64)
            if moving:
                first[moving] = np.concatenate([[0], np.cumsum(counts)[:-1]])
                centres = np.concatenate([c[0] for c in cs])
                radii = np.concatenate([c[1] for c in cs])
                owner = np.repeat(np.asarray(moving, dtype=np.int64), counts)
            else:
                centres, radii, owner = np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=np.int64)
            self.discs.append((centres, radii, owner, first))
        self.levels = levels


def _motion_free(
    template: np.ndarray,
    r_me: float,
    st: StackedTracks,
    q_lo: int = 0,
    q_hi: int | None = None,
    care: np.ndarray | None = None,
) -> np.ndarray:
    """free[q]: the run's capsules ``template`` (m, 2, 2), departing at window slice q, meet no track.

    Only the departures ``q_lo <= q < q_hi`` (and, when given, where ``care`` (length,) is True) are tested
    (the others are False): the ones a timing within the horizon can use.  Head and tail capsules forbid
    ranges of departures (difference array): a template slice s meeting a capsule held in window slices
    [j_lo, j_hi) forbids the departures [j_lo - s, j_hi - s).  Motion slices are paired with template
    slices through a hierarchy of bounding discs (:func:`_pair_hits`), which drops a pair of chunks as soon
    as every departure it could forbid is forbidden already or not asked.
    """
    m = template.shape[0]
    length = st.length
    q_hi = length if q_hi is None else min(q_hi, length)
    want = np.zeros(length, dtype=bool)  # the departures asked
    want[max(q_lo, 0) : max(min(q_hi, length - m), 0)] = True  # the arrival q + m lies in the window
    if care is not None:
        want &= care
    if not want.any():
        return want
    diff = np.zeros(length + 1, dtype=np.int64)  # difference array of forbidden departure ranges
    hits = np.zeros(length, dtype=bool)
    live = np.flatnonzero(st.cap_hi > st.cap_lo)  # the held capsules within the window
    if live.size:
        # broad phase: template chunks (discs) near a held capsule (its disc), then their slices exactly
        size = st.levels[0]
        t_c, t_r = _template_discs(template, r_me, size)
        caps = st.caps[live]
        centre = 0.5 * (caps[:, 0] + caps[:, 1])
        reach = st.cap_r[live] + 0.5 * np.hypot(*(caps[:, 1] - caps[:, 0]).T)
        d = np.hypot(t_c[:, None, 0] - centre[None, :, 0], t_c[:, None, 1] - centre[None, :, 1])
        a, c = np.nonzero(d <= t_r[:, None] + reach[None, :] + DISC_SLACK)
        k = np.repeat(a * size, size) + np.tile(np.arange(size), a.size)
        c = live[np.repeat(c, size)]
        k, c = k[k < m], c[k < m]
        g = capsule_gap(template[k], r_me, st.caps[c], st.cap_r[c])
        k, c = k[g <= 0.0], c[g <= 0.0]
        np.add.at(diff, np.maximum(st.cap_lo[c] - k, 0), 1)
        np.add.at(diff, np.maximum(st.cap_hi[c] - k, 0), -1)
    held = np.cumsum(diff)[:length] > 0  # forbidden by the held capsules
    if st.segs.shape[0] and (want & ~held).any():  # some departure asked is still open
        _pair_hits(template, r_me, st, diff, hits, ~want | held)
    forbidden = (np.cumsum(diff)[:length] > 0) | hits
    return want & ~forbidden


def _settled(diff: np.ndarray, hits: np.ndarray, skip: np.ndarray) -> np.ndarray:
    """Prefix counts (length + 1,) of the departures already settled: forbidden (``diff``'s ranges,
    ``hits``) or not asked (``skip``)."""
    done = (np.cumsum(diff)[: hits.shape[0]] > 0) | hits | skip
    return np.concatenate([[0], np.cumsum(done)])


def _pair_hits(
    template: np.ndarray,
    r_me: float,
    st: StackedTracks,
    diff: np.ndarray,
    hits: np.ndarray,
    skip: np.ndarray,
) -> None:
    """Mark the departures at which a template slice s meets a motion slice j of a track (q = h0 + j - s).

    Pairs of chunks (:data:`NARROW_LEVELS` slices) are classified by their bounding discs (centre distance
    d, radii with the capsule radii R_t, R_r): apart when d > R_t + R_r (no pair of their capsules meets);
    all meeting when d + R_t + R_r <= 2 (r_me + r) (every point of one chunk's chords lies within r_me + r
    of every point of the other's, so every pair meets), and then the whole range of departures
    h0 + j - s of the two chunks is forbidden at once; otherwise the pair is split into the chunk pairs of
    the next level, and below the last level the slice pairs are tested exactly
    (:func:`traffic.geometry.capsule_gap`).  Both disc tests keep :data:`DISC_SLACK` on the safe side, so
    rounding cannot make them disagree with an exact test.  A pair whose departures are all settled
    (forbidden already, or in ``skip`` (length,): not asked) is dropped at once: it can change nothing
    asked.  ``diff``: difference array of forbidden departures (length + 1,), ``hits``: forbidden
    departures (length,), both updated in place.
    """
    m = template.shape[0]
    length = st.length
    levels = st.levels
    t_c, t_r = _template_discs(template, r_me, levels[0])
    c_c, c_r, owner, first0 = st.discs[0]
    # the track chunks a departure asked can meet: held in a window slice q + s (q asked, s < m), their disc
    # within reach of the template's bounding box
    asked = np.flatnonzero(~skip)
    if asked.size == 0:
        return
    size = levels[0]
    start = st.h0[owner] + (np.arange(owner.size) - first0[owner]) * size  # window slice of each chunk
    lo_box = (template.min(axis=(0, 1)) - r_me)[None, :]
    hi_box = (template.max(axis=(0, 1)) + r_me)[None, :]
    reach = c_r[:, None] + DISC_SLACK
    cand = np.flatnonzero(
        (start + size > asked[0])
        & (start < asked[-1] + m)
        & np.all(c_c + reach >= lo_box, axis=1)
        & np.all(c_c - reach <= hi_box, axis=1)
    )
    c_c, c_r = c_c[cand], c_r[cand]
    d = np.hypot(t_c[:, None, 0] - c_c[None, :, 0], t_c[:, None, 1] - c_c[None, :, 1])
    a, c = np.nonzero(d <= t_r[:, None] + c_r[None, :] + DISC_SLACK)  # template chunk, candidate chunk
    c = cand[c]  # global track chunk
    tid = owner[c]
    b = c - first0[tid]  # track-local chunk
    for level, size in enumerate(levels):
        if a.size == 0:
            return
        t_c, t_r = (t_c, t_r) if level == 0 else _template_discs(template, r_me, size)
        c_c, c_r, _, first = st.discs[level]
        s_lo, s_hi = a * size, np.minimum((a + 1) * size, m)
        j_lo, j_hi = np.maximum(b * size, st.l0[tid]), np.minimum((b + 1) * size, st.l1[tid])
        h0 = st.h0[tid]
        # the departures h0 + j - s of the two chunks: one contiguous range, clipped to the window
        lo_q = np.minimum(np.maximum(h0 + j_lo - (s_hi - 1), 0), length)
        hi_q = np.minimum(np.maximum(h0 + j_hi - s_lo, 0), length)
        done = _settled(diff, hits, skip)
        ok = (s_hi > s_lo) & (j_hi > j_lo) & (done[hi_q] - done[lo_q] < hi_q - lo_q)
        a, b, tid, lo_q, hi_q = a[ok], b[ok], tid[ok], lo_q[ok], hi_q[ok]
        g = first[tid] + b
        reach = t_r[a] + c_r[g]
        d = np.hypot(t_c[a, 0] - c_c[g, 0], t_c[a, 1] - c_c[g, 1])
        full = d + reach <= 2.0 * (r_me + st.radius[tid]) - DISC_SLACK
        if full.any():  # every pair meets: the whole range is forbidden
            np.add.at(diff, lo_q[full], 1)
            np.add.at(diff, hi_q[full], -1)
        split = (d <= reach + DISC_SLACK) & ~full
        a, b, tid = a[split], b[split], tid[split]
        f = size // (levels[level + 1] if level + 1 < len(levels) else 1)
        u = np.arange(f)
        a = np.repeat(a * f, f * f) + np.tile(np.repeat(u, f), a.size)
        b = np.repeat(b * f, f * f) + np.tile(u, f * tid.size)
        tid = np.repeat(tid, f * f)
        if level + 1 < len(levels):  # children past the end of a track's last chunk
            nxt = levels[level + 1]
            keep = (a * nxt < m) & (b * nxt < st.n[tid])
            a, b, tid = a[keep], b[keep], tid[keep]
    # slice pairs: the exact test, in batches, each dropping the pairs the ones before it settled
    ok = (a < m) & (b >= st.l0[tid]) & (b < st.l1[tid])
    a, b, tid = a[ok], b[ok], tid[ok]
    q = st.h0[tid] + b - a
    ok = (q >= 0) & (q < length)
    a, b, tid, q = a[ok], b[ok], tid[ok], q[ok]
    settled = (np.cumsum(diff)[:length] > 0) | hits | skip
    for c0 in range(0, a.size, PAIR_BATCH):
        batch = slice(c0, c0 + PAIR_BATCH)
        open_ = ~settled[q[batch]]
        s, j, t, qq = a[batch][open_], b[batch][open_], tid[batch][open_], q[batch][open_]
        gap = capsule_gap(template[s], r_me, st.segs[st.off[t] + j], st.radius[t])
        meet = qq[gap <= 0.0]
        hits[meet] = True
        settled[meet] = True


def _template_discs(template: np.ndarray, r_me: float, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Bounding discs of the template's chunks of ``size`` slices: centres (c, 2) [m], radii (c,) [m]
    (the capsule radius ``r_me`` included)."""
    c, r = chunk_discs(template, size)
    return c, r + r_me


def _present(arr: np.ndarray, free: np.ndarray) -> np.ndarray:
    """present[j] = free[j] and (arr[j] or present[j - 1]): at the rest point during slice j."""
    idx = np.arange(arr.shape[0])
    block_start = np.maximum.accumulate(np.where(~free, idx + 1, 0))
    last_arr = np.maximum.accumulate(np.where(arr & free, idx, -1))
    return free & (last_arr >= block_start)


def search(
    ref: ReferenceTrajectory,
    t0: float,
    others: Sequence[tuple[str, Track]],
    grid: Grid,
    base_radius: float,
    horizon: float,
    factors: Sequence[float] = (1.0,),
) -> Timing | None:
    """The earliest conflict-free timing of ``ref`` started at ``t0`` [s], or None within ``horizon`` [s].

    Parameters
    ----------
    ref : ReferenceTrajectory
        The path as planned (its own timing, rest to rest between rest points).
    t0 : float
        [s] absolute time of the reference's t = 0 (the cart is at its start from then).
    others : sequence of (robot, Track)
        The reservations to respect.
    grid : Grid
    base_radius : float
        [m] the new cart's footprint circumradius + margin.
    horizon : float
        [s] most delay accepted (arrival - t0 - ref.duration).
    factors : sequence of float
        Time scales in (0, 1] a run may be travelled with, 1.0 first (preferred on ties).
    """
    return RunSearch(ref, t0, others, grid, base_radius, horizon, factors).timing(factors)


def _point_free(p: np.ndarray, r_me: float, st: StackedTracks) -> np.ndarray:
    """free[j] (length,): the disc of radius ``r_me`` [m] about ``p`` (2,) [m] meets no track's capsule of
    window slice j.  The held capsules forbid their slice ranges; of the motion slices only those of chunks
    whose bounding disc (:data:`NARROW_LEVELS`' first level) comes within reach are tested exactly."""
    length = st.length
    diff = np.zeros(length + 1, dtype=np.int64)
    live = np.flatnonzero(st.cap_hi > st.cap_lo)
    if live.size:
        caps = st.caps[live]
        g = point_segment_distance(p, caps[:, 0], caps[:, 1]) - st.cap_r[live] - r_me
        c = live[g <= 0.0]
        np.add.at(diff, st.cap_lo[c], 1)
        np.add.at(diff, st.cap_hi[c], -1)
    forbidden = np.cumsum(diff)[:length] > 0
    if st.segs.shape[0]:
        size = st.levels[0]
        c_c, c_r, owner, first = st.discs[0]
        near = np.flatnonzero(np.hypot(c_c[:, 0] - p[0], c_c[:, 1] - p[1]) <= c_r + r_me + DISC_SLACK)
        if near.size:
            tid = owner[near]
            j = np.repeat((near - first[tid]) * size, size) + np.tile(np.arange(size), near.size)
            tid = np.repeat(tid, size)
            ok = (j >= st.l0[tid]) & (j < st.l1[tid])
            j, tid = j[ok], tid[ok]
            seg = st.segs[st.off[tid] + j]
            g = point_segment_distance(p, seg[:, 0], seg[:, 1]) - st.radius[tid] - r_me
            meet = g <= 0.0
            forbidden[st.h0[tid[meet]] + j[meet]] = True
    return ~forbidden


class RunSearch:
    """The search of one path's timing (:func:`search`), built once for the widest set of time scales and
    asked for the timing of any subset of them (the schedule asks for holds alone, then for slower runs).

    What both stages share is computed once: the window of the reservations (:class:`StackedTracks`), the
    free slices of every rest point, each run's capsules at each time scale, and the departures found free
    for them (a stage that asks departures another has answered reads them).  The window is the one the
    slowest scale needs; a stage with faster scales only would have used a shorter one, but every slice
    beyond it lies past the stage's latest arrival and after every reservation has come to rest, so the
    answer is the same.

    Parameters
    ----------
    ref, t0, others, grid, base_radius, horizon
        As :func:`search`.
    factors : sequence of float
        Every time scale a stage may ask for.
    """

    def __init__(
        self,
        ref: ReferenceTrajectory,
        t0: float,
        others: Sequence[tuple[str, Track]],
        grid: Grid,
        base_radius: float,
        horizon: float,
        factors: Sequence[float] = (1.0,),
    ) -> None:
        self.ref = ref
        self.t0 = float(t0)
        self.grid = grid
        rests = rest_boundaries(ref)
        self.n_runs = len(rests) - 1
        if self.n_runs <= 0:
            return
        seg_t = ref.segment_times
        self.run_t0 = np.array([seg_t[r] for r in rests])  # [s] rest times on the base reference
        self.durations = np.diff(self.run_t0)
        rest_xy = ref.sample(self.run_t0)
        rest_pts = np.column_stack([rest_xy.x, rest_xy.y])  # (n_runs + 1, 2)
        lim = ref.limits
        self.r_me = base_radius + stray_bound(grid.dt, lim.v_max, lim.a_max, lim.omega_max) + SEARCH_SLACK
        self.lo = lo = grid.index(t0)
        length = int(math.ceil((ref.duration / min(factors) + horizon) / grid.dt)) + 2 * self.n_runs + 3
        if others:
            length = max(length, max(tr.k1 for _, tr in others) - lo + 2)
        self.length = length = min(length, MAX_WINDOW)
        tracks = [tr for _, tr in others]
        self.stacked = StackedTracks(tracks, lo, length) if tracks else None
        if self.stacked is None:
            self.rest_free = [np.ones(length, dtype=bool) for _ in rest_pts]
        else:
            self.rest_free = [_point_free(p, self.r_me, self.stacked) for p in rest_pts]
        goal_free = self.rest_free[self.n_runs]
        self.suffix_free = np.logical_and.accumulate(goal_free[::-1])[::-1]  # free at the goal from then on
        # [slices] the last arrival within the horizon
        self.latest = int(math.floor((t0 + ref.duration + horizon - grid.time(lo)) / grid.dt))
        # no arrival within the horizon from which the goal stays free: no timing at any scale
        self.hopeless = not self.suffix_free[: max(self.latest + 1, 0)].any()
        self.aligned = abs(grid.time(lo) - t0) <= 1e-9
        self._templates: dict[tuple[int, float], np.ndarray] = {}
        self._answered: dict[tuple[int, float], tuple[np.ndarray, np.ndarray]] = {}  # asked, free

    def slices(self, i: int, f: float) -> int:
        """[slices] run i at time scale f."""
        return max(1, int(math.ceil(self.durations[i] / f / self.grid.dt - 1e-9)))

    def template(self, i: int, f: float) -> np.ndarray:
        """Run i's capsules (m, 2, 2) [m] per slice after a departure on the grid, at time scale f."""
        key = (i, f)
        if key not in self._templates:
            m = self.slices(i, f)
            span = self.durations[i] / f
            tau = np.minimum(np.arange(m + 1) * self.grid.dt, span)
            s = self.ref.sample(self.run_t0[i] + f * tau)
            pts = np.column_stack([s.x, s.y])
            self._templates[key] = np.stack([pts[:-1], pts[1:]], axis=1)
        return self._templates[key]

    def free(self, i: int, f: float, want: np.ndarray) -> np.ndarray:
        """free[q] (length,): run i at time scale f departs at q without meeting a track, for the departures
        ``want`` (length,) asks (False elsewhere); what an earlier call answered is not tested again."""
        key = (i, f)
        m = self.slices(i, f)
        if self.stacked is None:
            free = np.ones(self.length, dtype=bool)
            free[max(0, self.length - m) :] = False
            return free & want
        none = np.zeros(self.length, dtype=bool)
        asked, free = self._answered.get(key, (none, none))
        need = want & ~asked
        if need.any():
            new = _motion_free(self.template(i, f), self.r_me, self.stacked, care=need)
            asked, free = asked | need, (free & ~need) | new
            self._answered[key] = (asked, free)
        return free & want

    def timing(self, factors: Sequence[float]) -> Timing | None:
        """The earliest conflict-free timing with the time scales ``factors`` (1.0 first, preferred on ties;
        each one given to the constructor), or None within the horizon."""
        n_runs = self.n_runs
        if n_runs <= 0 or self.hopeless:
            return None
        length, latest = self.length, self.latest
        slices = [[self.slices(i, f) for f in factors] for i in range(n_runs)]
        # [slices] the least time the runs from i on take: a departure of run i after latest - rest[i] is late
        rest_min = np.cumsum([min(ms) for ms in slices][::-1])[::-1]
        rest_free, suffix_free = self.rest_free, self.suffix_free
        arr = np.zeros(length, dtype=bool)
        arr[0] = True
        arrs, provs = [arr], []
        for i in range(n_runs):
            present = _present(arr, rest_free[i])
            can = arr.copy()
            can[1:] |= present[:-1]
            if i == 0 and not self.aligned:
                can[0] = False  # the first departure is a grid time after t0
            can[max(latest - int(rest_min[i]) + 1, 0) :] = False  # too late to arrive within the horizon
            if not can.any():
                return None
            after = int(rest_min[i + 1]) if i + 1 < n_runs else 0
            q_of = np.full(length, -1, dtype=np.int64)
            f_of = np.full(length, -1, dtype=np.int64)
            for fi, (f, m) in enumerate(zip(factors, slices[i], strict=True)):
                want = can.copy()
                want[max(latest - after - m + 1, 0) :] = False  # the runs left could not arrive in time
                want[max(0, length - m) :] = False  # the arrival slice q + m must lie in the window
                if i == n_runs - 1:  # the last run: only an arrival from which the goal stays free counts
                    want[: length - m] &= suffix_free[m:]
                if not want.any():
                    continue
                qs = np.flatnonzero(self.free(i, f, want))
                a = qs + m
                new = q_of[a] < 0
                q_of[a[new]] = qs[new]
                f_of[a[new]] = fi
            arr = q_of >= 0
            arrs.append(arr)
            provs.append((q_of, f_of))
        ok = np.flatnonzero(arr & suffix_free)
        ok = ok[ok <= latest]
        if ok.size == 0:
            return None
        a = int(ok[0])
        deps, fis = [0] * n_runs, [0] * n_runs
        for i in range(n_runs - 1, -1, -1):
            q_of, f_of = provs[i]
            q, fi = int(q_of[a]), int(f_of[a])
            deps[i], fis[i] = q, fi
            j = q
            while not (arrs[i][j] and (j == q or rest_free[i][j])):  # latest arrival feeding departure q
                j -= 1
            a = j
        holds = []
        scales = []
        t_arr = self.t0
        for i in range(n_runs):
            t_dep = self.grid.time(self.lo + deps[i])
            holds.append(max(0.0, t_dep - t_arr))
            f = factors[fis[i]]
            scales.append(f)
            t_arr = max(t_dep, t_arr) + self.durations[i] / f
        return Timing(tuple(holds), tuple(scales), float(t_arr))


def timed(ref: ReferenceTrajectory, timing: Timing) -> HeldReference:
    """The held reference of a timing."""
    return HeldReference(ref, timing.holds, timing.scales)


def certify(
    ref,
    t0: float,
    others: Sequence[tuple[str, Track]],
    grid: Grid,
    base_radius: float,
    track: Track | None = None,
) -> tuple[Track, list]:
    """The reference's track from ``t0`` and the conflicts it has (empty: certified); ``track``: that track
    when the caller has built it already."""
    if track is None:
        track = reference_track(ref, t0, grid, base_radius)
    return track, direct_conflicts(track, others, grid.index(t0))


def clear_of_start(
    ref, t0: float, others: Sequence[tuple[str, Track]], grid: Grid, base_radius: float
) -> tuple[float, list[str]]:
    """[s] the first grid time from ``t0`` at which every given track has left the new cart's start disc,
    and the robots that never leave it (their tail stays on it: the caller leaves them out).

    A motion whose reservation already meets the start footprint of a new goal (``overlapping``) cannot be
    kept out by any timing while the new cart stands there, yet it must be respected as soon as the new
    cart moves: the new cart is held at its start (where it stood idle, the status quo every other
    reservation was certified against) until then, and checked against that motion from then on.  The
    start disc is the one :func:`search` keeps free (``base_radius`` + stray bound + slack).
    """
    lim = ref.limits
    r_me = base_radius + stray_bound(grid.dt, lim.v_max, lim.a_max, lim.omega_max) + SEARCH_SLACK
    p = np.array([float(ref.start[0]), float(ref.start[1])])
    lo = grid.index(t0)
    t_go, never = float(t0), []
    for robot, tr in others:
        n = max(tr.k1 - lo, 0) + 1  # the motion slices left and the tail
        seg, rad = tr.window(lo, n)
        meets = point_segment_distance(p, seg[:, 0], seg[:, 1]) - rad - r_me <= 0.0
        if meets[-1]:
            never.append(robot)
            continue
        j = int(np.argmin(meets))  # the first slice clear of the start disc
        t_go = max(t_go, float(grid.time(lo + j)))
    return t_go, never


def hold_at_start(base, holds: Sequence[float], scales, wait: float) -> HeldReference:
    """The held reference of ``holds`` and ``scales`` with ``wait`` [s] more at its start (none: no run)."""
    holds = list(holds)
    if holds and wait > 0.0:
        holds[0] += wait
    return HeldReference(base, holds, scales)
