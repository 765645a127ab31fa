"""Curvature-continuous paths: pieces whose curvature is linear in arc length (lines, arcs, clothoids).

A :class:`Piece` has curvature ``kappa + sharpness * s`` at the distance ``s`` travelled along it, with
curvature taken per signed displacement as in :class:`planner.geometry.Segment`, so that
``omega_r = kappa(s) * v_r`` forward and in reverse.  Lines and arcs (sharpness 0) advance exactly
(:func:`control.kinematics.arc_step`); clothoids by Gauss-Legendre quadrature of the heading, whose
error is below 1e-13 m on the clothoids made here (heading change < 2 pi per piece, tested against
Fresnel integrals).

:func:`smooth_segments` turns a Reeds-Shepp-like path (constant-curvature segments, cusps) into a
curvature-continuous one with the same start, goal and cusp structure: inside each run between cusps,
every change of curvature becomes a clothoid of sharpness ``sigma`` (CC turns, Fraichard & Scheuer
2004), and the plateau lengths and arc curvatures are re-solved (weighted minimum-norm Gauss-Newton)
so that the path still ends exactly at the goal.  The solve starts from the sharp path and lowers the
sharpness step by step to ``sigma`` (continuation), so it stays close to the original path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from control.kinematics import arc_step, wrap_angle
from planner.geometry import Segment, sample_path

#: Gauss-Legendre nodes and weights on [0, 1] for the clothoid quadrature.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(16)
GL_U = 0.5 * (_GL_X + 1.0)
GL_W = 0.5 * _GL_W
#: Pieces shorter than this are dropped [m].
MIN_PIECE_LENGTH = 1e-9
#: Accepted end-pose error of a smoothed path [m, rad].
SMOOTH_TOL = 1e-9
#: Sharpness continuation factors (the last level is the requested sharpness).
CONTINUATION = (16.0, 6.0, 3.0, 1.7, 1.0)
#: Gauss-Newton iterations per continuation level.
GN_ITERATIONS = 25
#: Relative weight of an arc-curvature change against a plateau-length change in the solve.
CURVATURE_WEIGHT = 0.05
#: Smallest |curvature| an arc plateau may take, as a fraction of kappa_max.
MIN_ARC_FRACTION = 0.05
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


def advance(x, y, theta, kappa, sharpness, direction, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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
    xa[curved] = x[curved] + scale * (np.cos(ang) @ GL_W)
    ya[curved] = y[curved] + scale * (np.sin(ang) @ GL_W)
    return xa, ya, tha


def piece_starts(start, pieces: list[Piece]) -> np.ndarray:
    """Poses at the start of each piece and at the end of the last, shape (n + 1, 3), headings unwrapped."""
    out = np.empty((len(pieces) + 1, 3))
    out[0] = start
    for i, pc in enumerate(pieces):
        x, y, th = advance(*out[i], pc.kappa, pc.sharpness, pc.direction, pc.length)
        out[i + 1] = (x[0], y[0], th[0])
    return out


def sample_pieces(start, pieces: list[Piece], step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses every <= ``step`` [m] (and at every piece end), shape (n, 3); for each of the n - 1
    intervals its signed displacement [m] and the largest |curvature| on it [1/m]."""
    starts = piece_starts(start, pieces)
    chunks, ds, kmax = [starts[:1]], [], []
    for i, pc in enumerate(pieces):
        n = max(1, math.ceil(pc.length / step))
        s = np.linspace(0.0, pc.length, n + 1)
        x, y, th = advance(*starts[i], pc.kappa, pc.sharpness, pc.direction, s[1:])
        chunks.append(np.column_stack([x, y, th]))
        ds.append(np.full(n, pc.direction * pc.length / n))
        k = np.abs(pc.kappa + pc.sharpness * s)
        kmax.append(np.maximum(k[:-1], k[1:]))
    if not pieces:
        return starts[:1], np.zeros(0), np.zeros(0)
    return np.vstack(chunks), np.concatenate(ds), np.concatenate(kmax)


