"""Smoothing of a Reeds-Shepp-like path into curvature-continuous pieces (:mod:`planner.smoothing.clothoid`).

:func:`smooth_segments` turns a path of constant-curvature segments and cusps into a curvature-continuous
one with the same start, goal and cusp structure: inside each run between cusps, every change of
curvature becomes a clothoid of sharpness ``sigma`` (CC turns, Fraichard & Scheuer 2004), and the plateau
lengths and arc curvatures are re-solved (weighted minimum-norm Gauss-Newton with bounds, numerical
Jacobian over one batched evaluation) so that the path still ends exactly at the goal.
:func:`split_at_anchors` cuts a long path in the middle of its long straights so that each chunk is
solved on its own (a correction stays local); :func:`deviation` measures the distance to the original.
"""

from __future__ import annotations

import math

import numpy as np

from control.kinematics import sinc, wrap_angle
from planner.geometry import Segment, end_poses
from planner.smoothing.clothoid import GL_U, GL_W, MIN_PIECE_LENGTH, Piece, sample_xy, segments_to_pieces

#: Accepted end-pose error of a smoothed path [m, rad].
SMOOTH_TOL = 1e-9
#: Sharpness continuation schedules, tried in turn (the last level of each is the requested sharpness).
CONTINUATIONS = ((1.0,), (4.0, 1.0))
#: Gauss-Newton iterations per continuation level.
GN_ITERATIONS = 25
#: Relative weight of an arc-curvature change against a plateau-length change in the solve.
CURVATURE_WEIGHT = 0.05
#: Smallest |curvature| an arc plateau may take, as a fraction of kappa_max.
MIN_ARC_FRACTION = 0.05
#: Largest number of point pairs of a brute-force deviation (beyond: k-d trees).
BRUTE_FORCE_PAIRS = 250_000


