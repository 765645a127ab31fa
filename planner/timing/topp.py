"""Near-time-optimal timing of a run of curvature-continuous pieces: a time-optimal path parameterisation
(TOPP) of the speed, then jerk limiting by a moving average.

Along a piece of curvature kappa(s) = kappa0 + sharpness * s, with the path speed u = s_dot >= 0 and the
path acceleration s_ddot (v_r = direction * u, a_r = direction * s_ddot),

    |v_r| = u <= v_max,     |omega_r| = |kappa| u <= omega_max,     |a_r| = |s_ddot| <= a_max,
    |alpha_r| = |sharpness u^2 + kappa s_ddot| <= alpha_max.

**1. The speed profile** (:func:`speed_profile`).  The run is cut into cells of at most :data:`CELL_LENGTH`
(and at every piece end).  On each cell, x = u^2 is linear in s (s_ddot constant), and the cell gets a
bound on x (the speed and turn-rate bounds at the cell's largest |kappa|, and sharpness x <= alpha_max, so
that the cart may hold its speed) and bounds on the acceleration and the deceleration (a_max and what
alpha_max leaves of |kappa| s_ddot, at the cell's worst x).  These bounds do not depend on x, so the
forward pass (accelerate as hard as allowed, never above the bound) and the backward pass (the same from
the end) are running minima, ``np.minimum.accumulate`` of ``x_lim - C`` with C the cumulated
``2 ds a``: the profile min(forward, backward) is the time-optimal one on the cells (TOPP-RA gives the
same to within 1 % on the benchmark paths).

**2. Jerk limiting** (:func:`smoothed`).  The profile in time, u*(t), is piecewise linear (one slope per
cell).  Its moving average over the last ``w = a_max / j_max`` seconds,

    u(t) = (s*(t) - s*(t - w)) / w,      s(t) = (1 / w) int_{t-w}^{t} s*(tau) dtau,

has s_ddot(t) = (u*(t) - u*(t - w)) / w, the mean of s*_ddot over the window (within a_max), continuous,
and a piecewise-constant jerk (s*_ddot(t) - s*_ddot(t - w)) / w, within j_max wherever s*_ddot changes by
at most a_max within a window.  It lasts w longer than the TOPP profile (the ramp time a_max / j_max);
where s*_ddot swings by more (a peak or a dip of speed passed in less than w) the window is doubled
(2 a_max / j_max, any swing fits) — or the bound on x is cut there first (below).

**3. Certification** (:func:`check`).  The averaged motion is checked against every bound at its phase
starts and on samples every :data:`CHECK_DT`, at the position it is at.  Where it breaks one (averaging
mixes speeds of the window's positions, so it may run too fast into an arc), the bound on x is lowered
over the window's positions and steps 1-2 run again, at most :data:`MAX_REPAIRS` times; then the
caller falls back to :func:`planner.timing.piece.time_run`.  The reference is verified on its samples
again afterwards (:func:`planner.smoothing.certified.verify`).

v_r and v_r_dot = a_r are continuous, the jerk is bounded; theta_ddot_r = direction (sharpness v_r^2 +
kappa a_r) is bounded and jumps only where the sharpness does (a clothoid's ends).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from planner.limits import Limits
from planner.smoothing.clothoid import Piece
from planner.timing.segment import LIMIT_RTOL, JerkProfile, TimingError, TimingStatus, split_profile

#: [m] longest cell of the speed profile (cells also end at every piece end).
CELL_LENGTH = 0.05
#: [-] shares of alpha_max the term sharpness u^2 may take (the rest is left to kappa s_ddot, which the
#: averaging mixes over a window), tried in turn until one is certified
SHARPNESS_SHARES = (0.92, 0.75)
#: [-] the checks keep this relative margin below the speed, turn-rate and alpha bounds (their extremes may
#: fall between samples)
CHECK_MARGIN = 1e-3
#: [-] most cells in one run (longer runs get longer cells).
MAX_CELLS = 4000
#: [s] period of the samples the averaged motion is checked on (besides its phase starts).
CHECK_DT = 0.01
#: [-] where alpha_max was broken, the speed and the accelerations are cut to this share of what the
#: breach allows.
REPAIR_SHARE = 0.97
#: [-] where the speed or the turn rate was broken, the speed is cut to this share of what it allows.
REPAIR_SPEED_SHARE = 0.995
#: Most cuts of the bound on x at swings of the acceleration before the window is doubled instead.
MAX_SWING_REPAIRS = 8
#: Most repairs of the bound on x before the run falls back to the zone timing.
MAX_REPAIRS = 8
#: [s] phases shorter than this are merged into their neighbour.
MIN_PHASE = 1e-9


class Cells(NamedTuple):
    """The cells of a run: arc-length nodes and per-cell curvature data and bounds."""

    s: np.ndarray  # [m] nodes, shape (n + 1,)
    piece: np.ndarray  # [-] piece index of each cell, (n,)
    x_lim: np.ndarray  # [m^2/s^2] bound on u^2 over each cell, (n,)
    acc: np.ndarray  # [m/s^2] bound on s_ddot over each cell, (n,)
    dec: np.ndarray  # [m/s^2] bound on -s_ddot over each cell, (n,)


def cells(pieces: list[Piece], limits: Limits, share: float = SHARPNESS_SHARES[0],
          v_caps: np.ndarray | None = None) -> Cells:
    """The cells of a run of pieces and their bounds (see the module docstring); ``share`` [-] of
    alpha_max bounds sharpness u^2; ``v_caps`` (shape (len(pieces),), [m/s]), a cap on the speed of each
    piece below ``limits.v_max`` (:mod:`planner.caps`; None: none)."""
    lengths = np.array([p.length for p in pieces], dtype=float)
    ends = np.concatenate([[0.0], np.cumsum(lengths)])
    total = float(ends[-1])
    step = max(CELL_LENGTH, total / MAX_CELLS)
    n = max(1, math.ceil(total / step))
    s = np.unique(np.concatenate([np.linspace(0.0, total, n + 1), ends]))
    mid = 0.5 * (s[:-1] + s[1:])
    idx = np.clip(np.searchsorted(ends, mid, side="right") - 1, 0, len(pieces) - 1)
    k0 = np.array([p.kappa for p in pieces], dtype=float)[idx]
    sh = np.array([p.sharpness for p in pieces], dtype=float)[idx]
    ka = np.abs(k0 + sh * (s[:-1] - ends[idx]))
    kb = np.abs(k0 + sh * (s[1:] - ends[idx]))
    kmax = np.maximum(ka, kb)
    shabs = np.abs(sh)
    x_lim = np.full(mid.shape, limits.v_max**2)
    if v_caps is not None:
        x_lim = np.minimum(x_lim, np.asarray(v_caps, dtype=float)[idx] ** 2)
    turning = kmax > 0.0
    x_lim[turning] = np.minimum(x_lim[turning], (limits.omega_max / kmax[turning]) ** 2)
    sharp = shabs > 0.0
    x_lim[sharp] = np.minimum(x_lim[sharp], share * limits.alpha_max / shabs[sharp])
    # |sharpness u^2 + kappa s_ddot| <= alpha_max: where |kappa| grows the term sharpness u^2 has the sign
    # of kappa, so it eats into the acceleration; where it shrinks, into the deceleration
    acc = np.full(mid.shape, limits.a_max)
    dec = np.full(mid.shape, limits.a_max)
    spare = np.maximum(limits.alpha_max - shabs * x_lim, 0.0)  # at the cell's worst x
    full = np.full(mid.shape, limits.alpha_max)
    grow = kb > ka
    k_safe = np.where(turning, kmax, 1.0)
    acc = np.where(turning, np.minimum(acc, np.where(grow, spare, full) / k_safe), acc)
    dec = np.where(turning, np.minimum(dec, np.where(grow, full, spare) / k_safe), dec)
    return Cells(s, idx, x_lim, acc, dec)


def speed_profile(c: Cells, x_lim: np.ndarray, acc: np.ndarray, dec: np.ndarray) -> np.ndarray:
    """[m/s] the time-optimal speed at the nodes (0 at both ends) under the cell bounds.

    Forward: x_i = min_{k <= i} (xn_k + C_i - C_k), C the cumulated 2 ds acc; backward alike with dec.
    """
    h = np.diff(c.s)
    xn = np.minimum(np.concatenate([[0.0], x_lim]), np.concatenate([x_lim, [0.0]]))
    cf = np.concatenate([[0.0], np.cumsum(2.0 * h * acc)])
    xf = cf + np.minimum.accumulate(xn - cf)
    cb = np.concatenate([np.cumsum((2.0 * h * dec)[::-1])[::-1], [0.0]])
    xb = cb + np.minimum.accumulate((xf - cb)[::-1])[::-1]
    return np.sqrt(np.maximum(xb, 0.0))


class Motion(NamedTuple):
    """A piecewise-linear speed profile in time: node times, positions, speeds, cell accelerations."""

    t: np.ndarray  # [s] (n + 1,)
    s: np.ndarray  # [m] (n + 1,)
    u: np.ndarray  # [m/s] (n + 1,)
    a: np.ndarray  # [m/s^2] (n,)


def in_time(s: np.ndarray, u: np.ndarray) -> Motion:
    """The speed profile u(s) at the nodes as a motion in time (constant acceleration per cell)."""
    h = np.diff(s)
    mean = u[:-1] + u[1:]
    if np.any(mean <= 0.0):
        raise TimingError(TimingStatus.LIMIT_EXCEEDED, "the speed profile stops inside a run")
    dt = 2.0 * h / mean
    a = (u[1:] - u[:-1]) / dt
    return Motion(np.concatenate([[0.0], np.cumsum(dt)]), s, u, a)


def _integral(m: Motion, tau: np.ndarray) -> np.ndarray:
    """[m s] int_0^tau s*(t) dt of the motion, s* = 0 before 0 and its end position after its end."""
    T = float(m.t[-1])
    tc = np.clip(tau, 0.0, T)
    k = np.clip(np.searchsorted(m.t, tc, side="right") - 1, 0, m.a.shape[0] - 1)
    d = tc - m.t[k]
    s0, u0, a0 = m.s[:-1], m.u[:-1], m.a
    dts = np.diff(m.t)
    cell = s0 * dts + 0.5 * u0 * dts**2 + a0 * dts**3 / 6.0
    cum = np.concatenate([[0.0], np.cumsum(cell)])
    inside = cum[k] + s0[k] * d + 0.5 * u0[k] * d**2 + a0[k] * d**3 / 6.0
    return inside + np.maximum(tau - T, 0.0) * m.s[-1]


def _state(m: Motion, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(s*, u*, s*_ddot) at times tau (s* = 0 before 0, its end after; the acceleration of the phase
    starting at tau, 0 outside)."""
    T = float(m.t[-1])
    tc = np.clip(tau, 0.0, T)
    k = np.clip(np.searchsorted(m.t, tc, side="right") - 1, 0, m.a.shape[0] - 1)
    d = tc - m.t[k]
    s = m.s[k] + m.u[k] * d + 0.5 * m.a[k] * d * d
    u = m.u[k] + m.a[k] * d
    acc = np.where((tau < 0.0) | (tau >= T), 0.0, m.a[k])
    return np.where(tau < 0.0, 0.0, s), np.where((tau < 0.0) | (tau > T), 0.0, u), acc


