"""Constant-curvature path segments and the poses along them (numpy, vectorised).

The pose along a segment is :func:`control.kinematics.arc_step` (the one exact arc step) with the
heading change ``phi = kappa * sigma``; angles are wrapped by :func:`control.kinematics.wrap_angle`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from control.kinematics import arc_step

#: Segments shorter than this are dropped when building a path [m].
MIN_SEGMENT_LENGTH = 1e-9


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


def end_poses(start: Sequence[float], segments: list[Segment]) -> np.ndarray:
    """Poses at the start of each segment and at the end of the last, shape (len(segments) + 1, 3).

    Headings are unwrapped (continuous), not wrapped.
    """
    out = np.empty((len(segments) + 1, 3))
    out[0] = start
    x, y, th = start
    for i, seg in enumerate(segments):
        sigma = seg.direction * seg.length
        x, y, th = arc_step(x, y, th, sigma, seg.kappa * sigma)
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
    ds_chunks = []
    k_chunks = []
    for i, seg in enumerate(segments):
        n = max(1, math.ceil(seg.length / step))
        s = np.linspace(0.0, seg.length, n + 1)[1:]
        x0, y0, th0 = poses[i]
        sigma = seg.direction * s
        x, y, th = arc_step(x0, y0, th0, sigma, seg.kappa * sigma)
        chunks.append(np.column_stack([x, y, th]))
        ds_chunks.append(np.full(n, seg.direction * seg.length / n))
        k_chunks.append(np.full(n, seg.kappa))
    out = np.vstack(chunks)
    if not with_steps:
        return out
    if not segments:
        return out, np.zeros(0), np.zeros(0)
    return out, np.concatenate(ds_chunks), np.concatenate(k_chunks)