def pieces_are_free(world, start, pieces: list[Piece], step: float | None = None, depth: int = 4) -> bool:
    """Whether the footprint swept along the pieces is certified collision-free.

    The true obstacle distance is 1-Lipschitz; a footprint circle at offset o from M moves at most
    sqrt(1 + o^2 kappa_max^2) per metre of arc on an interval whose largest |curvature| is kappa_max, so an
    interval is free when the mean of its two end clearances (minus radius and margin) covers half that
    motion.  An interval that is not is split in 8 along its own piece, down to ``depth`` levels.
    """
    step = step or 0.5 * world.resolution
    offsets = np.asarray(world.footprint.circles()[0])
    for i, (p0, pc) in enumerate(zip(piece_starts(start, pieces)[:-1], pieces, strict=True)):
        if not _piece_free(world, offsets, p0, pc, 0.0, pc.length, step, depth, first=(i == 0)):
            return False
    if not pieces:
        return bool(world.is_valid(start[0], start[1], start[2])[0])
    return True


def _piece_free(
    world, offsets, p0, pc: Piece, s0: float, s1: float, step: float, depth: int, first: bool
) -> bool:
    n = max(1, math.ceil((s1 - s0) / step))
    s = np.linspace(s0, s1, n + 1)
    x, y, th = advance(*p0, pc.kappa, pc.sharpness, pc.direction, s)
    c = world.circle_clearance(x, y, th)  # (n+1, m)
    if np.any(c < 0.0):
        return False
    k = np.abs(pc.kappa + pc.sharpness * s)
    kmax = np.maximum(k[:-1], k[1:])
    rate = np.sqrt(1.0 + (offsets[None, :] * kmax[:, None]) ** 2)
    ok = np.all(0.5 * (c[:-1] + c[1:]) >= 0.5 * np.diff(s)[:, None] * rate, axis=1)
    bad = np.flatnonzero(~ok)
    if bad.size == 0:
        return True
    if depth <= 0 or bad.size > 64:
        return False
    sub = (s[1] - s[0]) / 8.0
    return all(_piece_free(world, offsets, p0, pc, s[k], s[k + 1], sub, depth - 1, False) for k in bad)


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