class _Layout:
    """Parameters of a smoothed path: plateau length P_i of every segment, curvature c_i of every arc."""

    def __init__(self, segments: list[Segment], kappa_max: float, cuts: frozenset[int] = frozenset()) -> None:
        self.segs = segments
        self.n = len(segments)
        self.arcs = [i for i, s in enumerate(segments) if s.kappa != 0.0]
        self.kappa_max = kappa_max
        # a transition between i and i + 1 exists when both lie in one run and the junction is not cut
        self.joined = [
            segments[i].direction == segments[i + 1].direction and i not in cuts for i in range(self.n - 1)
        ]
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

        # the pieces in path order: a transition into segment i (from i - 1) when joined, then its plateau
        k_from = []
        k_to = []
        is_t = []
        plateau = []
        dirs = []
        for i, seg in enumerate(segments):
            if i > 0 and self.joined[i - 1]:
                k_from.append(i - 1)
                k_to.append(i)
                is_t.append(True)
                plateau.append(0)
                dirs.append(float(seg.direction))
            k_from.append(i)
            k_to.append(i)
            is_t.append(False)
            plateau.append(i)
            dirs.append(float(seg.direction))
        self.k_from = np.array(k_from)
        self.k_to = np.array(k_to)
        self.is_t = np.array(is_t)
        self.t_cols = np.flatnonzero(self.is_t)
        self.p_cols = np.flatnonzero(~self.is_t)
        self.plateau = np.array(plateau)
        self.dirs = np.array(dirs)
        # column of p holding each segment's curvature (lines read an appended column of zeros)
        self.c_col = np.full(self.n, m)
        for j, i in enumerate(self.arcs):
            self.c_col[i] = self.n + j
        self.kf_col = self.c_col[self.k_from]  # column of each piece's start / end curvature
        self.kt_col = self.c_col[self.k_to]
        self.t_dirs = self.dirs[self.t_cols]  # directions of the transitions (clothoids)
        # end_poses works on the plateaus, then the transitions: their columns of p and curvature
        self.p_len_col = self.plateau[self.p_cols]
        self.p_k_col = self.kf_col[self.p_cols]
        self.p_dirs = self.dirs[self.p_cols]
        self.t_k0_col = self.kf_col[self.t_cols]
        self.t_k1_col = self.kt_col[self.t_cols]
        self.split = np.concatenate([self.p_cols, self.t_cols])  # path order -> plateaus, transitions
        self.order = np.argsort(self.split)  # and back

    def initial(self, sigma: float) -> np.ndarray:
        """Start of the solve: each arc keeps its turn (c P + sides c^2 / (2 sigma) = kappa L, lowering c
        where its clothoids would not fit), each plateau gives half of each clothoid to its neighbours."""
        p = np.zeros(self.n + len(self.arcs))
        c = np.array([s.kappa for s in self.segs])
        for i, s in enumerate(self.segs):
            if s.kappa == 0.0:
                continue
            sides = int(i > 0 and self.joined[i - 1]) + int(i < self.n - 1 and self.joined[i])
            turn = abs(s.kappa) * s.length
            if sides and sides * s.kappa**2 / (2.0 * sigma) > turn:
                c[i] = math.copysign(math.sqrt(2.0 * sigma * turn / sides), s.kappa)
        for i, s in enumerate(self.segs):
            half = 0.0
            if i > 0 and self.joined[i - 1]:
                half += 0.5 * abs(c[i] - c[i - 1]) / sigma
            if i < self.n - 1 and self.joined[i]:
                half += 0.5 * abs(c[i + 1] - c[i]) / sigma
            p[i] = (
                max(0.0, s.length - half)
                if s.kappa == 0.0
                else max(0.0, (s.kappa * s.length - c[i] * half) / c[i])
            )
        for j, i in enumerate(self.arcs):
            p[self.n + j] = c[i]
        return np.clip(p, self.lower, self.upper)

    def pieces_arrays(
        self, p: np.ndarray, sigma: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(B, k) arrays kappa0, sharpness, direction, length of the k pieces for parameter rows p (B, m)."""
        pz = np.concatenate([p, np.zeros((p.shape[0], 1))], axis=1)
        k0 = pz[:, self.kf_col]  # (B, k) the curvature each piece starts with
        dk = pz[:, self.kt_col] - k0
        ln = np.where(self.is_t, np.abs(dk) / sigma, p[:, self.plateau])
        sh = np.where(self.is_t, np.sign(dk) * sigma, 0.0)
        dr = np.broadcast_to(self.dirs, k0.shape)
        return k0, sh, dr, ln

    def end_poses(self, start, p: np.ndarray, sigma: float, ends: bool = False) -> np.ndarray:
        """(B, 3) end pose for each parameter row, heading unwrapped; with ``ends``, (B, k, 3) the pose at
        the end of every piece.

        Plateaus (lines and arcs) advance by the exact chord (as :func:`control.kinematics.arc_step`),
        clothoids by Gauss-Legendre quadrature of the heading; the displacements are complex numbers."""
        pz = np.concatenate([p, np.zeros((p.shape[0], 1))], axis=1)
        # plateaus: length, curvature; heading change d L c
        ln_p = pz[:, self.p_len_col]
        sig_p = self.p_dirs * ln_p
        dth_p = sig_p * pz[:, self.p_k_col]
        # transitions: from k0 to k1 at the sharpness sigma, length |k1 - k0| / sigma; heading change
        # d L (k0 + k1) / 2
        k0 = pz[:, self.t_k0_col]
        k1 = pz[:, self.t_k1_col]
        ln_t = np.abs(k1 - k0) * (1.0 / sigma)
        sig_t = self.t_dirs * ln_t
        dth_t = 0.5 * sig_t * (k0 + k1)
        dth = np.concatenate([dth_p, dth_t], axis=1)[:, self.order]  # (B, k) in path order
        th_end = start[2] + np.cumsum(dth, axis=1)
        th0 = th_end - dth
        th0_all = th0[:, self.split]  # plateaus first, then transitions
        n_p = ln_p.shape[1]
        half = 0.5 * dth_p
        z_p = (sig_p * sinc(half)) * np.exp(1j * (th0_all[:, :n_p] + half))
        if self.t_cols.size:
            u = ln_t[..., None] * GL_U  # (B, t, 16)
            sh = np.copysign(sigma, k1 - k0)[..., None]
            ang = th0_all[:, n_p:, None] + self.t_dirs[:, None] * u * (k0[..., None] + 0.5 * sh * u)
            z_t = sig_t * (np.exp(1j * ang) @ GL_W)
            z = np.concatenate([z_p, z_t], axis=1)[:, self.order]
        else:
            z = z_p
        x0 = complex(start[0], start[1])
        if ends:
            pos = x0 + np.cumsum(z, axis=1)
            return np.stack([pos.real, pos.imag, th_end], axis=-1)
        end = x0 + z.sum(axis=1)
        return np.column_stack([end.real, end.imag, th_end[:, -1]])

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
    if m < 3:
        return None
    at_lower, at_upper = p <= layout.lower, p >= layout.upper
    if not (at_lower.any() or at_upper.any()):  # nothing can be pushed out: one solve over all parameters
        wj = jac * layout.weight
        step = _min_norm_step(wj, jac, r)
        return None if step is None else -step
    free = np.ones(m, dtype=bool)
    n_free = m
    for _ in range(m):
        if n_free < 3:
            return None
        jf = jac[:, free]
        w = layout.weight[free]
        lam_step = _min_norm_step(jf * w, jf, r)
        if lam_step is None:
            return None
        step = np.zeros(m)
        step[free] = -lam_step
        out = free & ((at_lower & (step < 0.0)) | (at_upper & (step > 0.0)))
        if not out.any():
            return step
        free &= ~out
        n_free = int(free.sum())
    return None


def _min_norm_step(wj: np.ndarray, jac: np.ndarray, r: np.ndarray) -> np.ndarray | None:
    """W J^T (J W J^T)^-1 r for the (3, f) Jacobian ``jac`` and ``wj`` = J W, or None when singular."""
    a = wj @ jac.T
    a.flat[::4] += 1e-12 * (a[0, 0] + a[1, 1] + a[2, 2])
    try:
        lam = np.linalg.solve(a, r)
    except np.linalg.LinAlgError:
        return None
    return lam @ wj


def _jacobian(
    layout: _Layout, start, goal, p: np.ndarray, sigma: float, r: np.ndarray, ends: np.ndarray
) -> np.ndarray:
    """(3, m) Jacobian of the residual ``r`` at ``p``, whose piece end poses are ``ends`` (k, 3).  Plateau
    lengths: exact — lengthening plateau i (direction d, curvature c) by e at its end q moves the rest of
    the path by d e along the heading there and turns it by d c e about q.  Arc curvatures: forward
    differences, one batched evaluation."""
    n = layout.n
    end = ends[-1]
    q = ends[layout.p_cols]  # (n, 3) the end of each plateau
    d = layout.dirs[layout.p_cols]
    c = np.concatenate([p, [0.0]])[layout.c_col]
    jac = np.empty((3, p.shape[0]))
    jac[0, :n] = d * (np.cos(q[:, 2]) - c * (end[1] - q[:, 1]))
    jac[1, :n] = d * (np.sin(q[:, 2]) + c * (end[0] - q[:, 0]))
    jac[2, :n] = d * c
    if p.shape[0] > n:
        cols = np.arange(n, p.shape[0])
        h = 1e-7 * np.maximum(1.0, np.abs(p[cols]))
        back = p[cols] + h > layout.upper[cols]  # a step that would cross a bound is taken backwards
        h = np.where(back, -h, h)
        batch = np.repeat(p[None, :], cols.size, axis=0)
        batch[np.arange(cols.size), cols] += h
        jac[:, n:] = ((_residual(layout, start, goal, batch, sigma) - r[None, :]) / h[:, None]).T
    return jac


def _ends_residual(layout: _Layout, start, goal, p: np.ndarray, sigma: float):
    """(ends (k, 3), residual (3,), |residual|) of one parameter row ``p``."""
    ends = layout.end_poses(start, p[None, :], sigma, ends=True)[0]
    r = ends[-1] - goal
    r[2] = math.remainder(float(r[2]), 2.0 * math.pi)  # wrapped (a scalar: math is much cheaper)
    return ends, r, float(np.sqrt(r @ r))


def _solve(layout: _Layout, start, goal, p: np.ndarray, sigma: float) -> tuple[np.ndarray, float]:
    """Weighted minimum-norm Gauss-Newton with bounds; returns (p, |residual|)."""
    goal = np.asarray(goal, dtype=float)
    ends, r, err = _ends_residual(layout, start, goal, p, sigma)
    for _ in range(GN_ITERATIONS):
        if err < SMOOTH_TOL:
            break
        jac = _jacobian(layout, start, goal, p, sigma, r, ends)
        step = _bounded_step(layout, p, jac, r)
        if step is None:
            return p, err
        t = 1.0
        for _ in range(8):
            q = np.clip(p + t * step, layout.lower, layout.upper)
            eq_ends, rq, eq = _ends_residual(layout, start, goal, q, sigma)
            if eq < err:
                p, r, err, ends = q, rq, eq, eq_ends
                break
            t *= 0.5
        else:
            return p, err
    return p, err


def smooth_segments(
    start, goal, segments: list[Segment], sigma: float, kappa_max: float, cuts=frozenset()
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
    cuts : set of int
        Junctions i (between segments i and i + 1) left sharp: the cart rests there.

    Returns
    -------
    list of Piece, or None
        None when no solution within SMOOTH_TOL of the goal was found.  Curvature is continuous inside
        every run (it may jump only at cusps, where the cart is at rest).
    """
    if not segments:
        return []
    layout = _Layout(segments, kappa_max, frozenset(cuts))
    if all(not j for j in layout.joined):
        return segments_to_pieces(segments)
    start = np.asarray(start, dtype=float)
    goal = np.asarray(goal, dtype=float)
    goal = np.array([goal[0], goal[1], start[2] + float(wrap_angle(goal[2] - start[2]))])
    # the goal heading as reached by the path itself (unwrapped)
    goal[2] = start[2] + sum(s.direction * s.kappa * s.length for s in segments)
    for schedule in CONTINUATIONS:
        p = None
        for factor in schedule:
            level = sigma * factor
            p, err = _solve(layout, start, goal, layout.initial(level) if p is None else p, level)
            if err >= SMOOTH_TOL:
                break
        else:
            return layout.to_pieces(p, sigma)
    return None


def split_at_anchors(
    start, segments: list[Segment], anchor_min: float, min_segments: int = 3
) -> list[tuple[np.ndarray, np.ndarray, list[Segment]]]:
    """Cut the path in the middle of straight segments at least ``anchor_min`` [m] long.

    A cut is made only where both sides keep at least ``min_segments`` segments (a chunk of two, an arc
    and a half straight, has too few degrees of freedom to end exactly where it must) or nothing but the
    half straight.  Returns ``(start pose, end pose, segments)`` of each chunk; curvature is 0 on both
    sides of a cut, so chunks smoothed independently (each ending exactly at its end pose) join
    curvature-continuously.
    """
    chunks = []
    current = []
    chunk_start = np.asarray(start, dtype=float)
    n = len(segments)
    for k, seg in enumerate(segments):
        after = n - k  # segments on the far side, the far half of this one included
        if (
            seg.kappa == 0.0
            and seg.length >= anchor_min
            and len(current) + 1 >= min_segments
            and (after >= min_segments or after == 1)
        ):
            half = Segment(0.0, seg.direction, 0.5 * seg.length)
            current.append(half)
            mid = end_poses(chunk_start, current)[-1]
            chunks.append((chunk_start, mid, current))
            chunk_start, current = mid, [half]
        else:
            current.append(seg)
    if current:
        chunks.append((chunk_start, end_poses(chunk_start, current)[-1], current))
    return chunks


def merge_pieces(pieces: list[Piece]) -> list[Piece]:
    """Join neighbouring plateaus of equal curvature and direction (the halves of a cut straight)."""
    out: list[Piece] = []
    for pc in pieces:
        if (
            out
            and pc.sharpness == 0.0
            and out[-1].sharpness == 0.0
            and out[-1].direction == pc.direction
            and out[-1].kappa == pc.kappa
        ):
            prev = out.pop()
            pc = Piece(prev.kappa, 0.0, prev.direction, prev.length + pc.length)
        out.append(pc)
    return out


def deviation(start, segments: list[Segment], pieces: list[Piece], step: float = 0.04) -> float:
    """[m] symmetric Hausdorff distance between the paths of ``segments`` and ``pieces`` (sampled every
    ``step`` [m], plus half a step)."""
    a = sample_xy(start, segments_to_pieces(segments), step)
    b = sample_xy(start, pieces, step)
    if a.shape[0] * b.shape[0] <= BRUTE_FORCE_PAIRS:
        d2 = np.square(a[:, None, 0] - b[None, :, 0])
        d2 += np.square(a[:, None, 1] - b[None, :, 1])
        da, db = math.sqrt(d2.min(axis=1).max()), math.sqrt(d2.min(axis=0).max())
    else:
        from scipy.spatial import cKDTree

        da = cKDTree(b).query(a)[0].max()
        db = cKDTree(a).query(b)[0].max()
    return float(max(da, db) + 0.5 * step)