def smoothed(m: Motion, w: float) -> JerkProfile:
    """The moving average of the motion over the last ``w`` [s], as one jerk profile (see the module
    docstring); it lasts ``w`` longer."""
    T = float(m.t[-1])
    knots = np.unique(np.concatenate([m.t, m.t + w]))
    keep = np.concatenate([[True], np.diff(knots) > MIN_PHASE])
    knots = knots[keep]
    knots[-1] = T + w
    starts = knots[:-1]
    mid = 0.5 * (knots[:-1] + knots[1:])
    _, _, a_now = _state(m, mid)
    _, _, a_then = _state(m, mid - w)
    j = (a_now - a_then) / w
    s1, u1, _ = _state(m, starts)
    s0, u0, _ = _state(m, starts - w)
    p = (_integral(m, starts) - _integral(m, starts - w)) / w
    v = (s1 - s0) / w
    # the acceleration is (u*(t) - u*(t - w)) / w (continuous)
    a = (u1 - u0) / w
    # merge consecutive phases of the same jerk (cruise)
    same = np.concatenate([[False], np.abs(np.diff(j)) <= 1e-12 * max(1.0, float(np.max(np.abs(j))))])
    first = ~same
    return JerkProfile(t=np.concatenate([starts[first], [T + w]]), j=j[first], p=p[first], v=v[first],
                       a=a[first])


