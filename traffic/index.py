"""A space-time index of the reservations: which robots may come near a place from a given slice on.

The exact conflict test (:mod:`traffic.reservations`, :mod:`traffic.resolve`) compares a new goal's capsules
with every other track; on a large floor almost all of them are far away.  This index answers, for a set of
query boxes with slice ranges, a *superset* of the robots whose reservation has a capsule that meets one of
the boxes in one of those slices; the exact test then runs on those robots only, so its answer is the one it
gives against every reservation (a robot left out has no capsule anywhere near the query, and a capsule that
meets none of the query's capsules changes nothing the exact test computes).

How it works: the floor is cut into square cells of :data:`CELL_SIZE` (a uniform grid, unbounded: a cell is
a key of a dict).  A track is entered as *entries*, each an axis-aligned box that contains some of its
capsules and the slice range ``[k_lo, k_hi)`` in which they are held:

- its motion slices by chunks of :data:`CHUNK_SLICES` (each chunk's box holds the chunk's chords widened by
  the capsule radius; consecutive chunks share one slice, so a chord between two neighbouring slice ends
  lies in one box);
- its head capsule for the slices before its motion (``k_lo = -inf``) and its tail capsule after it
  (``k_hi = +inf``); a static track is one entry for all time.

Each entry is filed under every cell its box touches, as ``cell -> {robot: (k_lo, k_hi)}`` (the union of the
robot's slice ranges in that cell).  Two boxes that intersect share a cell, so a robot whose capsule meets a
query box in a query slice is found under one of the query's cells with an overlapping slice range.  A
robot's entries are replaced as a whole when its reservation is, and removed when it leaves: nothing is
rebuilt.  A box that covers more than :data:`MAX_ENTRY_CELLS` cells (a huge region) is not filed: the robot
is a candidate of every query.  A query whose boxes cover more than :data:`MAX_QUERY_CELLS` cells answers
every robot.  Candidates come back in the order robots were first added (the order of the schedule's
reservations), so every answer built from them is the one built from all reservations.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable, Iterator

import numpy as np

from traffic.reservations import Reservation, Track

#: [m] side of a cell of the uniform spatial grid (about one chunk of a moving cart's capsules).
CELL_SIZE = 2.0
#: Motion slices per entry [slices] (1.6 s at the default 0.1 s slice: < 1 m of travel at 0.5 m/s).
CHUNK_SLICES = 16
#: Most cells one entry box is filed under; a larger box makes its robot a candidate of every query.
MAX_ENTRY_CELLS = 4096
#: Most cells a query scans; a larger query answers every robot (it is then no cheaper than the scan).
MAX_QUERY_CELLS = 65_536
#: [m] coordinates are clamped to +-COORD_LIMIT before they are cut into cells (a clamped box still
#: shares a cell with every box it intersects; the keys of 2^30 cells a side cannot overflow).
COORD_LIMIT = 1e9
#: Cell indices are offset by this and packed into one int64 key (|x|, |y| < 2^30 cells).
_KEY_OFFSET = 1 << 30
_KEY_SHIFT = 31


def track_boxes(track: Track, chunk: int = CHUNK_SLICES) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Boxes that contain a track's capsules, with the slices in which each holds them.

    Parameters
    ----------
    track : Track
    chunk : int
        Motion slices per box (consecutive boxes share one slice).

    Returns
    -------
    boxes : ndarray, shape (e, 4)
        [m] ``(x_min, y_min, x_max, y_max)`` of each entry, widened by the capsule radius.
    k_lo, k_hi : ndarray, shape (e,)
        [slices] the entry holds in slices ``k_lo <= k < k_hi`` (``-inf`` / ``+inf`` for the head / tail).
    """
    caps = [track.head, track.tail]
    rads = [track.head_radius, track.tail_radius]
    lo = [-math.inf, float(track.k1)]
    hi = [float(track.k0), math.inf]
    n = track.segs.shape[0]
    boxes = [_seg_boxes(np.stack(caps), np.asarray(rads))]
    if n:
        starts = np.arange(0, n, chunk)
        ends = np.minimum(starts + chunk + 1, n)  # one slice shared with the next chunk
        pts = track.segs.reshape(n, 4)
        xmin = np.minimum.reduceat(np.minimum(pts[:, 0], pts[:, 2]), starts)
        ymin = np.minimum.reduceat(np.minimum(pts[:, 1], pts[:, 3]), starts)
        xmax = np.maximum.reduceat(np.maximum(pts[:, 0], pts[:, 2]), starts)
        ymax = np.maximum.reduceat(np.maximum(pts[:, 1], pts[:, 3]), starts)
        # the shared slice: fold chunk c + 1's first chord into chunk c
        nxt = ends - 1
        xmin = np.minimum(xmin, np.minimum(pts[nxt, 0], pts[nxt, 2]))
        ymin = np.minimum(ymin, np.minimum(pts[nxt, 1], pts[nxt, 3]))
        xmax = np.maximum(xmax, np.maximum(pts[nxt, 0], pts[nxt, 2]))
        ymax = np.maximum(ymax, np.maximum(pts[nxt, 1], pts[nxt, 3]))
        r = track.radius
        boxes.append(np.column_stack([xmin - r, ymin - r, xmax + r, ymax + r]))
        lo.extend((track.k0 + starts).astype(float))
        hi.extend((track.k0 + ends).astype(float))
    return np.concatenate(boxes), np.asarray(lo), np.asarray(hi)