# ------------------------------------------------------------------------------------------- smoothing
class _Layout:
    """Parameterisation of a smoothed path: plateau length P_i of every segment, curvature c_i of every arc."""

    def __init__(self, segments: list[Segment], kappa_max: float) -> None:
        self.segs = segments
        self.n = len(segments)
        self.arcs = [i for i, s in enumerate(segments) if s.kappa != 0.0]
        self.kappa_max = kappa_max
        # a transition between i and i + 1 exists when both lie in one run
        self.joined = [segments[i].direction == segments[i + 1].direction for i in range(self.n - 1)]
        m = self.n + len(self.arcs)
        self.lower = np.zeros(m)
        self.upper = np.full(m, np.inf)
        self.weight = np.ones(m)
        for j, i in enumerate(self.arcs):
            sgn = math.copysign(1.0, segments[i].kappa)
            lo, hi = sorted(
                (sgn * MIN_ARC_FRACTION * kappa_max, sgn * max(kappa_max, abs(segments[i].kappa)))
            )
            self.lower[self.n + j] = lo
            self.upper[self.n + j] = hi
            self.weight[self.n + j] = CURVATURE_WEIGHT * kappa_max**2

    def curvatures(self, p: np.ndarray) -> np.ndarray:
        """(B, n) plateau curvatures for parameter rows p (B, m)."""
        c = np.zeros((p.shape[0], self.n))
        for j, i in enumerate(self.arcs):
            c[:, i] = p[:, self.n + j]
        return c

    def initial(self, sigma: float) -> np.ndarray:
        p = np.zeros(self.n + len(self.arcs))
        c = np.array([s.kappa for s in self.segs])
        for i, s in enumerate(self.segs):
            half = 0.0
            if i > 0 and self.joined[i - 1]:
                half += 0.5 * abs(c[i] - c[i - 1]) / sigma
            if i < self.n - 1 and self.joined[i]:
                half += 0.5 * abs(c[i + 1] - c[i]) / sigma
            p[i] = max(0.0, s.length - half)
        for j, i in enumerate(self.arcs):
            p[self.n + j] = c[i]
        return np.clip(p, self.lower, self.upper)

    def pieces_arrays(self, p: np.ndarray, sigma: float):
        """(B, k) arrays kappa0, sharpness, direction, length of the k pieces for parameter rows p (B, m)."""
        c = self.curvatures(p)
        k0, sh, dr, ln = [], [], [], []
        for i, s in enumerate(self.segs):
            if i > 0 and self.joined[i - 1]:
                dk = c[:, i] - c[:, i - 1]
                k0.append(c[:, i - 1])
                sh.append(np.sign(dk) * sigma)
                dr.append(np.full(p.shape[0], float(s.direction)))
                ln.append(np.abs(dk) / sigma)
            k0.append(c[:, i])
            sh.append(np.zeros(p.shape[0]))
            dr.append(np.full(p.shape[0], float(s.direction)))
            ln.append(p[:, i])
        return tuple(np.column_stack(a) for a in (k0, sh, dr, ln))

    def end_poses(self, start, p: np.ndarray, sigma: float) -> np.ndarray:
        """(B, 3) end pose for each parameter row, heading unwrapped."""
        k0, sh, dr, ln = self.pieces_arrays(p, sigma)
        dth = dr * ln * (k0 + 0.5 * sh * ln)  # (B, k)
        th0 = start[2] + np.concatenate([np.zeros((p.shape[0], 1)), np.cumsum(dth, axis=1)[:, :-1]], axis=1)
        u = ln[..., None] * GL_U  # (B, k, 16)
        ang = th0[..., None] + dr[..., None] * u * (k0[..., None] + 0.5 * sh[..., None] * u)
        dx = dr * ln * (np.cos(ang) @ GL_W)
        dy = dr * ln * (np.sin(ang) @ GL_W)
        # exact chord for the plateaus (lines and arcs), where the quadrature would lose accuracy on long arcs
        flat = sh == 0.0
        if np.any(flat):
            xa, ya, _ = arc_step(0.0, 0.0, th0[flat], (dr * ln)[flat], dth[flat])
            dx[flat] = xa
            dy[flat] = ya
        return np.column_stack(
            [start[0] + dx.sum(axis=1), start[1] + dy.sum(axis=1), start[2] + dth.sum(axis=1)]
        )

    def to_pieces(self, p: np.ndarray, sigma: float) -> list[Piece]:
        k0, sh, dr, ln = (a[0] for a in self.pieces_arrays(p[None, :], sigma))
        return [
            Piece(float(k), float(s), int(d), float(n))
            for k, s, d, n in zip(k0, sh, dr, ln, strict=True)
            if n >= MIN_PIECE_LENGTH
        ]


def _residual(layout: _Layout, start, goal, p: np.ndarray, sigma: float) -> np.ndarray:
    e = layout.end_poses(start, p, sigma)
    r = e - np.asarray(goal)[None, :]
    r[:, 2] = wrap_angle(r[:, 2])
    return r


def _bounded_step(layout: _Layout, p: np.ndarray, jac: np.ndarray, r: np.ndarray) -> np.ndarray | None:
    """Weighted minimum-norm Gauss-Newton step; parameters at a bound that it would push out are held."""
    m = p.shape[0]
    free = np.ones(m, dtype=bool)
    for _ in range(m):
        if free.sum() < 3:
            return None
        jf = jac[:, free]
        w = layout.weight[free]
        a = (jf * w) @ jf.T
        try:
            lam = np.linalg.solve(a + 1e-12 * np.trace(a) * np.eye(3), r)
        except np.linalg.LinAlgError:
            return None
        step = np.zeros(m)
        step[free] = -w * (jf.T @ lam)
        out = free & (((p <= layout.lower) & (step < 0.0)) | ((p >= layout.upper) & (step > 0.0)))
        if not out.any():
            return step
        free &= ~out
    return None