def swings(m: Motion, w: float, limits: Limits) -> tuple[np.ndarray, np.ndarray]:
    """The windows [t - w, t] within which the TOPP acceleration swings by more than the averaging over
    ``w`` [s] keeps within j_max: their end times t [s] and whether each is a peak of speed (True: the
    acceleration falls) or a dip."""
    knots = np.unique(np.concatenate([m.t, m.t + w]))
    mid = 0.5 * (knots[:-1] + knots[1:])
    _, _, a_now = _state(m, mid)
    _, _, a_then = _state(m, mid - w)
    bad = np.abs(a_now - a_then) > limits.j_max * w * (1.0 + LIMIT_RTOL)
    return mid[bad], (a_now < a_then)[bad]


class Breach(NamedTuple):
    """Where an averaged motion breaks a bound: the times and what to do there."""

    t: np.ndarray  # [s] times of the breaches
    ratio: np.ndarray  # [-] < 1: the share of the motion's speed (or alpha) the broken bound allows
    u: np.ndarray  # [m/s] the speed there
    alpha: np.ndarray  # [-] True: alpha_max (or a_max) is broken there, not the speed or turn rate


def check(prof: JerkProfile, pieces: list[Piece], limits: Limits, v_caps: np.ndarray | None = None) -> Breach:
    """The breaches of the bounds by the profile ``prof`` of the run ``pieces`` (empty: none), on its
    phase starts and samples every :data:`CHECK_DT`; ``v_caps`` as for :func:`cells`."""
    T = prof.duration
    t = np.unique(np.concatenate([prof.t, np.linspace(0.0, T, max(2, math.ceil(T / CHECK_DT)) + 1)]))
    s, u, acc = prof.evaluate(t)
    lengths = np.array([p.length for p in pieces], dtype=float)
    ends = np.concatenate([[0.0], np.cumsum(lengths)])
    k = np.clip(np.searchsorted(ends, s, side="right") - 1, 0, len(pieces) - 1)
    sh = np.array([p.sharpness for p in pieces], dtype=float)[k]
    kap = np.array([p.kappa for p in pieces], dtype=float)[k] + sh * (s - ends[k])
    tol = 1.0 - CHECK_MARGIN
    u_ok = np.full(t.shape, limits.v_max * tol)
    if v_caps is not None:
        u_ok = np.minimum(u_ok, np.asarray(v_caps, dtype=float)[k] * tol)
    turning = np.abs(kap) > 0.0
    u_ok[turning] = np.minimum(u_ok[turning], limits.omega_max * tol / np.abs(kap[turning]))
    alpha = np.abs(sh * u * u + kap * acc)
    bad_u = (u > u_ok) | (u < -1e-9)
    bad_a = np.abs(acc) > limits.a_max * (1.0 + LIMIT_RTOL)
    bad_alpha = alpha > limits.alpha_max * tol
    bad = bad_u | bad_a | bad_alpha
    # the share of its bound each breach may keep: speed for a speed breach, alpha for an alpha breach
    ratio = np.minimum(np.where(bad_u, u_ok / np.maximum(u, 1e-300), 1.0),
                       np.where(bad_alpha, limits.alpha_max * tol / np.maximum(alpha, 1e-300), 1.0))
    ratio = np.where(bad_a, np.minimum(ratio, limits.a_max / np.maximum(np.abs(acc), 1e-300)), ratio)
    return Breach(t[bad], ratio[bad], u[bad], (bad_alpha | bad_a)[bad] & ~bad_u[bad])


