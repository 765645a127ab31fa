"""Conservative rasterisation of vector obstacles onto the occupancy grid of a :class:`planner.maps.map.Map`.

A cell is occupied when the obstacle reaches it: its centre lies inside the obstacle or within
``touch`` [m] of its boundary (``touch = resolution / sqrt(2)``, half a cell diagonal), so the
clearance field built on the grid stays a lower bound of the true distance.

The cost depends on the obstacle's outline, never on its vertex count times its area:

- a polygon's interior is filled by scanlines: each edge gives one crossing per cell row it spans,
  the crossings of a row are paired (even-odd rule) and each pair fills a run of cells with one
  difference array, ``O(rows spanned + window cells)``;
- its boundary band is found from samples every cell along each edge: every cell within ``touch``
  of the edge lies in the 3 x 3 block of the cell holding a sample (a point of the edge is within
  half a cell of a sample, so a centre within ``touch`` of it is within 1.71 cells of the sample's
  cell centre, i.e. in a neighbouring cell), and the candidates are checked exactly, edge by edge,
  in chunks of :data:`CHUNK` candidates;
- a circle is checked over its bounding window.

Grid convention: cell ``(j, i)`` has its centre at ``(x0 + (i + 0.5) res, y0 + (j + 0.5) res)``.
"""

from __future__ import annotations

import math
import time

import numpy as np

from planner.errors import InvalidInput

#: Candidate cells checked per numpy pass of the boundary band (bounds the memory of one pass) [-].
CHUNK = 1 << 19
_NEIGHBOURS = np.array([(dj, di) for dj in (-1, 0, 1) for di in (-1, 0, 1)], dtype=np.int64)  # (9, 2)


class Deadline:
    """A cooperative time budget: :meth:`check` raises :class:`InvalidInput` once it is spent.

    ``budget`` [s] from now (None: no limit); ``field`` is named in the error.
    """

    def __init__(self, budget: float | None, field: str = "map") -> None:
        self.budget = budget
        self.field = field
        self._end = math.inf if budget is None else time.monotonic() + budget

    def check(self) -> None:
        if time.monotonic() > self._end:
            raise InvalidInput(
                f"the map takes longer than its budget of {self.budget:g} s to build: use fewer or smaller "
                "obstacles, or a coarser resolution",
                field=self.field,
            )


def outline_cells(poly: np.ndarray, res: float) -> float:
    """Length of a closed polygon's outline in cells [-] (``poly`` (k, 2) [m], ``res`` [m])."""
    d = np.diff(np.vstack([poly, poly[:1]]), axis=0)
    return float(np.hypot(d[:, 0], d[:, 1]).sum() / res)


def _window(shape: tuple[int, int], x0: float, y0: float, res: float, lo, hi) -> tuple[slice, slice]:
    """Row and column slices of the cells whose centres may lie in the box [lo, hi] [m]."""
    ny, nx = shape
    i0 = max(0, math.floor((lo[0] - x0) / res - 0.5))
    i1 = min(nx, math.ceil((hi[0] - x0) / res + 0.5))
    j0 = max(0, math.floor((lo[1] - y0) / res - 0.5))
    j1 = min(ny, math.ceil((hi[1] - y0) / res + 0.5))
    return slice(j0, max(j0, j1)), slice(i0, max(i0, i1))


def window_cells(shape: tuple[int, int], x0: float, y0: float, res: float, lo, hi) -> int:
    """Number of cells of :func:`_window` (the work of filling an obstacle's bounding box) [-]."""
    rows, cols = _window(shape, x0, y0, res, lo, hi)
    return (rows.stop - rows.start) * (cols.stop - cols.start)


def fill_polygon(occ: np.ndarray, x0: float, y0: float, res: float, poly: np.ndarray, touch: float,
                 deadline: Deadline | None = None) -> None:
    """Mark in ``occ`` (ny, nx) bool the cells ``poly`` (k, 2) [m] reaches (inside or within ``touch``)."""
    _fill_interior(occ, x0, y0, res, poly)
    _mark_band(occ, x0, y0, res, poly, touch, deadline)


def _fill_interior(occ: np.ndarray, x0: float, y0: float, res: float, poly: np.ndarray) -> None:
    """Cells whose centres lie inside ``poly`` (even-odd rule), by scanlines over the rows it spans."""
    ny, nx = occ.shape
    a = poly
    b = np.roll(poly, -1, axis=0)
    ylo, yhi = np.minimum(a[:, 1], b[:, 1]), np.maximum(a[:, 1], b[:, 1])
    # rows whose centre y_j lies in [ylo, yhi) (half-open: a vertex is counted once), clipped to the grid
    j_lo = np.clip(np.ceil((ylo - y0) / res - 0.5), 0, ny).astype(np.int64)
    j_hi = np.clip(np.ceil((yhi - y0) / res - 0.5), 0, ny).astype(np.int64)  # exclusive
    count = np.maximum(j_hi - j_lo, 0)
    total = int(count.sum())
    if total == 0:
        return
    edge = np.repeat(np.arange(len(a)), count)
    row = j_lo[edge] + (np.arange(total) - np.repeat(np.cumsum(count) - count, count))
    yc = y0 + (row + 0.5) * res
    ax, ay, bx, by = a[edge, 0], a[edge, 1], b[edge, 0], b[edge, 1]
    xc = ax + (yc - ay) * (bx - ax) / (by - ay)  # by != ay: horizontal edges span no row
    order = np.lexsort((xc, row))
    row, xc = row[order], xc[order]  # every row holds an even number of crossings
    r, xa, xb = row[0::2], xc[0::2], xc[1::2]
    c0 = np.clip(np.ceil((xa - x0) / res - 0.5), 0, nx).astype(np.int64)
    c1 = np.clip(np.floor((xb - x0) / res - 0.5) + 1, 0, nx).astype(np.int64)  # exclusive
    keep = c1 > c0
    r, c0, c1 = r[keep], c0[keep], c1[keep]
    if r.size == 0:
        return
    r_min, r_max = int(r.min()), int(r.max()) + 1
    c_min, c_max = int(c0.min()), int(c1.max())
    w = c_max - c_min + 1
    base = (r - r_min) * w
    n = (r_max - r_min) * w
    diff = np.bincount(base + c0 - c_min, minlength=n) - np.bincount(base + c1 - c_min, minlength=n)
    inside = np.cumsum(diff.reshape(r_max - r_min, w), axis=1)[:, :-1] > 0
    occ[r_min:r_max, c_min:c_max] |= inside