def _seg_boxes(segs: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Boxes (q, 4) [m] of capsules ``segs`` (q, 2, 2) [m] with radii (q,) [m]."""
    lo = segs.min(axis=1) - radii[:, None]
    hi = segs.max(axis=1) + radii[:, None]
    return np.column_stack([lo, hi])


def cell_keys(boxes: np.ndarray, cell: float = CELL_SIZE) -> tuple[np.ndarray, np.ndarray]:
    """Every cell each box touches.

    Parameters
    ----------
    boxes : ndarray, shape (q, 4)
        [m] ``(x_min, y_min, x_max, y_max)``.
    cell : float
        [m] cell side.

    Returns
    -------
    keys : ndarray, shape (c,)
        int64 packed cell index of each (box, cell) pair.
    owner : ndarray, shape (c,)
        the box of each pair.
    """
    boxes = np.clip(boxes, -COORD_LIMIT, COORD_LIMIT)
    ix0 = np.floor(boxes[:, 0] / cell).astype(np.int64)
    iy0 = np.floor(boxes[:, 1] / cell).astype(np.int64)
    nx = np.floor(boxes[:, 2] / cell).astype(np.int64) - ix0 + 1
    ny = np.floor(boxes[:, 3] / cell).astype(np.int64) - iy0 + 1
    count = nx * ny
    owner = np.repeat(np.arange(boxes.shape[0]), count)
    first = np.concatenate([[0], np.cumsum(count)[:-1]])
    local = np.arange(owner.size) - first[owner]  # index of the cell within its box
    ix = ix0[owner] + local // ny[owner]
    iy = iy0[owner] + local % ny[owner]
    return ((ix + _KEY_OFFSET) << _KEY_SHIFT) | (iy + _KEY_OFFSET), owner


def _cell_counts(boxes: np.ndarray, cell: float) -> np.ndarray:
    """Cells (q,) each box touches (float, so that a huge box cannot overflow)."""
    boxes = np.clip(boxes, -COORD_LIMIT, COORD_LIMIT)
    nx = np.floor(boxes[:, 2] / cell) - np.floor(boxes[:, 0] / cell) + 1
    ny = np.floor(boxes[:, 3] / cell) - np.floor(boxes[:, 1] / cell) + 1
    return nx * ny


class ReservationIndex:
    """The uniform-grid space-time index of a schedule's reservations (module docstring).

    Parameters
    ----------
    cell : float
        [m] cell side.
    chunk : int
        Motion slices per entry.
    """

    def __init__(self, cell: float = CELL_SIZE, chunk: int = CHUNK_SLICES) -> None:
        self.cell = float(cell)
        self.chunk = int(chunk)
        self._cells: dict[int, dict[str, tuple[float, float]]] = {}
        self._filed: dict[str, np.ndarray] = {}  # robot -> its cell keys
        self._everywhere: set[str] = set()  # robots with an entry too large to file
        self._order: dict[str, int] = {}  # robot -> when it was first added
        self._next = 0

    def __len__(self) -> int:
        return len(self._order)

    def __contains__(self, robot: object) -> bool:
        return robot in self._order

    def put(self, res: Reservation) -> None:
        """File ``res`` as its robot's reservation, replacing the one filed before."""
        robot = res.robot
        self._unfile(robot)
        if robot not in self._order:
            self._order[robot] = self._next
            self._next += 1
        parts = [track_boxes(tr, self.chunk) for tr in res.tracks]
        boxes = np.concatenate([p[0] for p in parts])
        k_lo = np.concatenate([p[1] for p in parts])
        k_hi = np.concatenate([p[2] for p in parts])
        big = _cell_counts(boxes, self.cell) > MAX_ENTRY_CELLS
        if big.any():
            self._everywhere.add(robot)
            boxes, k_lo, k_hi = boxes[~big], k_lo[~big], k_hi[~big]
        keys, owner = cell_keys(boxes, self.cell)
        order = np.argsort(keys, kind="stable")
        keys, owner = keys[order], owner[order]
        uniq, first = np.unique(keys, return_index=True)
        lo = np.minimum.reduceat(k_lo[owner], first) if keys.size else k_lo[:0]
        hi = np.maximum.reduceat(k_hi[owner], first) if keys.size else k_hi[:0]
        cells = self._cells
        for key, a, b in zip(uniq.tolist(), lo.tolist(), hi.tolist(), strict=True):
            bucket = cells.get(key)  # a new dict, never one changed in place (copy)
            cells[key] = {robot: (a, b)} if bucket is None else {**bucket, robot: (a, b)}
        self._filed[robot] = uniq

    def remove(self, robot: str) -> None:
        """Forget ``robot``."""
        self._unfile(robot)
        self._order.pop(robot, None)

    def _unfile(self, robot: str) -> None:
        keys = self._filed.pop(robot, None)
        self._everywhere.discard(robot)
        if keys is None:
            return
        cells = self._cells
        for key in keys.tolist():
            bucket = {r: v for r, v in cells[key].items() if r != robot}  # a new dict (copy)
            if bucket:
                cells[key] = bucket
            else:
                del cells[key]

    def copy(self) -> ReservationIndex:
        """A snapshot that answers as this index does now, whatever is put or removed here later.

        The cells' buckets are shared, never changed in place (:meth:`put` and :meth:`remove` give a cell a
        new bucket), so the snapshot costs one shallow copy of the cell table: a schedule can be answered
        from it on another thread while this one changes."""
        other = ReservationIndex(self.cell, self.chunk)
        other._cells = dict(self._cells)
        other._filed = dict(self._filed)
        other._everywhere = set(self._everywhere)
        other._order = dict(self._order)
        other._next = self._next
        return other

    def ordered(self, robots: Iterable[str]) -> list[str]:
        """``robots`` in the order they were first added."""
        order = self._order
        return sorted((r for r in robots if r in order), key=order.__getitem__)

    def __iter__(self) -> Iterator[str]:
        return iter(self.ordered(self._order))

    def near(
        self,
        boxes: np.ndarray,
        k_lo: np.ndarray | float,
        k_hi: np.ndarray | float = math.inf,
        exclude: Collection[str] = (),
    ) -> list[str]:
        """Robots that may hold a capsule meeting one of ``boxes`` in its slices, in order of addition.

        Parameters
        ----------
        boxes : ndarray, shape (q, 4)
            [m] ``(x_min, y_min, x_max, y_max)`` of the query (already widened by the query's own radius).
        k_lo, k_hi : ndarray, shape (q,), or float
            [slices] each box is asked for slices ``k_lo <= k < k_hi``.
        exclude : collection of str
            Robots left out of the answer (the asking robot).

        Returns
        -------
        list of str
            A superset of the robots whose reservation has a capsule meeting a box in one of its slices.
        """
        if len(self._order) <= len(exclude) and all(r in exclude for r in self._order):
            return []  # nobody to find
        boxes = np.asarray(boxes, dtype=float).reshape(-1, 4)
        q = boxes.shape[0]
        k_lo = np.broadcast_to(np.asarray(k_lo, dtype=float), (q,))
        k_hi = np.broadcast_to(np.asarray(k_hi, dtype=float), (q,))
        if q == 0:
            return self.ordered(r for r in self._everywhere if r not in exclude)
        if float(_cell_counts(boxes, self.cell).sum()) > MAX_QUERY_CELLS:
            return [r for r in self if r not in exclude]
        keys, owner = cell_keys(boxes, self.cell)
        if q == 1:  # one box: its cells are distinct
            uniq, lo, hi = keys, np.full(keys.size, k_lo[0]), np.full(keys.size, k_hi[0])
        else:  # one slice range per cell: the union of the ranges asked there
            order = np.argsort(keys, kind="stable")
            keys, owner = keys[order], owner[order]
            uniq, first = np.unique(keys, return_index=True)
            lo = np.minimum.reduceat(k_lo[owner], first)
            hi = np.maximum.reduceat(k_hi[owner], first)
        found = set(self._everywhere)
        cells = self._cells
        for key, a, b in zip(uniq.tolist(), lo.tolist(), hi.tolist(), strict=True):
            bucket = cells.get(key)
            if bucket is None:
                continue
            for robot, (ra, rb) in bucket.items():
                if ra < b and rb > a:
                    found.add(robot)
        found.difference_update(exclude)
        return self.ordered(found)


def widen(boxes: np.ndarray, d: float) -> np.ndarray:
    """Boxes (q, 4) [m] grown by ``d`` [m] on every side."""
    return boxes + np.array([-d, -d, d, d])
