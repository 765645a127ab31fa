"""Through-pose goals: a path that passes via poses in order and never stops at one.

How a via is passed: on a short straight centred on it, driven forward in its heading.  The legs between
the start, the vias and the goal are planned apart (each from the end of one straight to the start of
the next), and the curvature-continuous smoothing cuts the path at every via
(:func:`planner.smoothing.certified.cc_reference`, ``breaks``): curvature is 0 on both sides of a via, each
leg is smoothed to end exactly on it, so the reference passes every via pose exactly, curvature
continuously, and at speed (a rest is made only at a cusp, which a straight never holds).

A via is either a pose (x, y, theta) with a tolerance (distance [m], heading [rad]), or a position only
(x, y): its heading is then the bisector of the directions in and out of it (from the pose before, to
the pose after).  The tolerance is what the reference is verified against (:func:`passes`) and what
the cart is held to when it passes.

- :class:`Via`, :func:`parse_vias`: what a request gives, validated (errors name ``via.<k>``);
- :func:`with_headings`: position-only vias given their bisector heading;
- :func:`straight_through`: the straight a via is passed on;
- :func:`passes`: where (time [s], arc length [m]) a timed reference passes each via, and how close.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from control.kinematics import wrap_angle
from planner.errors import InvalidInput, NoPathFound
from planner.geometry import Segment

__all__ = [
    "DEFAULT_VIA_TOLERANCE",
    "HALF_STRAIGHTS",
    "MAX_VIAS",
    "Via",
    "parse_vias",
    "passes",
    "half_straights",
    "straight_through",
    "with_headings",
]

#: Most vias a goal may have (each is a leg to plan and a break of the smoothing).
MAX_VIAS = 16
#: Default tolerance of a via: distance [m], heading [rad].
DEFAULT_VIA_TOLERANCE = (0.05, math.radians(5.0))
#: Largest accepted tolerance of a via: distance [m] (the heading's is pi).
MAX_VIA_TOLERANCE = 1.0
#: Half lengths [m] of the straight a via is passed on, tried in turn until one is collision-free.
HALF_STRAIGHTS = (0.5, 0.25, 0.1)
#: A via's half straight is at most this share of the distance to the pose before it and to the one after
#: (vias close together keep legs to plan between their straights).
HALF_SHARE = 0.4
#: [m] the shortest half straight (a via that close to its neighbour is passed on this one).
MIN_HALF = 0.02
#: Sample period [s] of the search for a via's pass along a reference (refined to the nearest point).
PASS_DT = 0.01


@dataclass(frozen=True)
class Via:
    """One via of a through-pose goal."""

    x: float  # [m]
    y: float  # [m]
    theta: float | None  # [rad] in (-pi, pi]; None: position only (the bisector heading is used)
    tol_xy: float  # [m] distance tolerance of the pass
    tol_theta: float | None  # [rad] heading tolerance of the pass; None: position only

    @property
    def position_only(self) -> bool:
        """Given as a position (its heading, once :func:`with_headings` set it, is not held to)."""
        return self.tol_theta is None

    def to_dict(self) -> dict[str, Any]:
        """``{"pose", "tolerance", "heading"}``: the via as requested (``[x, y]`` for a position-only one),
        its tolerance with the defaults filled in, the heading it is passed at (None before
        :func:`with_headings`)."""
        pose = [self.x, self.y] if self.position_only else [self.x, self.y, self.theta]
        tol = [self.tol_xy] if self.tol_theta is None else [self.tol_xy, self.tol_theta]
        return {"pose": pose, "tolerance": tol, "heading": self.theta}


def _finite(value: Any, field: str) -> float:
    if isinstance(value, bool):
        raise InvalidInput(f"{field} must be a number, got {value!r}", field=field)
    try:
        out = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{field} must be a number, got {value!r}", field=field) from exc
    if not math.isfinite(out):
        raise InvalidInput(f"{field} must be finite, got {value!r}", field=field)
    return out


def _one(item: Any, k: int, max_coordinate: float) -> Via:
    field = f"via.{k}"
    tolerance: Any = None
    if isinstance(item, Via):
        return item
    if isinstance(item, dict):
        unknown = set(item) - {"pose", "tolerance"}
        if unknown:
            raise InvalidInput(f"{field} has unknown keys {sorted(unknown)} (pose, tolerance)", field=field)
        if "pose" not in item:
            raise InvalidInput(f"{field} needs a pose [x, y] or [x, y, theta]", field=f"{field}.pose")
        pose, tolerance = item["pose"], item.get("tolerance")
        field_pose = f"{field}.pose"
    else:
        pose, field_pose = item, field
    if isinstance(pose, str) or not isinstance(pose, Sequence) or len(pose) not in (2, 3):
        raise InvalidInput(f"{field_pose} must be [x, y] or [x, y, theta], got {pose!r}", field=field_pose)
    x, y = (_finite(v, field_pose) for v in pose[:2])
    if max(abs(x), abs(y)) > max_coordinate:
        raise InvalidInput(f"{field_pose} coordinates must be within +-{max_coordinate:g} m",
                           field=field_pose)
    theta = wrap_angle(_finite(pose[2], field_pose)) if len(pose) == 3 else None
    tol_xy, tol_th = DEFAULT_VIA_TOLERANCE
    if tolerance is not None:
        field_tol = f"{field}.tolerance"
        if isinstance(tolerance, str) or not isinstance(tolerance, Sequence) or len(tolerance) not in (1, 2):
            raise InvalidInput(f"{field_tol} must be [distance] or [distance, heading], got {tolerance!r}",
                               field=field_tol)
        tol_xy = _finite(tolerance[0], field_tol)
        tol_th = _finite(tolerance[1], field_tol) if len(tolerance) == 2 else tol_th
        if not (0.0 < tol_xy <= MAX_VIA_TOLERANCE and 0.0 < tol_th <= math.pi):
            raise InvalidInput(f"{field_tol} must be in (0, {MAX_VIA_TOLERANCE:g}] m and (0, pi] rad, "
                               f"got {list(tolerance)!r}", field=field_tol)
    return Via(x, y, theta, float(tol_xy), None if theta is None else float(tol_th))


def parse_vias(items: Sequence | None, max_coordinate: float = 1e6) -> list[Via]:
    """The vias of a request, validated: each ``[x, y]``, ``[x, y, theta]`` or
    ``{"pose": [...], "tolerance": [distance, heading]}`` (or a :class:`Via`).

    Raises
    ------
    InvalidInput
        Naming ``via`` (too many, not a list) or ``via.<k>`` (the offending via).
    """
    if items is None:
        return []
    if isinstance(items, str | dict) or not isinstance(items, Sequence):
        raise InvalidInput(f"via must be a list of poses, got {type(items).__name__}", field="via")
    if len(items) > MAX_VIAS:
        raise InvalidInput(f"at most {MAX_VIAS} vias, got {len(items)}", field="via")
    return [_one(item, k, max_coordinate) for k, item in enumerate(items)]


def with_headings(start: Sequence[float], vias: Sequence[Via], goal: Sequence[float]) -> list[Via]:
    """``vias`` with every position-only via given the bisector heading of its directions in and out.

    The direction in is from the point before (the start or the previous via), the direction out to the
    point after (the next via or the goal); where they cancel (a via passed straight back), the
    direction in.
    """
    pts = [(float(start[0]), float(start[1])), *((v.x, v.y) for v in vias), (float(goal[0]), float(goal[1]))]
    out = []
    for k, v in enumerate(vias):
        if v.theta is not None:
            out.append(v)
            continue
        (x0, y0), (x2, y2) = pts[k], pts[k + 2]
        d_in = np.array([v.x - x0, v.y - y0])
        d_out = np.array([x2 - v.x, y2 - v.y])
        n_in, n_out = float(np.hypot(*d_in)), float(np.hypot(*d_out))
        u = (d_in / n_in if n_in > 0 else 0.0) + (d_out / n_out if n_out > 0 else 0.0)
        if float(np.hypot(*u)) < 1e-9:
            u = d_in if n_in > 0 else d_out
        theta = wrap_angle(math.atan2(float(u[1]), float(u[0]))) if float(np.hypot(*u)) > 0 else 0.0
        out.append(Via(v.x, v.y, theta, v.tol_xy, None))
    return out


def half_straights(before: Sequence[float], via: Via, after: Sequence[float]) -> list[float]:
    """The half lengths [m] to try for ``via``'s straight, longest first: :data:`HALF_STRAIGHTS` up to
    :data:`HALF_SHARE` of the distance to the pose ``before`` and the one ``after`` (at least
    :data:`MIN_HALF`)."""
    cap = HALF_SHARE * min(math.hypot(via.x - before[0], via.y - before[1]),
                           math.hypot(after[0] - via.x, after[1] - via.y))
    cap = max(cap, MIN_HALF)
    return [h for h in HALF_STRAIGHTS if h <= cap] or [cap]


def straight_through(via: Via, half: float) -> tuple[tuple[float, float, float], tuple[float, float, float],
                                                    Segment]:
    """(approach pose, departure pose, the forward straight between them) of a via passed on a
    straight of ``2 half`` [m] centred on it."""
    assert via.theta is not None
    c, s = math.cos(via.theta), math.sin(via.theta)
    approach = (via.x - half * c, via.y - half * s, via.theta)
    depart = (via.x + half * c, via.y + half * s, via.theta)
    return approach, depart, Segment(0.0, 1, 2.0 * half)


def passes(ref: Any, vias: Sequence[Via]) -> list[dict[str, float]]:
    """Where the timed reference ``ref`` passes each via, in order.

    For each via, the first pass within its distance tolerance after the previous via's, at its nearest
    sample (every :data:`PASS_DT`).  Returns per via ``{"t" [s], "s" [m] arc length from the start,
    "error" [m], "heading_error" [rad], "v" [m/s]}``.

    Raises
    ------
    NoPathFound
        A via the reference misses (distance or heading beyond its tolerance; field ``via.<k>``): not
        expected for a plan made through the vias, checked as every bound is.

    A via is never a rest of the reference (it lies inside a straight); its ``v`` is small only where a
    leg's cusp follows it closely (vias closer to their neighbours than the legs can turn in).
    """
    duration = float(ref.duration)
    t = np.linspace(0.0, duration, max(2, int(math.ceil(duration / PASS_DT)) + 1))
    smp = ref.sample(t)
    x, y, th, v = (np.asarray(a, dtype=float) for a in (smp.x, smp.y, smp.theta, smp.v))
    ds = np.hypot(np.diff(x), np.diff(y))
    s = np.concatenate(([0.0], np.cumsum(ds)))
    out = []
    i0 = 0
    for k, via in enumerate(vias):
        d = np.hypot(x[i0:] - via.x, y[i0:] - via.y)
        inside = d <= via.tol_xy
        if not np.any(inside):
            raise NoPathFound(f"the reference misses via {k} by {float(d.min()):.3f} m", field=f"via.{k}")
        # each pass within the distance tolerance (a leg may loop over a via before it takes its straight):
        # the first whose heading matches, at its nearest sample
        edges = np.flatnonzero(np.diff(np.concatenate(([0], inside.astype(np.int8), [0]))))
        tol_th = via.tol_theta if via.tol_theta is not None else DEFAULT_VIA_TOLERANCE[1]
        best = None
        for lo, hi in zip(edges[::2], edges[1::2], strict=True):
            j = lo + int(np.argmin(d[lo:hi]))
            head = abs(wrap_angle(float(th[i0 + j]) - via.theta)) if via.theta is not None else 0.0
            if best is None or (head <= tol_th < best[1]):
                best = (j, head)
            if head <= tol_th:
                break
        j, head = best
        i = i0 + j
        if via.tol_theta is not None and head > via.tol_theta:
            raise NoPathFound(f"the reference passes via {k} {math.degrees(head):.1f} deg off its heading",
                              field=f"via.{k}")
        if via.tol_theta is None:
            head = 0.0  # a position-only via holds no heading
        out.append({"t": float(t[i]), "s": float(s[i]), "error": float(d[j]), "heading_error": head,
                    "v": float(v[i])})
        i0 = i
    return out
