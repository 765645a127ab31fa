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
from traffic.reservations import Grid, Track, reference_track, track_gap

#: Extra radius [m] of the new cart's capsules in the search, so the exact certificate of the result
#: (sampled through the held reference, rounding differently) cannot flip at a touching contact.
SEARCH_SLACK = 1e-7
#: Largest search window [slices].
MAX_WINDOW = 40_000
#: Consecutive slices grouped under one bounding disc in the broad phase of the run checks.
CHUNK_SLICES = 16
#: Candidate chunk pairs evaluated at once.
PAIR_BATCH = 256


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
    a region's capsules, in one call: :func:`traffic.reservations.track_gap` for each, vectorised)."""
    out = []
    static = [(robot, tr) for robot, tr in others if tr.is_static]
    for robot, tr in others:
        if not tr.is_static:
            g, k = track_gap(track, tr, k_from)
            if g <= 0.0:
                out.append((robot, g, k))
    if static:
        lo = k_from  # track_gap's window against a track held at every slice
        hi = max(track.k1, lo) + 1
        seg, rad = track.window(lo, hi - lo)
        caps = np.stack([tr.head for _, tr in static])
        rads = np.array([tr.static_radius for _, tr in static])
        gap = capsule_gap(seg[:, None], rad[:, None], caps[None], rads[None])  # (slices, static tracks)
        first = np.argmin(gap, axis=0)
        for j in np.flatnonzero(gap[first, np.arange(len(static))] <= 0.0):
            out.append((static[j][0], float(gap[first[j], j]), lo + int(first[j])))
    return out


def _mark_range(diff: np.ndarray, lo: int, hi: int) -> None:
    if hi > lo:
        diff[max(lo, 0)] += 1
        diff[max(hi, 0)] -= 1


