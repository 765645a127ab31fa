"""Curvature-continuous paths: pieces whose curvature is linear in arc length (lines, arcs, clothoids).

A :class:`Piece` has curvature ``kappa + sharpness * s`` at the distance ``s`` travelled along it, with
curvature taken per signed displacement as in :class:`planner.geometry.Segment`, so that
``omega_r = kappa(s) * v_r`` forward and in reverse.  Lines and arcs (sharpness 0) advance exactly
(:func:`control.kinematics.arc_step`); clothoids by Gauss-Legendre quadrature of the heading, whose
error is below 1e-13 m on the clothoids made here (heading change < 2 pi per piece, tested against
Fresnel integrals).  :func:`pieces_are_free` certifies the swept footprint; the smoothing of a
Reeds-Shepp path into pieces is :mod:`planner.smoothing.smooth`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from control.kinematics import arc_step
from planner.geometry import Segment

#: Gauss-Legendre nodes and weights on [0, 1] for the clothoid quadrature.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(16)
GL_U = 0.5 * (_GL_X + 1.0)
GL_W = 0.5 * _GL_W
#: Pieces shorter than this are dropped [m].
MIN_PIECE_LENGTH = 1e-9
#: Swept check: an uncertified interval is split in REFINE_SPLIT, at most MAX_REFINE_INTERVALS per level.
REFINE_SPLIT = 8
MAX_REFINE_INTERVALS = 512
#: Curvature jump below which two pieces are taken as continuous [1/m].
KAPPA_CONTINUITY_TOL = 1e-9


@dataclass(frozen=True)
class Piece:
    """A piece of path with curvature linear in the travelled distance."""

    kappa: float  # [1/m] curvature at the start (d theta / d signed displacement)
    sharpness: float  # [1/m^2] d kappa / d s, s the distance travelled along the piece
    direction: int  # [-] +1 forward, -1 reverse
    length: float  # [m] > 0

    @property
    def kappa_end(self) -> float:
        """[1/m] curvature at the end."""
        return self.kappa + self.sharpness * self.length

    @property
    def kappa_abs_max(self) -> float:
        """[1/m] largest |curvature| on the piece."""
        return max(abs(self.kappa), abs(self.kappa_end))

    def to_dict(self) -> dict:
        return {
            "kappa": self.kappa,
            "sharpness": self.sharpness,
            "direction": self.direction,
            "length": self.length,
        }

    @classmethod
    def from_dict(cls, d: dict) -> Piece:
        direction = int(d["direction"])
        if direction not in (-1, 1):
            raise ValueError(f"piece direction must be +1 or -1, got {direction}")
        vals = [float(d[k]) for k in ("kappa", "sharpness", "length")]
        if not all(math.isfinite(v) for v in vals) or vals[2] <= 0.0:
            raise ValueError("piece kappa, sharpness must be finite and length > 0")
        return cls(vals[0], vals[1], direction, vals[2])


def advance(
    x: ArrayLike,
    y: ArrayLike,
    theta: ArrayLike,
    kappa: ArrayLike,
    sharpness: ArrayLike,
    direction: ArrayLike,
    s: ArrayLike,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pose after travelling ``s`` [m] along pieces (kappa [1/m], sharpness [1/m^2], direction ±1).

    All arguments broadcast to one shape (N,); the heading is not wrapped.
    """
    x, y, theta, kappa, sharpness, direction, s = np.broadcast_arrays(
        *(np.atleast_1d(np.asarray(v, dtype=float)) for v in (x, y, theta, kappa, sharpness, direction, s))
    )
    phi = direction * s * (kappa + 0.5 * sharpness * s)
    xa, ya, tha = arc_step(x, y, theta, direction * s, phi)
    curved = sharpness != 0.0
    if not np.any(curved):
        return xa, ya, tha
    u = s[curved, None] * GL_U[None, :]  # (m, 16) [m]
    ang = theta[curved, None] + direction[curved, None] * u * (
        kappa[curved, None] + 0.5 * sharpness[curved, None] * u
    )
    scale = direction[curved] * s[curved]
    xa = xa.copy()
    ya = ya.copy()
    # an explicit row sum (not a matrix product): the same bits for one sample as for many
    xa[curved] = x[curved] + scale * (np.cos(ang) * GL_W).sum(axis=-1)
    ya[curved] = y[curved] + scale * (np.sin(ang) * GL_W).sum(axis=-1)
    return xa, ya, tha


