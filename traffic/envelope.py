"""The floor a park or point goal can sweep: the tracker's closed loop simulated from the cart's pose.

A park goal's cart does not drive straight to its goal: law (28) pulls it towards the parking reference
(:class:`planner.reference.parking.ParkingReference`, oscillating along the goal heading from rest at
the goal) with commands bounded by the tracker's limiter, and the transient from a far start pose turns,
reverses and swings across the goal's axis (from (0, 0, 0) to (4.0, 0.8, pi) it passes 0.45 m beside the
straight way).  A point goal's controlled point N goes straight only while no bound is active, and the
mid-axle point M, which the footprint is drawn about, is |d| away from it.  So the region a park or
point goal reserves is what the real loop sweeps, simulated here, offline, with the tracker's own parts:

- the law (:func:`control.catalogue.make_law`: the goal's law, or the loop's default law of the mode, at
  the law's d), the errors (:func:`control.kinematics.tracking_error`,
  :func:`~control.kinematics.point_error`),
  the limiter (:func:`control.limiter.limit`, the loop's bounds and the cart's wheels), the exact motion
  under each held command (:func:`control.kinematics.integrate_exact`), at the loop's rate, from rest;
- for a park goal, the parking reference the tracker builds (the fastest the planner's default limits
  allow, at the goal's amplitude), its clock started :data:`PARK_DELAYS` late as well (the tracker's
  first tick comes after the reference's t0; a later start shifts the transient, about 0.26 m per second
  on the example above), all these runs at once (one vectorised loop).

A park run ends when it has stayed converged (:data:`CONVERGED_POS`, :data:`CONVERGED_HEAD`) for
:data:`CALM_TIME`: from then on law (28) keeps V = x^2 + y^2 + theta^2/g2 from growing and the amplitude
only shrinks, so the cart stays within about CONVERGED_POS of the swing (reserved with radius
SWING_SLACK * CONVERGED_POS).  A point run ends when its controlled point rests on the goal.  No run
goes past :data:`MAX_SIM_TIME`.  A run that never converges adds the disc about the goal of
its last positions' largest distance from the goal.

:func:`cover` turns the sampled positions into capsules: the first run's path simplified to within
:data:`SIMPLIFY_TOL`, each segment's radius widened so that it holds every sampled position (of every
run) nearest to it, each position widened by half its distance to the nearest position of a neighbouring
run (a delay between two simulated ones passes between them), plus :data:`SAMPLE_SLACK` of a tick's
travel (a position between two ticks).  The schedule widens these by the footprint and the tracking
margin (:meth:`traffic.schedule.TrafficSchedule.park_region`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from control import kinematics as kin
from control.cart import DEFAULT_CART, CartParams
from control.catalogue import default_d, make_law
from control.laws import LawError
from control.limiter import CommandLimits, limit
from control.loop import DEFAULT_LOOP, LoopParams
from planner.reference.parking import ParkingReference
from traffic.geometry import point_segment_distance

__all__ = [
    "CONVERGED_HEAD",
    "CONVERGED_POS",
    "MAX_SIM_TIME",
    "PARK_DELAYS",
    "SAMPLE_SLACK",
    "SIMPLIFY_TOL",
    "Envelope",
    "cover",
    "park_envelope",
    "point_envelope",
]

#: [s] late starts of the parking reference's clock simulated (the tracker's first tick after t0).
PARK_DELAYS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)
#: [m], [rad] a park run is converged while its position and heading tracking errors stay below these.
CONVERGED_POS = 0.02
CONVERGED_HEAD = 0.05
#: [-] the swing's capsule radius in CONVERGED_POS: where a converged cart keeps following the reference.
SWING_SLACK = 2.0
#: [m], [m/s] a point run is over once its controlled point is this near the goal, this slow.
POINT_DONE_POS = 0.005
POINT_DONE_SPEED = 0.01
#: [s] a park run is over once it stayed converged this long.
CALM_TIME = 1.0
#: [-] ticks of reference samples computed in one call.
REF_CHUNK = 256
#: [s] no run is simulated longer (the tracker's no-progress timeout is 30 s by default).
MAX_SIM_TIME = 60.0
#: [m] the simulated path is simplified to within this before it becomes capsules.
SIMPLIFY_TOL = 0.03
#: [-] the positions at most a tick apart: one between two is within v_max / rate / 2 of one of them.
SAMPLE_SLACK = 0.5


@dataclass(frozen=True)
class Envelope:
    """What a goal's closed loop sweeps: capsules about the mid-axle point M.

    ``segs`` (n, 2, 2) [m] and ``radii`` (n,) [m]: every simulated position of M lies within
    ``radii[i]`` of ``segs[i]`` for some i (widen by the footprint and margin to reserve it).
    """

    segs: np.ndarray  # [m] (n, 2, 2)
    radii: np.ndarray  # [m] (n,)
    converged: bool  # every run converged within MAX_SIM_TIME
    sim_time: float  # [s] simulated time of the longest run
    runs: int  # [-] runs simulated at once


def _command_limits(loop: LoopParams, cart: CartParams) -> CommandLimits:
    return CommandLimits(loop.v_max, loop.omega_max, loop.a_max, loop.alpha_max, cart.wheel_radius,
                         cart.half_axle, cart.max_wheel_speed)


def _law(spec: Mapping[str, Any] | None, default: Mapping[str, Any], d: float | None):
    spec = dict(spec or default)
    name = spec.get("name")
    d = default_d(name) if d is None else float(d)
    return make_law({"name": name, "gains": spec.get("gains") or {}}, d), d


def park_envelope(
    start,
    goal,
    amplitude: float,
    law: Mapping[str, Any] | None = None,
    loop: LoopParams = DEFAULT_LOOP,
    cart: CartParams = DEFAULT_CART,
    delays: tuple[float, ...] = PARK_DELAYS,
) -> Envelope:
    """What a park goal from ``start`` (x [m], y [m], theta [rad], at rest) to ``goal`` sweeps.

    Parameters
    ----------
    amplitude : float
        [m] the parking reference's amplitude (the tracker's default: ``wire.payloads.DEFAULT_PARK``).
    law : dict, optional
        The goal's tracking law ``{"name", "gains"}``; None: the loop's default.
    delays : tuple of float
        [s] late starts of the reference's clock simulated, ascending, the first 0.

    Raises
    ------
    control.laws.LawError
        The law cannot be built (a run whose law fails on its inputs ends there, not converged).
    """
    fn, d = _law(law, loop.tracking_law, None)
    ref = ParkingReference.within_limits(tuple(float(v) for v in goal), amplitude=float(amplitude))
    delay = np.asarray(delays, dtype=float)
    k = delay.size
    dt = 1.0 / loop.rate
    lim = _command_limits(loop, cart)
    x, y, th = (np.full(k, float(v)) for v in start[:3])
    v, w = np.zeros(k), np.zeros(k)
    need = max(1, int(math.ceil(CALM_TIME / dt)))  # converged ticks in a row that end a run
    calm = np.zeros(k, dtype=int)
    done = np.zeros(k, dtype=bool)
    n_max = int(math.ceil(MAX_SIM_TIME / dt))
    pts = np.empty((n_max + 1, k, 2))
    pts[0, :, 0], pts[0, :, 1] = x, y
    n = 0
    failed = False
    for c0 in range(0, n_max, REF_CHUNK):  # the reference does not depend on the cart: sampled ahead
        m = min(REF_CHUNK, n_max - c0)
        tt = delay[None, :] + dt * np.arange(c0, c0 + m)[:, None]
        s = ref.sample(tt.ravel())
        rx, ry, rth, rv, rw = (np.asarray(a, dtype=float).reshape(m, k)
                               for a in (s.x, s.y, s.theta, s.v, s.omega))
        for j in range(m):
            n = c0 + j + 1
            ex, ey, eth = kin.tracking_error(x, y, th, rx[j], ry[j], rth[j], d)
            try:
                vc, wc = fn(ex, ey, eth, rv[j], rw[j])
            except LawError:  # the tracker fails the goal and stops the cart here
                failed, n = True, n - 1
                break
            v, w = limit(vc, wc, v, w, dt, lim)
            x, y, th = kin.integrate_exact(x, y, th, v, w, dt)
            pts[n, :, 0], pts[n, :, 1] = x, y
            ok = (np.hypot(ex, ey) <= CONVERGED_POS) & (np.abs(eth) <= CONVERGED_HEAD)
            calm = np.where(ok, calm + 1, 0)
            done |= calm >= need
            if np.all(done):
                break
        if failed or np.all(done):
            break
    pts = pts[: n + 1]
    extra = []
    if not np.all(done):  # the disc about the goal its last positions reach
        tail = pts[-need:].reshape(-1, 2)
        r = float(np.max(np.hypot(tail[:, 0] - goal[0], tail[:, 1] - goal[1])))
        extra.append((np.array([goal[:2], goal[:2]], dtype=float), r))
    u = np.array([math.cos(ref.goal[2]), math.sin(ref.goal[2])])
    g = np.array(ref.goal[:2])
    # the swing, as a capsule of the cover: the positions along it widen it, not the way in
    swing_seg = np.array([[g - ref.amplitude * u, g + ref.amplitude * u]])
    swing = swing_seg, np.array([SWING_SLACK * CONVERGED_POS])
    segs, radii = cover(np.transpose(pts, (1, 0, 2)), loop.v_max / loop.rate, swing)
    if extra:
        segs = np.concatenate([segs, np.array([e[0] for e in extra])])
        radii = np.concatenate([radii, [e[1] for e in extra]])
    return Envelope(segs, radii, bool(np.all(done)), n * dt, k)


def point_envelope(
    start,
    goal,
    law: Mapping[str, Any] | None = None,
    d: float | None = None,
    loop: LoopParams = DEFAULT_LOOP,
    cart: CartParams = DEFAULT_CART,
) -> Envelope:
    """What a point goal from ``start`` (x [m], y [m], theta [rad], at rest) to the point ``goal`` [m]
    sweeps: M's path while the controlled point N (d [m] ahead, the law's default when None) is brought
    to the goal.  Raises control.laws.LawError when the law cannot be built."""
    fn, d = _law(law, loop.point_law, d)
    dt = 1.0 / loop.rate
    lim = _command_limits(loop, cart)
    x, y, th = (np.array([float(v)]) for v in start[:3])
    gx, gy = np.array([float(goal[0])]), np.array([float(goal[1])])
    v, w = np.zeros(1), np.zeros(1)
    z = np.zeros(1)
    n_max = int(math.ceil(MAX_SIM_TIME / dt))
    pts = np.empty((n_max + 1, 2))
    pts[0] = (x[0], y[0])
    done = False
    n = 0
    for n in range(1, n_max + 1):
        ex, ey = kin.point_error(x, y, th, gx, gy, d)
        if math.hypot(ex[0], ey[0]) <= POINT_DONE_POS and abs(v[0]) <= POINT_DONE_SPEED:
            done = True
            n -= 1
            break
        try:
            vc, wc = fn(ex, ey, z, z, z)
        except LawError:  # the tracker fails the goal and stops the cart here
            n -= 1
            break
        v, w = limit(vc, wc, v, w, dt, lim)
        x, y, th = kin.integrate_exact(x, y, th, v, w, dt)
        pts[n] = (x[0], y[0])
    pts = pts[: n + 1]
    segs, radii = cover(pts[None], loop.v_max / loop.rate)
    if not done:
        r = float(np.max(np.hypot(pts[:, 0] - goal[0], pts[:, 1] - goal[1])))
        segs = np.concatenate([segs, [[goal[:2], goal[:2]]]])
        radii = np.concatenate([radii, [r]])
    return Envelope(segs, radii, done, n * dt, 1)


def _simplify(p: np.ndarray, tol: float) -> np.ndarray:
    """Indices of the Ramer-Douglas-Peucker simplification of the polyline ``p`` (n, 2) to ``tol`` [m]."""
    keep = np.zeros(p.shape[0], dtype=bool)
    keep[[0, -1]] = True
    stack = [(0, p.shape[0] - 1)]
    while stack:
        i, j = stack.pop()
        if j <= i + 1:
            continue
        dist = point_segment_distance(p[i + 1 : j], p[i][None], p[j][None])
        m = int(np.argmax(dist))
        if dist[m] > tol:
            stack.extend(((i, i + 1 + m), (i + 1 + m, j)))
            keep[i + 1 + m] = True
    return np.flatnonzero(keep)


def cover(runs: np.ndarray, step: float, fixed: tuple[np.ndarray, np.ndarray] | None = None
          ) -> tuple[np.ndarray, np.ndarray]:
    """Capsules holding every sampled position of ``runs`` (k, n, 2) [m], runs of neighbouring delays
    next to each other; ``step`` [m] the most a run moves between two samples.

    Returns the segments (m, 2, 2) of the first run's simplified path, then the ``fixed`` ones (segments
    (f, 2, 2) [m] and their least radii (f,) [m], e.g. the parking swing), and their radii (m + f,) [m]:
    the largest, over the positions nearest to each segment, of the position's distance plus half its
    distance to the nearest position of a neighbouring run (where a run of a delay between the two
    passes), at least SIMPLIFY_TOL (a fixed segment: its own radius), plus SAMPLE_SLACK * step.  A
    position on a fixed segment widens no path segment.
    """
    runs = np.asarray(runs, dtype=float)
    first = runs[0]
    idx = _simplify(first, SIMPLIFY_TOL)
    if idx.size < 2:
        idx = np.array([0, 0])
    segs = np.stack([first[idx[:-1]], first[idx[1:]]], axis=1)  # (m, 2, 2)
    least = np.full(segs.shape[0], SIMPLIFY_TOL)
    if fixed is not None:
        segs = np.concatenate([segs, np.asarray(fixed[0], dtype=float).reshape(-1, 2, 2)])
        least = np.concatenate([least, np.asarray(fixed[1], dtype=float)])
    k, n = runs.shape[:2]
    between = np.zeros((k, n))  # [m] half the distance to the nearest position of a neighbouring run
    for i in range(k - 1):
        between[i] = np.maximum(between[i], 0.5 * cKDTree(runs[i + 1]).query(runs[i])[0])
        between[i + 1] = np.maximum(between[i + 1], 0.5 * cKDTree(runs[i]).query(runs[i + 1])[0])
    pts, slack = runs.reshape(-1, 2), between.ravel()
    dist = np.empty((pts.shape[0], segs.shape[0]))
    for j in range(segs.shape[0]):
        dist[:, j] = point_segment_distance(pts, segs[j, 0][None], segs[j, 1][None])
    near = np.argmin(dist, axis=1)
    radii = least.copy()
    np.maximum.at(radii, near, dist[np.arange(pts.shape[0]), near] + slack)
    return segs, radii + SAMPLE_SLACK * step