def _motion_free(
    template: np.ndarray, r_me: float, tracks: Sequence[Track], lo: int, length: int
) -> np.ndarray:
    """free[q]: the run's capsules ``template`` (m, 2, 2), departing at window slice q, meet no track.

    Head and tail capsules forbid ranges of departures (difference array); motion slices are paired with
    template slices by a broad phase on bounding discs of CHUNK_SLICES consecutive slices of each, then
    tested exactly.
    """
    m = template.shape[0]
    diff = np.zeros(length + 1, dtype=np.int64)  # difference array of forbidden departure ranges
    hits = np.zeros(length, dtype=bool)
    t_c, t_r = chunk_discs(template, CHUNK_SLICES)
    t_r = t_r + r_me
    ar = np.arange(CHUNK_SLICES)
    # head slices j < h0 and tail slices j >= h1: one capsule each, so conflicting k's forbid ranges; all
    # tracks' held capsules against the template in one call (a park region holds a dozen of them)
    caps, rads, spans = [], [], []
    for tr in tracks:
        h0, h1 = tr.k0 - lo, tr.k1 - lo  # window slices of the track's motion
        for cap, j_lo, j_hi in ((tr.head, 0, min(h0, length)), (tr.tail, max(h1, 0), length)):
            if j_hi > j_lo:
                caps.append(cap)
                rads.append(tr.static_radius)
                spans.append((j_lo, j_hi))
    if caps:
        caps_a, rads_a = np.stack(caps), np.asarray(rads)
        # broad phase: only the capsules near a bounding disc of the template's slices
        near = point_segment_distance(t_c[:, None], caps_a[None, :, 0], caps_a[None, :, 1])
        cols = np.flatnonzero(np.any(near <= t_r[:, None] + rads_a[None, :], axis=0))
        if cols.size:
            g = capsule_gap(template[:, None], r_me, caps_a[cols][None], rads_a[cols][None])  # (m, C')
            for c in np.flatnonzero(np.any(g <= 0.0, axis=0)):
                j_lo, j_hi = spans[int(cols[c])]
                for k in np.flatnonzero(g[:, c] <= 0.0):
                    _mark_range(diff, j_lo - k, j_hi - k)
    for tr in tracks:
        h0 = tr.k0 - lo
        l0, l1 = max(0, -h0), min(tr.k1 - tr.k0, length - h0)  # track-local motion slices in the window
        if l1 <= l0:
            continue
        c_c, c_r = tr.chunk_discs(CHUNK_SLICES)
        near = np.hypot(t_c[:, None, 0] - c_c[None, :, 0], t_c[:, None, 1] - c_c[None, :, 1])
        ti, ri = np.nonzero(near <= t_r[:, None] + c_r[None, :])
        keep = (ri * CHUNK_SLICES < l1) & ((ri + 1) * CHUNK_SLICES > l0)
        ti, ri = ti[keep], ri[keep]
        for c in range(0, ti.size, PAIR_BATCH):
            tb, rb = ti[c : c + PAIR_BATCH], ri[c : c + PAIR_BATCH]
            ks = tb[:, None] * CHUNK_SLICES + ar[None, :]  # (P, S) template slices
            js = rb[:, None] * CHUNK_SLICES + ar[None, :]  # (P, S) track-local slices
            k_ok = ks < m
            j_ok = (js >= l0) & (js < l1)
            ks, js = np.minimum(ks, m - 1), np.clip(js, 0, tr.k1 - tr.k0 - 1)
            g = capsule_gap(template[ks][:, :, None], r_me, tr.segs[js][:, None, :], tr.radius)  # (P, S, S)
            p, a, b = np.nonzero((g <= 0.0) & k_ok[:, :, None] & j_ok[:, None, :])
            q = h0 + js[p, b] - ks[p, a]
            hits[q[(q >= 0) & (q < length)]] = True
    forbidden = (np.cumsum(diff)[:length] > 0) | hits
    free = ~forbidden
    free[max(0, length - m) :] = False  # the arrival slice q + m must lie in the window
    return free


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
    rests = rest_boundaries(ref)
    n_runs = len(rests) - 1
    if n_runs <= 0:
        return None
    seg_t = ref.segment_times
    run_t0 = np.array([seg_t[r] for r in rests])  # [s] rest times on the base reference
    durations = np.diff(run_t0)
    rest_xy = ref.sample(run_t0)
    rest_pts = np.column_stack([rest_xy.x, rest_xy.y])  # (n_runs + 1, 2)
    lim = ref.limits
    r_me = base_radius + stray_bound(grid.dt, lim.v_max, lim.a_max, lim.omega_max) + SEARCH_SLACK
    lo = grid.index(t0)
    f_min = min(factors)
    length = int(math.ceil((ref.duration / f_min + horizon) / grid.dt)) + 2 * n_runs + 3
    if others:
        length = max(length, max(tr.k1 for _, tr in others) - lo + 2)
    length = min(length, MAX_WINDOW)
    tracks = [tr for _, tr in others]
    moving = [tr for tr in tracks if not tr.is_static]  # a static track's window is one capsule repeated
    held = [tr for tr in tracks if tr.is_static]
    if moving:
        wins = [tr.window(lo, length) for tr in moving]
        win_s = np.stack([w[0] for w in wins])  # (N, L, 2, 2)
        win_r = np.stack([w[1] for w in wins])  # (N, L)
    if held:
        held_s = np.stack([tr.head for tr in held])  # (S, 2, 2)
        held_r = np.array([tr.static_radius for tr in held])  # (S,)
    rest_free = []
    for p in rest_pts:
        free = np.ones(length, dtype=bool)
        if moving:
            g = point_segment_distance(p, win_s[..., 0, :], win_s[..., 1, :]) - win_r - r_me
            free &= np.all(g > 0.0, axis=0)
        if held and np.any(point_segment_distance(p, held_s[:, 0], held_s[:, 1]) - held_r - r_me <= 0.0):
            free[:] = False
        rest_free.append(free)
    # run templates: the run's capsules per slice after a departure on the grid, for each factor
    templates: list[list[tuple[int, np.ndarray]]] = []
    for i in range(n_runs):
        per_f = []
        for f in factors:
            span = durations[i] / f
            m = max(1, int(math.ceil(span / grid.dt - 1e-9)))
            tau = np.minimum(np.arange(m + 1) * grid.dt, span)
            s = ref.sample(run_t0[i] + f * tau)
            pts = np.column_stack([s.x, s.y])
            tmpl = np.stack([pts[:-1], pts[1:]], axis=1)
            free = _motion_free(tmpl, r_me, tracks, lo, length) if tracks else np.ones(length, dtype=bool)
            if not tracks:
                free[max(0, length - m) :] = False
            per_f.append((m, free))
        templates.append(per_f)
    aligned = abs(grid.time(lo) - t0) <= 1e-9
    arr = np.zeros(length, dtype=bool)
    arr[0] = True
    arrs, provs = [arr], []
    for i in range(n_runs):
        present = _present(arr, rest_free[i])
        can = arr.copy()
        can[1:] |= present[:-1]
        if i == 0 and not aligned:
            can[0] = False  # the first departure is a grid time after t0
        q_of = np.full(length, -1, dtype=np.int64)
        f_of = np.full(length, -1, dtype=np.int64)
        for fi, (m, free) in enumerate(templates[i]):
            qs = np.flatnonzero(can & free)
            a = qs + m
            new = q_of[a] < 0
            q_of[a[new]] = qs[new]
            f_of[a[new]] = fi
        arr = q_of >= 0
        arrs.append(arr)
        provs.append((q_of, f_of))
    goal_free = rest_free[n_runs]
    suffix_free = np.logical_and.accumulate(goal_free[::-1])[::-1]
    latest = int(math.floor((t0 + ref.duration + horizon - grid.time(lo)) / grid.dt))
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
    t_arr = t0
    for i in range(n_runs):
        t_dep = grid.time(lo + deps[i])
        holds.append(max(0.0, t_dep - t_arr))
        f = factors[fis[i]]
        scales.append(f)
        t_arr = max(t_dep, t_arr) + durations[i] / f
    return Timing(tuple(holds), tuple(scales), float(t_arr))


def timed(ref: ReferenceTrajectory, timing: Timing) -> HeldReference:
    """The held reference of a timing."""
    return HeldReference(ref, timing.holds, timing.scales)


def certify(
    ref, t0: float, others: Sequence[tuple[str, Track]], grid: Grid, base_radius: float
) -> tuple[Track, list]:
    """The reference's track from ``t0`` and the conflicts it has (empty: certified)."""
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
