"""Recorded carts' tracks compared: how close two carts came, and when their footprints overlapped.

- :func:`least_distance`: the least centre distance between any two recorded tracks;
- :func:`close_episodes`: every contiguous time two tracks were closer than a distance (overlapping
  footprints);
- :class:`TrackRecorder`: every cart's poses and command stamps over Zenoh as compact arrays, from the
  per-robot keys and from the sims' pose and the trackers' command batches (a long run of a hundred
  carts fits in memory).
"""

from __future__ import annotations

import json
import math
import threading
import time
from array import array
from typing import Any

import numpy as np

__all__ = ["GRID_STEP", "POSE_STEP", "TrackRecorder", "close_episodes", "least_distance"]

GRID_STEP = 0.01  # [s] the tracks are compared on a grid this fine (the sims publish at 50-100 Hz)
#: [s] TrackRecorder keeps a cart's pose when its stamp is this much newer than the last one kept: at
#: 1 m/s and the planner's 0.5 m turning radius a chord of 4 cm leaves the arc by 0.4 mm
POSE_STEP = 0.04


def _grid(tracks: dict[str, np.ndarray], t_from: float, t_to: float,
          step: float) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The grid (G,) [s] and every track's (G, 2) [m] positions on it (linear interpolation, a cart's
    first and last poses held outside its rows)."""
    t = np.arange(t_from, t_to, step)
    xy = {robot: np.column_stack([np.interp(t, a[:, 0], a[:, 1]), np.interp(t, a[:, 0], a[:, 2])])
          for robot, a in tracks.items()}
    return t, xy


def least_distance(tracks: dict[str, np.ndarray], t_from: float, t_to: float,
                   step: float = GRID_STEP) -> tuple[float, str, float]:
    """Least centre distance [m] between any two carts over [t_from, t_to) [s], the pair (``"a-b"``) and
    when [s from t_from].

    ``tracks`` maps a cart to its recorded (t [s], x [m], y [m]) rows, shape (N, 3), sorted by t; they are
    linearly interpolated on a ``step`` [s] grid (a cart's first and last poses held outside them).
    """
    t, xy = _grid(tracks, t_from, t_to, step)
    best, pair, when = math.inf, "", math.nan
    names = sorted(xy)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            dist = np.hypot(*(xy[a] - xy[b]).T)
            k = int(np.argmin(dist))
            if dist[k] < best:
                best, pair, when = float(dist[k]), f"{a}-{b}", float(t[k] - t_from)
    return best, pair, when


def close_episodes(tracks: dict[str, np.ndarray], t_from: float, t_to: float, distance: float,
                   step: float = GRID_STEP) -> list[dict[str, Any]]:
    """Every contiguous time two carts' centres were closer than ``distance`` [m] over [t_from, t_to)
    [s] (the tracks as for :func:`least_distance`): ``{"robots": [a, b], "t" [s from t_from],
    "duration" [s], "distance" [m] the least}``, in pair then time order."""
    t, xy = _grid(tracks, t_from, t_to, step)
    out: list[dict[str, Any]] = []
    names = sorted(xy)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            dist = np.hypot(*(xy[a] - xy[b]).T)
            hit = dist < distance
            if not hit.any():
                continue
            edges = np.flatnonzero(np.diff(np.concatenate(([0], hit.astype(np.int8), [0]))))
            for s0, s1 in zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True):
                out.append({"robots": [a, b], "t": float(t[s0] - t_from),
                            "duration": float(t[s1 - 1] - t[s0]), "distance": float(dist[s0:s1].min())})
    return out


class TrackRecorder:
    """Every cart's poses ``(t, x, y)`` and command stamps ``(t, t_rx)`` recorded over Zenoh.

    Subscribes on ``session`` to ``<prefix>/*/pose`` and ``<prefix>/*/cmd`` (JSON, one robot each) and to
    ``<prefix>/batch/*/pose`` and ``<prefix>/batch/*/cmd`` (:mod:`wire.batch`); a cart seen in pose
    batches keeps only those (its per-robot pose is the same, decimated).  A pose is kept when its stamp
    is :data:`POSE_STEP` newer than the cart's last one; every command is kept.  Undecodable samples are
    counted in :attr:`bad`.  A context manager; thread-safe.
    """

    def __init__(self, session: Any, prefix: str = "refcart", pose_step: float = POSE_STEP) -> None:
        self.pose_step = pose_step
        self.bad = 0  # [-] samples that could not be decoded
        self._lock = threading.Lock()
        self._poses: dict[str, array] = {}  # robot -> t, x, y, t, x, y... [s UNIX, m, m]
        self._cmds: dict[str, array] = {}  # robot -> t, t_rx, t, t_rx... [s UNIX] stamp and arrival
        self._batched: set[str] = set()
        self._subs = [session.declare_subscriber(f"{prefix}/*/pose", self._on_pose),
                      session.declare_subscriber(f"{prefix}/batch/*/pose", self._on_pose_batch),
                      session.declare_subscriber(f"{prefix}/*/cmd", self._on_cmd),
                      session.declare_subscriber(f"{prefix}/batch/*/cmd", self._on_cmd_batch)]

    def __enter__(self) -> TrackRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _keep(self, robot: str, t: float, x: float, y: float) -> None:
        rows = self._poses.get(robot)
        if rows is None:
            rows = self._poses[robot] = array("d")
        elif t - rows[-3] < self.pose_step:
            return
        rows.extend((t, x, y))

    def _on_pose(self, sample: Any) -> None:
        robot = str(sample.key_expr).split("/")[-2]
        try:
            d = json.loads(sample.payload.to_bytes())
            t, x, y = float(d["t"]), float(d["x"]), float(d["y"])
        except (ValueError, KeyError, TypeError):
            self.bad += 1
            return
        with self._lock:
            if robot not in self._batched:
                self._keep(robot, t, x, y)

    def _on_pose_batch(self, sample: Any) -> None:
        from wire.batch import decode_pose_batch
        from wire.errors import ProtocolError

        try:
            b = decode_pose_batch(sample.payload.to_bytes())
        except ProtocolError:
            self.bad += 1
            return
        rec = b.records
        with self._lock:
            for robot, t, x, y in zip(b.robots, rec["t"].tolist(), rec["x"].tolist(), rec["y"].tolist(),
                                      strict=True):
                if robot not in self._batched:
                    self._batched.add(robot)
                    self._poses.pop(robot, None)
                self._keep(robot, t, x, y)

    def _on_cmd(self, sample: Any) -> None:
        t_rx = time.time()
        robot = str(sample.key_expr).split("/")[-2]
        try:
            t = float(json.loads(sample.payload.to_bytes())["t"])
        except (ValueError, KeyError, TypeError):
            self.bad += 1
            return
        with self._lock:
            self._cmds.setdefault(robot, array("d")).extend((t, t_rx))

    def _on_cmd_batch(self, sample: Any) -> None:
        from wire.batch import decode_cmd_batch
        from wire.errors import ProtocolError

        t_rx = time.time()
        try:
            b = decode_cmd_batch(sample.payload.to_bytes())
        except ProtocolError:
            self.bad += 1
            return
        with self._lock:
            for robot, t in zip(b.robots, b.records["t"].tolist(), strict=True):
                self._cmds.setdefault(robot, array("d")).extend((t, t_rx))

    def tracks(self) -> dict[str, np.ndarray]:
        """``robot -> (N, 3)`` rows (t [s UNIX], x [m], y [m]) sorted by t."""
        with self._lock:
            out = {r: np.frombuffer(a, dtype=float).reshape(-1, 3).copy() for r, a in self._poses.items()}
        return {r: a[np.argsort(a[:, 0], kind="stable")] for r, a in out.items()}

    def commands(self) -> dict[str, np.ndarray]:
        """``robot -> (M, 2)`` rows (stamp t [s UNIX], arrival t_rx [s UNIX]) sorted by stamp."""
        with self._lock:
            out = {r: np.frombuffer(a, dtype=float).reshape(-1, 2).copy() for r, a in self._cmds.items()}
        return {r: a[np.argsort(a[:, 0], kind="stable")] for r, a in out.items()}

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._subs = []
