"""The footprints a real tracker core drives a cart through, offline, and how far they leave a region.

:func:`drive` runs one goal through :class:`tracker.core.TrackerCore` with an exactly integrated cart (each
command held for a tick, :func:`control.kinematics.integrate_exact`) and returns the cart's true mid-axle
positions at every tick and mid-tick.  With ``noisy`` it adds what an offline envelope does not model: the
cart's slot among others, the phase of the staggered parking updates, poses a tick late (the tracker
predicts them) and a few millimetres of pose noise, all drawn from the given generator.
:func:`excursion` says how far the worst footprint reaches out of a region's capsules.
"""

from __future__ import annotations

import numpy as np

from control import kinematics as kin
from traffic.geometry import point_segment_distance
from traffic.reservations import DEFAULT_FOOTPRINT_RADIUS
from wire.payloads import Reference

__all__ = ["NOISE_TH", "NOISE_XY", "T0", "drive", "excursion"]

T0 = 1_000_000.0  # [s] UNIX-like time origin of the runs
NOISE_XY, NOISE_TH = 0.003, 0.003  # [m], [rad] standard deviation of the published poses' noise
ENDS = ("succeeded", "failed", "canceled")


def drive(mode: str, start, goal, rng: np.random.Generator, delay: float = 0.0, noisy: bool = True,
          seconds: float = 60.0, t0: float = T0, law: dict | None = None, trajectory: dict | None = None,
          park: dict | None = None, tolerance=None) -> tuple[np.ndarray, str | None]:
    """Drive a cart at rest at ``start`` (x [m], y [m], theta [rad]) to ``goal`` with a ``mode`` goal.

    ``delay`` [s]: the reference's t0 lies that long before the first tick.  ``trajectory`` (a path goal's
    planned reference JSON), ``park`` and ``tolerance`` [m, rad] go into the goal's reference message as
    given.  Returns the true positions (1 + 2 k, 2) [m] (the start, then each tick's mid-tick and tick: the
    tick ``k`` at ``t0 + k / rate``) and the goal's end state (None when it did not end within ``seconds``
    [s]); the run stops once the goal ended and the cart stands.
    """
    from tracker.core import TrackerCore
    from tracker.params import TrackerParams

    core = TrackerCore(TrackerParams(tracker_id="sweep"))
    if noisy:
        for j in range(int(rng.integers(0, 4))):  # the cart's slot among others
            core.slot(f"other{j}")
        core.ticks = int(rng.integers(0, 25))  # the phase of the staggered parking updates
    dt = 1.0 / core.p.rate
    extra = {"tolerance": tuple(tolerance)} if tolerance is not None else {}
    core.submit("c", Reference(goal_id="g", robot="c", mode=mode, t0=t0 - delay, goal=tuple(goal), law=law,
                               trajectory=trajectory, park=park, **extra))
    s = [float(start[0]), float(start[1]), float(start[2]), 0.0, 0.0]
    late = noisy and bool(rng.integers(0, 2))  # poses published one tick late
    prev = list(s)
    pts = [s[:2]]
    end = None
    for k in range(int(seconds / dt)):
        now = t0 + k * dt
        shown, stamp = (prev, now - dt) if late and k > 0 else (s, now)
        nx, ny, nth = rng.normal(0.0, (NOISE_XY, NOISE_XY, NOISE_TH)) if noisy else (0.0, 0.0, 0.0)
        core.set_pose("c", stamp, shown[0] + nx, shown[1] + ny, shown[2] + nth, shown[3], shown[4])
        send, events = core.tick(now)
        i = core.index["c"]
        v, w = (float(core.slots.cmd_v[i]), float(core.slots.cmd_w[i])) if i in send.tolist() else (0.0, 0.0)
        prev = list(s)
        for h in (0.5 * dt, dt):  # mid-tick and tick
            x, y, _ = kin.integrate_exact(s[0], s[1], s[2], v, w, h)
            pts.append([float(x), float(y)])
        s[0], s[1], s[2] = (float(q) for q in kin.integrate_exact(s[0], s[1], s[2], v, w, dt))
        s[3], s[4] = v, w
        end = next((e.state.value for e in events if e.state.value in ENDS), end)
        if end is not None and v == 0.0 and w == 0.0:
            break
    return np.array(pts), end


def excursion(pts: np.ndarray, tracks, footprint: float = DEFAULT_FOOTPRINT_RADIUS) -> float:
    """[m] how far the worst footprint (radius ``footprint`` about each of ``pts`` (n, 2) [m]) reaches out
    of the static capsules ``tracks`` (:class:`traffic.reservations.Track`); <= 0: each footprint lies
    inside one capsule."""
    best = np.full(pts.shape[0], np.inf)
    for tr in tracks:
        d = point_segment_distance(pts, tr.head[0][None], tr.head[1][None])
        best = np.minimum(best, d + footprint - tr.head_radius)
    return float(best.max())
