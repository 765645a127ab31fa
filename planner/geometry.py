"""Constant-curvature path segments and exact pose integration along them (numpy, vectorised)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

#: Below this |x| the series of sin(x)/x and (1 - cos x)/x are used.
SERIES_EPS = 1e-4
#: Segments shorter than this are dropped when building a path [m].
MIN_SEGMENT_LENGTH = 1e-9


def wrap_angle(a: ArrayLike) -> float | np.ndarray:
    """Wrap angles to (-pi, pi]; angles already in range are returned bit-for-bit unchanged."""
    a = np.asarray(a, dtype=float)
    w = np.where((a > -np.pi) & (a <= np.pi), a, np.pi - np.mod(np.pi - a, 2.0 * np.pi))
    return float(w) if np.ndim(w) == 0 else w


def sinc(x: ArrayLike) -> np.ndarray:
    """sin(x)/x, guarded near 0."""
    x = np.asarray(x, dtype=float)
    small = np.abs(x) < SERIES_EPS
    safe = np.where(small, 1.0, x)
    return np.where(small, 1.0 - x * x / 6.0, np.sin(safe) / safe)


def versc(x: ArrayLike) -> np.ndarray:
    """(1 - cos x)/x, guarded near 0."""
    x = np.asarray(x, dtype=float)
    small = np.abs(x) < SERIES_EPS
    safe = np.where(small, 1.0, x)
    return np.where(small, 0.5 * x - x**3 / 24.0, (1.0 - np.cos(safe)) / safe)


@dataclass(frozen=True)
class Segment:
    """A piece of path of constant curvature travelled in one direction.

    ``kappa`` is d(theta)/d(sigma) with sigma the signed forward displacement, so that
    ``omega_r = kappa * v_r`` holds forward and in reverse.
    """

    kappa: float  # [1/m] curvature: +1/rho (left), -1/rho (right) or 0 (straight)
    direction: int  # [-] +1 forward, -1 reverse
    length: float  # [m] arc length, > 0

    def to_dict(self) -> dict:
        return {"kappa": self.kappa, "direction": self.direction, "length": self.length}


def advance(
    x: ArrayLike, y: ArrayLike, theta: ArrayLike, kappa: ArrayLike, sigma: ArrayLike
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pose after a signed displacement ``sigma`` [m] at curvature ``kappa`` [1/m] (exact, broadcasts)."""
    phi = np.asarray(kappa, dtype=float) * sigma
    s = sinc(phi)
    c = versc(phi)
    ct, st = np.cos(theta), np.sin(theta)
    xn = x + sigma * (ct * s - st * c)
    yn = y + sigma * (st * s + ct * c)
    return xn, yn, theta + phi


def end_poses(start: Sequence[float], segments: list[Segment]) -> np.ndarray:
    """Poses at the start of each segment and at the end of the last, shape (len(segments) + 1, 3).

    Headings are unwrapped (continuous), not wrapped.
    """
    out = np.empty((len(segments) + 1, 3))
    out[0] = start
    x, y, th = start
    for i, seg in enumerate(segments):
        x, y, th = advance(x, y, th, seg.kappa, seg.direction * seg.length)
        out[i + 1] = (float(x), float(y), float(th))
    return out


def merge_segments(segments: list[Segment], kappa_tol: float = 1e-12) -> list[Segment]:
    """Drop tiny segments and merge neighbours with equal curvature and direction."""
    out: list[Segment] = []
    for seg in segments:
        if seg.length < MIN_SEGMENT_LENGTH:
            continue
        if out and out[-1].direction == seg.direction and abs(out[-1].kappa - seg.kappa) <= kappa_tol:
            prev = out.pop()
            seg = Segment(prev.kappa, prev.direction, prev.length + seg.length)
        out.append(seg)
    return out


def sample_path(
    start: Sequence[float], segments: list[Segment], step: float, with_steps: bool = False
) -> np.ndarray | tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses along the path every <= ``step`` [m] of arc length (and at every segment end).

    Returns poses, shape (n, 3); with ``with_steps`` also the signed displacement sigma [m] and
    the curvature [1/m] of each of the n - 1 intervals between consecutive poses.
    """
    poses = end_poses(start, segments)
    chunks = [poses[:1]]
    ds_chunks, k_chunks = [], []
    for i, seg in enumerate(segments):
        n = max(1, math.ceil(seg.length / step))
        s = np.linspace(0.0, seg.length, n + 1)[1:]
        x0, y0, th0 = poses[i]
        x, y, th = advance(x0, y0, th0, seg.kappa, seg.direction * s)
        chunks.append(np.column_stack([x, y, th]))
        ds_chunks.append(np.full(n, seg.direction * seg.length / n))
        k_chunks.append(np.full(n, seg.kappa))
    out = np.vstack(chunks)
    if not with_steps:
        return out
    if not segments:
        return out, np.zeros(0), np.zeros(0)
    return out, np.concatenate(ds_chunks), np.concatenate(k_chunks)
