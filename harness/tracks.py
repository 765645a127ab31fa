"""Recorded carts' tracks compared: how close two carts came."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["least_distance"]

GRID_STEP = 0.01  # [s] the tracks are compared on a grid this fine (the sims publish at 50-100 Hz)


def least_distance(tracks: dict[str, np.ndarray], t_from: float, t_to: float) -> tuple[float, str, float]:
    """Least centre distance [m] between any two carts over [t_from, t_to) [s], the pair (``"a-b"``) and
    when [s from t_from].

    ``tracks`` maps a cart to its recorded (t [s], x [m], y [m]) rows, shape (N, 3), sorted by t; they are
    linearly interpolated on a :data:`GRID_STEP` grid (a cart's first and last poses held outside them).
    """
    t = np.arange(t_from, t_to, GRID_STEP)
    xy = {robot: np.column_stack([np.interp(t, a[:, 0], a[:, 1]), np.interp(t, a[:, 0], a[:, 2])])
          for robot, a in tracks.items()}
    best, pair, when = math.inf, "", math.nan
    names = sorted(xy)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            dist = np.hypot(*(xy[a] - xy[b]).T)
            k = int(np.argmin(dist))
            if dist[k] < best:
                best, pair, when = float(dist[k]), f"{a}-{b}", float(t[k] - t_from)
    return best, pair, when