def piece_starts(start, pieces: list[Piece]) -> np.ndarray:
    """Poses at the start of each piece and at the end of the last, shape (n + 1, 3), headings unwrapped."""
    out = np.empty((len(pieces) + 1, 3))
    out[0] = start
    if not pieces:
        return out
    k0 = np.array([pc.kappa for pc in pieces])
    sh = np.array([pc.sharpness for pc in pieces])
    dr = np.array([float(pc.direction) for pc in pieces])
    ln = np.array([pc.length for pc in pieces])
    sig = dr * ln
    dth = sig * (k0 + 0.5 * sh * ln)
    th0 = out[0, 2] + np.cumsum(dth) - dth
    dx, dy, _ = arc_step(0.0, 0.0, th0, sig, dth)
    curved = np.flatnonzero(sh != 0.0)
    if curved.size:
        u = ln[curved, None] * GL_U
        ang = th0[curved, None] + dr[curved, None] * u * (k0[curved, None] + 0.5 * sh[curved, None] * u)
        dx[curved] = sig[curved] * (np.cos(ang) @ GL_W)
        dy[curved] = sig[curved] * (np.sin(ang) @ GL_W)
    out[1:, 0] = out[0, 0] + np.cumsum(dx)
    out[1:, 1] = out[0, 1] + np.cumsum(dy)
    out[1:, 2] = out[0, 2] + np.cumsum(dth)
    return out