def time_run_topp(pieces: list[Piece], limits: Limits, v_caps: np.ndarray | None = None,
                  beat: float = math.inf) -> list[JerkProfile]:
    """One profile per piece of a run between two rests, by TOPP and averaging (module docstring), with
    each of :data:`SHARPNESS_SHARES` in turn until one is certified; ``v_caps`` as for :func:`cells`.
    ``beat`` [s]: a run whose speed profile lasts this long or longer is given up at once (another timing
    of that duration is at hand; the checks of a slow profile's many samples would be wasted).

    Raises
    ------
    TimingError
        No certified profile within :data:`MAX_REPAIRS` repairs (the caller falls back).
    """
    error = None
    for share in SHARPNESS_SHARES:
        try:
            return _time_run(pieces, limits, cells(pieces, limits, share, v_caps), v_caps, beat)
        except TimingError as exc:
            error = error or exc
    assert error is not None
    raise error


def _time_run(pieces: list[Piece], limits: Limits, c: Cells, v_caps: np.ndarray | None,
              beat: float = math.inf) -> list[JerkProfile]:
    """:func:`time_run_topp` on the cells ``c`` of the run."""
    x_lim, acc, dec = c.x_lim.copy(), c.acc.copy(), c.dec.copy()
    if not np.all(x_lim > 0.0):
        raise TimingError(TimingStatus.LIMIT_EXCEEDED, "a cell of the run has no speed or acceleration")
    ramp = limits.a_max / limits.j_max
    swing_repairs = breach_repairs = 0
    while True:
        m = in_time(c.s, speed_profile(c, x_lim, acc, dec))
        if float(m.t[-1]) >= beat:  # each repair only slows it further
            raise TimingError(TimingStatus.LIMIT_EXCEEDED, f"the speed profile lasts {float(m.t[-1]):.3g} s, "
                              f"not less than {beat:.3g} s")
        t_sw, peak = swings(m, ramp, limits)
        if t_sw.size and swing_repairs < MAX_SWING_REPAIRS:
            # a peak or a dip of speed passed in less than the ramp time: cut the bound on x over the
            # window's positions so that the speed holds for a window there (a peak: half a ramp of
            # acceleration below its top; a dip: at its bottom)
            _cap_windows(c, m, x_lim, t_sw - ramp, t_sw, peak, ramp)
            swing_repairs += 1
            continue
        w = ramp if t_sw.size == 0 else 2.0 * ramp  # the doubled window fits any swing
        prof = smoothed(m, w)
        breach = check(prof, pieces, limits, v_caps)
        if breach.t.size == 0 and float(np.max(np.abs(prof.j))) <= limits.j_max * (1.0 + LIMIT_RTOL):
            return split_profile(prof, [p.length for p in pieces])
        if breach_repairs >= MAX_REPAIRS:
            raise TimingError(TimingStatus.LIMIT_EXCEEDED, "the averaged profile could not be certified")
        breach_repairs += 1
        # the averaged motion at t mixes the TOPP speeds and accelerations of the positions passed in
        # [t - w, t]: lower the bound on x over those cells to what the speed bound broken at t allows,
        # or the accelerations there to what alpha_max allows
        lo, _, _ = _state(m, breach.t - w)
        hi, _, _ = _state(m, breach.t)
        first = np.clip(np.searchsorted(c.s, lo, side="right") - 2, 0, x_lim.shape[0] - 1)
        last = np.clip(np.searchsorted(c.s, hi, side="left") + 1, 1, x_lim.shape[0])
        ratio = np.minimum(breach.ratio, 1.0)
        for i0, i1, r, u, is_alpha in zip(first, last, ratio, breach.u, breach.alpha, strict=True):
            if is_alpha:
                acc[i0:i1] *= r * REPAIR_SHARE
                dec[i0:i1] *= r * REPAIR_SHARE
                x_lim[i0:i1] = np.minimum(x_lim[i0:i1], (u * (1.0 - 0.5 * (1.0 - r))) ** 2)
            else:
                x_lim[i0:i1] = np.minimum(x_lim[i0:i1], (u * r * REPAIR_SPEED_SHARE) ** 2)