def _solve(layout: _Layout, start, goal, p: np.ndarray, sigma: float) -> tuple[np.ndarray, float]:
    """Weighted minimum-norm Gauss-Newton with bounds; returns (p, |residual|)."""
    r = _residual(layout, start, goal, p[None, :], sigma)[0]
    err = float(np.linalg.norm(r))
    m = p.shape[0]
    for _ in range(GN_ITERATIONS):
        if err < SMOOTH_TOL:
            break
        h = 1e-7 * np.maximum(1.0, np.abs(p))
        batch = p[None, :] + np.diag(h)
        # a step that would cross a bound is taken backwards
        back = batch[np.arange(m), np.arange(m)] > layout.upper
        batch[back, np.flatnonzero(back)] = p[back] - h[back]
        hs = np.where(back, -h, h)
        jac = ((_residual(layout, start, goal, batch, sigma) - r[None, :]) / hs[:, None]).T  # (3, m)
        step = _bounded_step(layout, p, jac, r)
        if step is None:
            return p, err
        t = 1.0
        for _ in range(8):
            q = np.clip(p + t * step, layout.lower, layout.upper)
            rq = _residual(layout, start, goal, q[None, :], sigma)[0]
            eq = float(np.linalg.norm(rq))
            if eq < err:
                p, r, err = q, rq, eq
                break
            t *= 0.5
        else:
            return p, err
    return p, err


def smooth_segments(
    start, goal, segments: list[Segment], sigma: float, kappa_max: float
) -> list[Piece] | None:
    """A curvature-continuous version of ``segments`` from ``start`` ending exactly at ``goal``.

    Parameters
    ----------
    start, goal : (x [m], y [m], theta [rad])
        ``segments`` lead from ``start`` to ``goal``.
    segments : list of Segment
    sigma : float
        [1/m^2] sharpness of the clothoids.
    kappa_max : float
        [1/m] largest |curvature| an arc may take.

    Returns
    -------
    list of Piece, or None
        None when no solution within SMOOTH_TOL of the goal was found.  Curvature is continuous inside
        every run (it may jump only at cusps, where the cart is at rest).
    """
    if not segments:
        return []
    layout = _Layout(segments, kappa_max)
    if all(not j for j in layout.joined):
        return segments_to_pieces(segments)
    start = np.asarray(start, dtype=float)
    goal = np.asarray(goal, dtype=float)
    goal = np.array([goal[0], goal[1], start[2] + float(wrap_angle(goal[2] - start[2]))])
    # the goal heading as reached by the path itself (unwrapped)
    goal[2] = start[2] + sum(s.direction * s.kappa * s.length for s in segments)
    p = None
    for factor in CONTINUATION:
        level = sigma * factor
        p0 = layout.initial(level) if p is None else p
        p, err = _solve(layout, start, goal, p0, level)
        if err >= SMOOTH_TOL:
            return None
    return layout.to_pieces(p, sigma)


def deviation(start, segments: list[Segment], pieces: list[Piece], step: float = 0.02) -> float:
    """[m] symmetric Hausdorff distance between the paths of ``segments`` and ``pieces`` (sampled every step)."""
    from scipy.spatial import cKDTree

    a = sample_path(start, segments, step)[:, :2] if segments else np.asarray([start[:2]], dtype=float)
    b = sample_pieces(start, pieces, step)[0][:, :2]
    da = cKDTree(b).query(a)[0].max()
    db = cKDTree(a).query(b)[0].max()
    return float(max(da, db) + step)
