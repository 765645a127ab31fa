"""Timing of a curvature-continuous path: the reference rests only where it must (cusps, the goal and any
remaining jump of curvature), and keeps moving from a line into a clothoid into an arc.

Along a piece of curvature kappa(s) = kappa0 + sharpness * s, with v_r = direction * s_dot,

    theta_dot_r = kappa * v_r,        theta_ddot_r = direction * sharpness * v_r^2 + kappa * v_r_dot,

so each piece gets a speed cap and an acceleration cap that keep both within the limits:

    v_cap = min(v_max, omega_max / kappa_abs_max, sqrt(SHARPNESS_SHARE * alpha_max / |sharpness|)),
    a_cap = min(a_max, (alpha_max - |sharpness| v_cap^2) / kappa_abs_max).

Between two rests, the speeds at the piece junctions (where the acceleration is 0) are the largest that
the caps and a jerk-limited change of speed within each piece allow (forward and backward passes over the
closed-form distance of a jerk-limited speed change); each piece is then one time-optimal Ruckig profile
from (0, u_k, 0) to (length, u_k+1, 0) under its caps, checked like
:func:`planner.timing.segment.time_segment`.
Because the acceleration is 0 at every junction and kappa is continuous, v_r, theta_dot_r and v_r_dot
are continuous; theta_ddot_r is bounded (it may jump where the sharpness does).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from ruckig import InputParameter, Result, Ruckig, RuckigError, Trajectory

from planner.limits import Limits
from planner.smoothing.clothoid import Piece, rests
from planner.timing.segment import (
    FINAL_STATE_TOL,
    LIMIT_RTOL,
    JerkProfile,
    TimingError,
    TimingStatus,
    split_profile,
)
from planner.timing.topp import time_run_topp

#: Share of alpha_max a clothoid may use for the sharpness term sharpness * v^2 (the rest is for kappa * a).
SHARPNESS_SHARE = 0.5
#: Pieces whose speed and acceleration caps are within this ratio share one profile.
MERGE_RATIO = 0.85
#: Pieces shorter than this [m] join a slower neighbour's profile.
MERGE_LENGTH = 0.15
#: Junction speeds are lowered by this factor when a piece cannot be timed between them.
RETRY_FACTOR = 0.7
#: Attempts before a junction falls back to rest.
MAX_RETRIES = 6


def piece_caps(pc: Piece, limits: Limits) -> tuple[float, float]:
    """(v_cap [m/s], a_cap [m/s^2]) of a piece: the bounds on |v_r| and |v_r_dot| along it."""
    k = pc.kappa_abs_max
    sg = abs(pc.sharpness)
    v = limits.v_max
    if k > 0.0:
        v = min(v, limits.omega_max / k)
    if sg > 0.0:
        v = min(v, math.sqrt(SHARPNESS_SHARE * limits.alpha_max / sg))
    a = limits.a_max
    if k > 0.0:
        a = min(a, (limits.alpha_max - sg * v * v) / k)
    return v, a


def speed_change_distance(v0: float, v1: float, a: float, j: float) -> float:
    """[m] distance of the quickest jerk-limited change of speed from v0 to v1 [m/s], at rest acceleration
    at both ends (a [m/s^2], j [m/s^3] limits); the profile is symmetric, so its mean speed is (v0 + v1)/2."""
    dv = abs(v1 - v0)
    t = dv / a + a / j if dv >= a * a / j else 2.0 * math.sqrt(dv / j)
    return 0.5 * (v0 + v1) * t


def reachable_speed(v0: float, length: float, cap: float, a: float, j: float) -> float:
    """[m/s] the largest speed <= cap reachable from v0 (or from which v0 is reachable) within ``length``.

    Inverts :func:`speed_change_distance` in closed form: with dv = v1 - v0, the distance is
    (2 v0 + dv) u / sqrt(j) with u = sqrt(dv) while dv < a^2 / j (a cubic in u), and
    (2 v0 + dv) (dv / a + a / j) / 2 beyond (a quadratic in dv).
    """
    if speed_change_distance(v0, cap, a, j) <= length:
        return cap
    if speed_change_distance(v0, v0 + a * a / j, a, j) >= length:
        # u^3 + 2 v0 u - length sqrt(j) = 0, one real root (Cardano)
        p, q = 2.0 * v0, -length * math.sqrt(j)
        r = math.sqrt(q * q / 4.0 + p**3 / 27.0)
        u = math.copysign(abs(-q / 2.0 + r) ** (1 / 3), -q / 2.0 + r) + math.copysign(
            abs(-q / 2.0 - r) ** (1 / 3), -q / 2.0 - r
        )
        dv = u * u
    else:
        # dv^2 / (2 a) + dv (v0 / a + a / (2 j)) + v0 a / j - length = 0
        qa, qb, qc = 0.5 / a, v0 / a + 0.5 * a / j, v0 * a / j - length
        dv = (-qb + math.sqrt(qb * qb - 4.0 * qa * qc)) / (2.0 * qa)
    # never trust the last bit: step back until the distance fits
    v1 = min(cap, v0 + max(0.0, dv))
    while v1 > v0 and speed_change_distance(v0, v1, a, j) > length:
        v1 = v0 + (v1 - v0) * (1.0 - 1e-12) - 1e-15
    return max(v0, v1)


def junction_speeds(pieces, caps: list[tuple[float, float]], j_max: float) -> np.ndarray:
    """Speeds [m/s] at the n + 1 ends of a run of n pieces (or zones: anything with a ``length``): 0 at
    both ends, the smaller cap at every junction, lowered by forward and backward passes."""
    n = len(pieces)
    u = np.zeros(n + 1)
    for k in range(1, n):
        u[k] = min(caps[k - 1][0], caps[k][0])
    for _ in range(2):
        for k in range(n):  # forward: what can be reached
            u[k + 1] = min(u[k + 1], reachable_speed(u[k], pieces[k].length, caps[k][0], caps[k][1], j_max))
        for k in range(n - 1, -1, -1):  # backward: what can be stopped from
            u[k] = min(u[k], reachable_speed(u[k + 1], pieces[k].length, caps[k][0], caps[k][1], j_max))
    return u


def profile(length: float, u0: float, u1: float, v_cap: float, a_cap: float, j_max: float) -> JerkProfile:
    """Time-optimal Ruckig profile of s from (0, u0, 0) to (length, u1, 0), checked.

    Raises
    ------
    TimingError
        Ruckig failed, inserted a brake phase, missed the final state, reversed or broke a cap.
    """
    otg = Ruckig(1)
    inp = InputParameter(1)
    inp.current_position = [0.0]
    inp.current_velocity = [u0]
    inp.current_acceleration = [0.0]
    inp.target_position = [length]
    inp.target_velocity = [u1]
    inp.target_acceleration = [0.0]
    inp.max_velocity = [v_cap]
    inp.min_velocity = [0.0]
    inp.max_acceleration = [a_cap]
    inp.max_jerk = [j_max]
    traj = Trajectory(1)
    try:
        result = otg.calculate(inp, traj)
    except RuckigError as exc:
        raise TimingError(
            TimingStatus.RUCKIG_ERROR, f"Ruckig rejected a piece: {str(exc).strip()[:120]}"
        ) from exc
    if result not in (Result.Working, Result.Finished):
        raise TimingError(TimingStatus.RUCKIG_ERROR, f"Ruckig failed on a {length:.6g} m piece: {result}")
    prof = traj.profiles[0][0]
    if prof.brake.duration != 0.0 or prof.accel.duration != 0.0:
        raise TimingError(TimingStatus.FALLBACK_PROFILE, "Ruckig inserted a brake/limit pre-phase")
    t = np.concatenate([[0.0], np.cumsum(np.asarray(prof.t, dtype=float))])
    p = np.asarray(prof.p, dtype=float)
    v = np.asarray(prof.v, dtype=float)
    a = np.asarray(prof.a, dtype=float)
    out = JerkProfile(t=t, j=np.asarray(prof.j, dtype=float), p=p[:-1], v=v[:-1], a=a[:-1])
    s_end, v_end, a_end = (float(z[0]) for z in out.evaluate(np.array([t[-1]])))
    tol = FINAL_STATE_TOL * max(1.0, length, float(t[-1]))
    if abs(s_end - length) > tol or abs(v_end - u1) > tol or abs(a_end) > tol:
        raise TimingError(
            TimingStatus.FINAL_STATE_MISSED, f"profile ends at s={s_end!r}, v={v_end!r}, a={a_end!r}"
        )
    tau = np.concatenate([t, np.linspace(0.0, t[-1], 64)])
    _, vv, aa = out.evaluate(tau)
    if (
        np.min(vv) < -1e-9
        or np.max(vv) > v_cap * (1 + LIMIT_RTOL) + 1e-12
        or np.max(np.abs(aa)) > a_cap * (1 + LIMIT_RTOL) + 1e-12
        or np.max(np.abs(out.j)) > j_max * (1 + LIMIT_RTOL)
    ):
        raise TimingError(TimingStatus.LIMIT_EXCEEDED, "profile reverses or exceeds a piece cap")
    return out


class _Zone(NamedTuple):
    """Consecutive pieces timed by one profile under the smallest of their caps."""

    members: list[int]  # piece indices
    length: float  # [m]


def zones(
    pieces: list[Piece], caps: list[tuple[float, float]]
) -> tuple[list[_Zone], list[tuple[float, float]]]:
    """Group consecutive pieces whose caps are within MERGE_RATIO of each other, and short pieces (below
    MERGE_LENGTH) with a slower neighbour: fewer junctions where the acceleration must be 0."""
    groups, gcaps = [[0]], [caps[0]]
    for k in range(1, len(pieces)):
        (v, a), (zv, za) = caps[k], gcaps[-1]
        similar = min(v, zv) >= MERGE_RATIO * max(v, zv) and min(a, za) >= MERGE_RATIO * max(a, za)
        short_faster = pieces[k].length < MERGE_LENGTH and v >= zv and a >= za
        last = groups[-1]
        prev_short_faster = len(last) == 1 and pieces[last[0]].length < MERGE_LENGTH and zv >= v and za >= a
        if similar or short_faster or prev_short_faster:
            last.append(k)
            gcaps[-1] = (min(v, zv), min(a, za))
        else:
            groups.append([k])
            gcaps.append((v, a))
    return [_Zone(g, float(sum(pieces[i].length for i in g))) for g in groups], gcaps


def time_run(pieces: list[Piece], limits: Limits, v_caps: np.ndarray | None = None) -> list[JerkProfile]:
    """One profile per piece of a run between two rests (at rest at both ends): one checked Ruckig profile
    per zone (:func:`zones`), split at the pieces' ends; ``v_caps`` (shape (len(pieces),), [m/s]) caps the
    speed of each piece below ``limits.v_max`` (None: none)."""
    caps = [piece_caps(pc, limits) for pc in pieces]
    if v_caps is not None:
        caps = [(min(v, float(cap)), a) for (v, a), cap in zip(caps, v_caps, strict=True)]
    for pc, (v, a) in zip(pieces, caps, strict=True):
        if not (v > 0.0 and a > 0.0):
            raise TimingError(
                TimingStatus.LIMIT_EXCEEDED, f"a piece of sharpness {pc.sharpness:g} has no speed"
            )
    zs, zcaps = zones(pieces, caps)
    u = junction_speeds(zs, zcaps, limits.j_max)
    for attempt in range(MAX_RETRIES + 1):
        out = []
        failed = None
        for k, z in enumerate(zs):
            try:
                prof = profile(z.length, float(u[k]), float(u[k + 1]), zcaps[k][0], zcaps[k][1], limits.j_max)
            except TimingError:
                failed = k
                break
            out.extend(split_profile(prof, [pieces[i].length for i in z.members]))
        if failed is None:
            return out
        u[failed] *= RETRY_FACTOR
        u[failed + 1] *= RETRY_FACTOR
        if attempt == MAX_RETRIES - 1:
            u[failed] = u[failed + 1] = 0.0
        u = np.minimum(u, junction_speeds(zs, zcaps, limits.j_max))
    raise TimingError(TimingStatus.RUCKIG_ERROR, "no junction speeds could be timed")


def quickest_run(pieces: list[Piece], limits: Limits, v_caps: np.ndarray | None = None) -> list[JerkProfile]:
    """The quicker of the two timings of a run between rests: the time-optimal speed profile averaged
    into a jerk-limited one (:func:`planner.timing.topp.time_run_topp`) and the zone timing
    (:func:`time_run`), each certified on its samples; either may fail alone.  ``v_caps`` as for
    :func:`time_run`.  The zone timing runs first: the TOPP one gives up as soon as its speed profile
    alone lasts as long (it can only be slower once averaged), before it is checked on its samples.

    Raises
    ------
    TimingError
        Both failed (the zone timing's error).
    """
    try:
        zoned = time_run(pieces, limits, v_caps)
    except TimingError as exc:
        zoned, error = None, exc
    beat = math.inf if zoned is None else sum(p.duration for p in zoned)
    try:
        fast = time_run_topp(pieces, limits, v_caps, beat)
    except TimingError:
        fast = None
    if zoned is None:
        if fast is None:
            raise error
        return fast
    if fast is None or beat <= sum(p.duration for p in fast):
        return zoned
    return fast


def time_pieces(pieces: list[Piece], limits: Limits, v_caps: np.ndarray | None = None) -> list[JerkProfile]:
    """One profile per piece; the cart rests at the cusps, the goal and every jump of curvature only
    (each run between rests timed by :func:`quickest_run`).  ``v_caps`` (shape (len(pieces),), [m/s])
    caps the speed of each piece below ``limits.v_max`` (:mod:`planner.caps`; None: none).

    Raises
    ------
    TimingError
    """
    if not pieces:
        return []
    cuts = [i + 1 for i in rests(pieces)]
    out: list[JerkProfile] = []
    for a, b in zip([0, *cuts], [*cuts, len(pieces)], strict=True):
        out.extend(quickest_run(pieces[a:b], limits, None if v_caps is None else v_caps[a:b]))
    return out