def _cap_windows(c: Cells, m: Motion, x_lim: np.ndarray, t0: np.ndarray, t1: np.ndarray, peak: np.ndarray,
                 w: float) -> None:
    """Lower ``x_lim`` in place over the positions of the motion ``m`` in each window [t0, t1] [s], so
    that the speed holds for ``w`` [s] there: for a peak reached at a1 and left at a2 [m/s^2], to
    (top - w / (1/a1 + 1/a2))^2 (the time the motion spends above that speed is w); for a dip, to its
    bottom speed squared."""
    lo, u0, _ = _state(m, t0)
    hi, u1, _ = _state(m, t1)
    first = np.clip(np.searchsorted(c.s, lo, side="right") - 1, 0, x_lim.shape[0] - 1)
    last = np.clip(np.searchsorted(c.s, hi, side="left"), 1, x_lim.shape[0])
    for i0, i1, is_peak, ua, ub in zip(first, last, peak, u0, u1, strict=True):
        seg = m.u[i0:i1 + 1]
        if is_peak:
            a1 = max(float(np.max(m.a[i0:i1])), 1e-9)
            a2 = max(-float(np.min(m.a[i0:i1])), 1e-9)
            target = max(float(np.max(seg)) - w / (1.0 / a1 + 1.0 / a2), min(ua, ub))
        else:
            target = float(np.min(seg))
        if np.all(x_lim[i0:i1] <= target * target):  # already flat there: lower it further
            target = REPAIR_SHARE * float(np.min(seg))
        x_lim[i0:i1] = np.minimum(x_lim[i0:i1], target * target)