def _piece_arrays(pieces: list[Piece]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """kappa, sharpness, direction, length of the pieces, each shape (n,)."""
    return (
        np.array([pc.kappa for pc in pieces], dtype=float),
        np.array([pc.sharpness for pc in pieces], dtype=float),
        np.array([float(pc.direction) for pc in pieces], dtype=float),
        np.array([pc.length for pc in pieces], dtype=float),
    )


def _intervals(pieces: list[Piece], step: float):
    """Every piece cut in ceil(length / step) equal intervals: (piece index, s0, s1) arrays, shape (N,)."""
    _, _, _, ln = _piece_arrays(pieces)
    n = np.maximum(1, np.ceil(ln / step).astype(np.int64))
    idx = np.repeat(np.arange(len(pieces)), n)
    first = np.concatenate([[0], np.cumsum(n)[:-1]])
    j = np.arange(idx.size) - first[idx]
    h = (ln / n)[idx]
    s0 = j * h
    s1 = np.where(j == n[idx] - 1, ln[idx], (j + 1) * h)
    return idx, s0, s1


def sample_pieces(start, pieces: list[Piece], step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses every <= ``step`` [m] (and at every piece end), shape (n, 3); for each of the n - 1
    intervals its signed displacement [m] and the largest |curvature| on it [1/m]."""
    starts = piece_starts(start, pieces)
    if not pieces:
        return starts[:1], np.zeros(0), np.zeros(0)
    k0, sh, dr, _ = _piece_arrays(pieces)
    idx, s0, s1 = _intervals(pieces, step)
    x, y, th = advance(starts[idx, 0], starts[idx, 1], starts[idx, 2], k0[idx], sh[idx], dr[idx], s1)
    poses = np.vstack([starts[:1], np.column_stack([x, y, th])])
    kmax = np.maximum(np.abs(k0[idx] + sh[idx] * s0), np.abs(k0[idx] + sh[idx] * s1))
    return poses, dr[idx] * (s1 - s0), kmax


def sample_xy(start, pieces: list[Piece], step: float) -> np.ndarray:
    """[m] the points of :func:`sample_pieces` (every <= ``step`` [m], every piece end, the start first),
    shape (n, 2), in one vectorised pass (the positions only: what a distance between paths needs)."""
    if not pieces:
        return np.asarray([start[:2]], dtype=float)
    k0, sh, dr, ln = _piece_arrays(pieces)
    sig_full = dr * ln
    dth = sig_full * (k0 + 0.5 * sh * ln)
    th0 = float(start[2]) + np.cumsum(dth) - dth  # heading at each piece start
    n = np.maximum(1, np.ceil(ln / step).astype(np.int64))
    idx = np.repeat(np.arange(ln.size), n)
    first = np.cumsum(n) - n
    s = np.minimum((np.arange(idx.size) - first[idx] + 1) * (ln / n)[idx], ln[idx])  # [m] along the piece
    # displacement from each piece start to the sample, and to the piece end (for the piece starts)
    kk, hh, dd, tt = k0[idx], sh[idx], dr[idx], th0[idx]
    sig = dd * s
    half = 0.5 * sig * (kk + 0.5 * hh * s)
    chord = sig * np.sinc(half / np.pi)
    dx, dy = chord * np.cos(tt + half), chord * np.sin(tt + half)
    curved = np.flatnonzero(hh != 0.0)
    if curved.size:
        u = s[curved, None] * GL_U
        ang = tt[curved, None] + dd[curved, None] * u * (kk[curved, None] + 0.5 * hh[curved, None] * u)
        dx[curved] = sig[curved] * (np.cos(ang) @ GL_W)
        dy[curved] = sig[curved] * (np.sin(ang) @ GL_W)
    last = first + n - 1  # the sample at each piece end: the piece's whole displacement
    ox = float(start[0]) + np.concatenate([[0.0], np.cumsum(dx[last])[:-1]])
    oy = float(start[1]) + np.concatenate([[0.0], np.cumsum(dy[last])[:-1]])
    out = np.empty((idx.size + 1, 2))
    out[0] = start[0], start[1]
    out[1:, 0] = ox[idx] + dx
    out[1:, 1] = oy[idx] + dy
    return out


def pieces_are_free(
    world, start, pieces: list[Piece], step: float | None = None, depth: int = 4, extra: float = 0.0
) -> bool:
    """Whether the footprint swept along the pieces is certified collision-free.

    The true obstacle distance is 1-Lipschitz; a footprint circle at offset o from M moves at most
    sqrt(1 + o^2 kappa_max^2) per metre of arc on an interval whose largest |curvature| is kappa_max, so an
    interval is free when the mean of its two end clearances (minus radius and margin) covers half that
    motion.  An interval that is not is split in 8 along its own piece, down to ``depth`` levels (all
    intervals of a level at once).  ``extra`` [m] is demanded on top of the footprint's margin.
    """
    if not pieces:
        return bool(world.is_valid(start[0], start[1], start[2], extra)[0])
    step = step or 0.5 * world.resolution
    offsets = np.asarray(world.footprint.circles()[0])
    starts = piece_starts(start, pieces)
    k0, sh, dr, ln = _piece_arrays(pieces)
    # chains of consecutive intervals sharing their end points: at first each piece cut in
    # ceil(length / step) equal intervals, then each uncertified interval cut in REFINE_SPLIT
    n = np.maximum(1, np.ceil(ln / step).astype(np.int64))
    chain_piece, chain_s0, chain_s1, chain_n = np.arange(len(pieces)), np.zeros(len(pieces)), ln, n
    for level in range(depth + 1):
        # points j = 0 ... n of every chain; interval i runs from point left[i] to left[i] + 1
        pts = chain_n + 1
        first = np.cumsum(pts) - pts
        pc = np.repeat(np.arange(chain_n.size), pts)
        j = np.arange(pc.size) - first[pc]
        frac = j / chain_n[pc]
        s_pt = np.where(j == chain_n[pc], chain_s1[pc], chain_s0[pc] + frac * (chain_s1 - chain_s0)[pc])
        idx_pt = chain_piece[pc]
        p = starts[idx_pt]
        x, y, th = advance(p[:, 0], p[:, 1], p[:, 2], k0[idx_pt], sh[idx_pt], dr[idx_pt], s_pt)
        c = world.circle_clearance(x, y, th) - extra  # (points, m)
        if np.any(c < 0.0):
            return False
        last = first + chain_n  # the last point of each chain starts no interval
        left = np.delete(np.arange(pc.size), last)
        ca, cb = c[left], c[left + 1]
        s0, s1, idx = s_pt[left], s_pt[left + 1], idx_pt[left]
        kmax = np.maximum(np.abs(k0[idx] + sh[idx] * s0), np.abs(k0[idx] + sh[idx] * s1))
        rate = np.sqrt(1.0 + (offsets[None, :] * kmax[:, None]) ** 2)
        ok = np.all(0.5 * (ca + cb) >= 0.5 * (s1 - s0)[:, None] * rate, axis=1)
        bad = np.flatnonzero(~ok)
        if bad.size == 0:
            return True
        if level == depth or bad.size > MAX_REFINE_INTERVALS:
            return False
        chain_piece, chain_s0, chain_s1 = idx[bad], s0[bad], s1[bad]
        chain_n = np.full(bad.size, REFINE_SPLIT)
    return False


def segments_to_pieces(segments: list[Segment]) -> list[Piece]:
    """The constant-curvature pieces of a segment list (no smoothing)."""
    return [Piece(s.kappa, 0.0, s.direction, s.length) for s in segments if s.length >= MIN_PIECE_LENGTH]


def rests(pieces: list[Piece]) -> list[int]:
    """Indices i such that the cart must be at rest between piece i and piece i + 1: a change of direction or
    a jump of curvature."""
    out = []
    for i in range(len(pieces) - 1):
        a, b = pieces[i], pieces[i + 1]
        if a.direction != b.direction or abs(a.kappa_end - b.kappa) > KAPPA_CONTINUITY_TOL:
            out.append(i)
    return out