def _mark_band(occ: np.ndarray, x0: float, y0: float, res: float, poly: np.ndarray, touch: float,
               deadline: Deadline | None) -> None:
    """Cells whose centres lie within ``touch`` of an edge of ``poly``, checked exactly."""
    a = poly
    b = np.roll(poly, -1, axis=0)
    # edges longer than a chunk are cut in pieces (the band of an edge is the union of its pieces')
    max_samples = CHUNK // 9
    pieces = np.maximum(1, np.ceil(np.hypot(b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]) / (res * max_samples)))
    if np.any(pieces > 1):
        reps = pieces.astype(np.int64)
        e = np.repeat(np.arange(len(a)), reps)
        f0 = (np.arange(len(e)) - np.repeat(np.cumsum(reps) - reps, reps)) / reps[e]
        f1 = f0 + 1.0 / reps[e]
        a, b = a[e] + f0[:, None] * (b[e] - a[e]), a[e] + f1[:, None] * (b[e] - a[e])
    length = np.hypot(b[:, 0] - a[:, 0], b[:, 1] - a[:, 1])
    n_samples = np.ceil(length / res).astype(np.int64) + 1  # spacing <= one cell
    ends = np.cumsum(9 * n_samples)  # candidates up to the end of each edge
    start = 0
    while start < len(a):
        done = ends[start - 1] if start else 0
        # the edges of one chunk: at least one, at most CHUNK candidates
        stop = max(start + 1, int(np.searchsorted(ends, done + CHUNK, side="right")))
        _band_chunk(occ, x0, y0, res, a[start:stop], b[start:stop], n_samples[start:stop], touch)
        if deadline is not None:
            deadline.check()
        start = stop


def _band_chunk(occ: np.ndarray, x0: float, y0: float, res: float, a: np.ndarray, b: np.ndarray,
                n_samples: np.ndarray, touch: float) -> None:
    ny, nx = occ.shape
    total = int(n_samples.sum())
    edge = np.repeat(np.arange(len(a)), n_samples)
    k = np.arange(total) - np.repeat(np.cumsum(n_samples) - n_samples, n_samples)
    t = k / np.maximum(n_samples[edge] - 1, 1)
    sx = a[edge, 0] + t * (b[edge, 0] - a[edge, 0])
    sy = a[edge, 1] + t * (b[edge, 1] - a[edge, 1])
    ci = np.floor((sx - x0) / res).astype(np.int64)
    cj = np.floor((sy - y0) / res).astype(np.int64)
    cand_j = (cj[:, None] + _NEIGHBOURS[None, :, 0]).ravel()
    cand_i = (ci[:, None] + _NEIGHBOURS[None, :, 1]).ravel()
    cand_e = np.repeat(edge, 9)
    ok = (cand_i >= 0) & (cand_i < nx) & (cand_j >= 0) & (cand_j < ny)
    cand_i, cand_j, cand_e = cand_i[ok], cand_j[ok], cand_e[ok]
    if cand_i.size == 0:
        return
    # one check per (edge, cell)
    key = np.unique(cand_e * (nx * ny) + cand_j * nx + cand_i)
    cand_e, cell = np.divmod(key, nx * ny)
    cand_j, cand_i = np.divmod(cell, nx)
    px = x0 + (cand_i + 0.5) * res
    py = y0 + (cand_j + 0.5) * res
    ax, ay = a[cand_e, 0], a[cand_e, 1]
    dx, dy = b[cand_e, 0] - ax, b[cand_e, 1] - ay
    den = dx * dx + dy * dy
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(den > 0, ((px - ax) * dx + (py - ay) * dy) / np.where(den > 0, den, 1.0), 0.0)
    s = np.clip(s, 0.0, 1.0)
    near = np.hypot(px - (ax + s * dx), py - (ay + s * dy)) <= touch
    occ[cand_j[near], cand_i[near]] = True


def fill_circle(occ: np.ndarray, x0: float, y0: float, res: float, cx: float, cy: float, r: float,
                touch: float) -> None:
    """Mark in ``occ`` the cells the circle (cx, cy, r) [m] reaches (centre within r + ``touch``)."""
    rows, cols = _window(occ.shape, x0, y0, res, (cx - r - touch, cy - r - touch),
                         (cx + r + touch, cy + r + touch))
    if rows.stop <= rows.start or cols.stop <= cols.start:
        return
    xs = x0 + (np.arange(cols.start, cols.stop) + 0.5) * res
    ys = y0 + (np.arange(rows.start, rows.stop) + 0.5) * res
    occ[rows, cols] |= np.hypot(xs[None, :] - cx, ys[:, None] - cy) <= r + touch
