"""Jerk-limited timing of one constant-curvature segment with Ruckig (1-DoF arc length).

The segment is travelled rest to rest: s goes from 0 to its length with v = a = 0 at both
ends.  On an arc the rotational limits enter through the curvature
(``v <= omega_max/|kappa|``, ``a <= alpha_max/|kappa|``).  Ruckig's result is checked, not
trusted: the result enum, the brake/limit pre-phases, the final state and the limits.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from ruckig import InputParameter, Result, Ruckig, RuckigError, Trajectory

from planner.geometry import Segment
from planner.limits import Limits

#: Accepted error on the final arc length / speed / acceleration of a profile [m, m/s, m/s^2],
#: scaled by max(1, length [m], duration [s]) (Ruckig's phase times carry a relative rounding error).
FINAL_STATE_TOL = 1e-8
#: Accepted excess over a limit (relative).
LIMIT_RTOL = 1e-9
#: Bisection steps locating a piece end on a profile (:func:`split_profile`).
SPLIT_BISECTION_STEPS = 60


class TimingStatus(StrEnum):
    """Outcome of timing one segment."""

    OK = "OK"
    RUCKIG_ERROR = "RUCKIG_ERROR"
    FALLBACK_PROFILE = "FALLBACK_PROFILE"
    FINAL_STATE_MISSED = "FINAL_STATE_MISSED"
    LIMIT_EXCEEDED = "LIMIT_EXCEEDED"


class TimingError(RuntimeError):
    """Ruckig returned an unusable profile (``.status`` says why)."""

    def __init__(self, status: TimingStatus, message: str) -> None:
        super().__init__(message)
        self.status = status


@dataclass(frozen=True)
class JerkProfile:
    """Piecewise-cubic arc length s(tau) of one segment, tau in [0, duration].

    ``t`` holds the phase start times and the end time (shape (n+1,)), ``j`` the constant
    jerk of each phase (n,), ``p, v, a`` the state at each phase start (n,).
    """

    t: np.ndarray  # [s]
    j: np.ndarray  # [m/s^3]
    p: np.ndarray  # [m]
    v: np.ndarray  # [m/s]
    a: np.ndarray  # [m/s^2]

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def to_dict(self) -> dict:
        return {k: getattr(self, k).tolist() for k in ("t", "j", "p", "v", "a")}

    @classmethod
    def from_dict(cls, d: dict) -> JerkProfile:
        arrs = {k: np.asarray(d[k], dtype=float) for k in ("t", "j", "p", "v", "a")}
        n = arrs["j"].shape[0]
        if arrs["t"].shape != (n + 1,) or any(arrs[k].shape != (n,) for k in ("p", "v", "a")):
            raise ValueError("profile arrays have inconsistent lengths")
        return cls(**arrs)

    def evaluate(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, s_dot, s_ddot) at local times ``tau`` (clipped to [0, duration])."""
        tau = np.clip(tau, 0.0, self.t[-1])
        k = np.clip(np.searchsorted(self.t, tau, side="right") - 1, 0, self.j.shape[0] - 1)
        d = tau - self.t[k]
        j, a, v, p = self.j[k], self.a[k], self.v[k], self.p[k]
        s = p + d * (v + d * (0.5 * a + d * j / 6.0))
        sd = v + d * (a + 0.5 * d * j)
        sdd = a + d * j
        return s, sd, sdd


@dataclass(frozen=True)
class Knots:
    """The phases of consecutive profiles (one per piece of path) in one table, searched by
    :meth:`state` for any number of times at once.

    ``t0`` has shape (n + 1,) (piece start times and the end time), ``length`` and ``cum_len`` (n,),
    the phase arrays ``t, seg, j, p, v, a`` shape (K,) with K the total number of phases.
    """

    t0: np.ndarray  # [s] start time of each piece, then the total duration
    t: np.ndarray  # [s] start time of each phase
    seg: np.ndarray  # [-] index of the piece each phase belongs to
    j: np.ndarray  # [m/s^3] jerk of each phase
    p: np.ndarray  # [m] arc length along its piece at each phase start
    v: np.ndarray  # [m/s] speed at each phase start
    a: np.ndarray  # [m/s^2] acceleration at each phase start
    length: np.ndarray  # [m] length of each piece
    cum_len: np.ndarray  # [m] arc length of the path at each piece start

    @property
    def duration(self) -> float:
        """[s] total duration."""
        return float(self.t0[-1])

    def state(self, tt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(piece index, s [m], s_dot [m/s], s_ddot [m/s^2]) at times ``tt`` [s] (shape (N,), within
        [0, duration]; at least one piece), s along its piece clipped to [0, its length]."""
        k = np.clip(np.searchsorted(self.t, tt, side="right") - 1, 0, self.t.shape[0] - 1)
        seg = self.seg[k]
        d = tt - self.t[k]
        j, a0, v0, p0 = self.j[k], self.a[k], self.v[k], self.p[k]
        s = np.clip(p0 + d * (v0 + d * (0.5 * a0 + d * j / 6.0)), 0.0, self.length[seg])
        sd = v0 + d * (a0 + 0.5 * d * j)
        sdd = a0 + d * j
        return seg, s, sd, sdd

    def arc_length(self, t: float | np.ndarray, total: float) -> np.ndarray | float:
        """Path length travelled by time(s) ``t`` [s], t clipped to [0, duration].

        Parameters
        ----------
        t : float or ndarray, shape (N,)
            Times [s].
        total : float
            The path's length [m], returned from the end on (the sum of the piece lengths).

        Returns
        -------
        float or ndarray, shape (N,)
            Arc length [m]: a float for a scalar ``t``.
        """
        tt = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.duration)
        if not self.length.shape[0]:
            out = np.zeros_like(tt)
        else:
            seg, s, _, _ = self.state(tt)
            out = np.where(tt >= self.duration, total, self.cum_len[seg] + s)
        return float(out[0]) if np.ndim(t) == 0 else out


def flatten_profiles(profiles: Sequence[JerkProfile], lengths: Sequence[float]) -> Knots:
    """The profiles of consecutive pieces (``lengths`` [m], one per profile) as one :class:`Knots`
    table, each profile starting when the one before ends."""
    if len(profiles) != len(lengths):
        raise ValueError("one length per profile is required")
    durations = np.array([p.duration for p in profiles], dtype=float)
    t0 = np.concatenate([[0.0], np.cumsum(durations)])
    length = np.asarray(lengths, dtype=float).reshape(-1)
    if not profiles:
        e = np.zeros(0)
        return Knots(t0, e, np.zeros(0, dtype=np.int64), e, e, e, e, length, e)
    return Knots(
        t0=t0,
        t=np.concatenate([p.t[:-1] + t for p, t in zip(profiles, t0[:-1], strict=True)]),
        seg=np.concatenate([np.full(p.j.shape[0], i) for i, p in enumerate(profiles)]),
        j=np.concatenate([p.j for p in profiles]),
        p=np.concatenate([p.p for p in profiles]),
        v=np.concatenate([p.v for p in profiles]),
        a=np.concatenate([p.a for p in profiles]),
        length=length,
        cum_len=np.concatenate([[0.0], np.cumsum(length)[:-1]]),
    )


def segment_limits(seg: Segment, limits: Limits) -> tuple[float, float, float]:
    """(v_lim, a_lim, j_lim) along the arc length of a segment."""
    k = abs(seg.kappa)
    v_lim, a_lim, j_lim = limits.v_max, limits.a_max, limits.j_max
    if k > 0.0:
        v_lim = min(v_lim, limits.omega_max / k)
        a_lim = min(a_lim, limits.alpha_max / k)
    return v_lim, a_lim, j_lim


def time_segment(seg: Segment, limits: Limits) -> JerkProfile:
    """Time-optimal jerk-limited rest-to-rest profile over ``seg.length``, checked.

    Raises
    ------
    TimingError
        If Ruckig fails or its profile is not the requested one.
    """
    v_lim, a_lim, j_lim = segment_limits(seg, limits)
    otg = Ruckig(1)
    inp = InputParameter(1)
    inp.current_position = [0.0]
    inp.current_velocity = [0.0]
    inp.current_acceleration = [0.0]
    inp.target_position = [seg.length]
    inp.target_velocity = [0.0]
    inp.target_acceleration = [0.0]
    inp.max_velocity = [v_lim]
    inp.max_acceleration = [a_lim]
    inp.max_jerk = [j_lim]
    traj = Trajectory(1)
    try:
        result = otg.calculate(inp, traj)
    except RuckigError as exc:  # invalid input
        first = next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), "invalid input")
        raise TimingError(TimingStatus.RUCKIG_ERROR, f"Ruckig rejected the segment: {first}") from exc
    if result not in (Result.Working, Result.Finished):
        raise TimingError(
            TimingStatus.RUCKIG_ERROR, f"Ruckig failed on a {seg.length:.6g} m segment: {result}"
        )
    prof = traj.profiles[0][0]
    if prof.brake.duration != 0.0 or prof.accel.duration != 0.0:
        raise TimingError(TimingStatus.FALLBACK_PROFILE, "Ruckig inserted a brake/limit pre-phase from rest")
    dt = np.asarray(prof.t, dtype=float)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    p = np.asarray(prof.p, dtype=float)
    v = np.asarray(prof.v, dtype=float)
    a = np.asarray(prof.a, dtype=float)
    j = np.asarray(prof.j, dtype=float)
    if abs(t[-1] - traj.duration) > 1e-9 * max(1.0, traj.duration):
        raise TimingError(TimingStatus.FALLBACK_PROFILE, "Ruckig profile phases do not sum to its duration")
    out = JerkProfile(t=t, j=j, p=p[:-1], v=v[:-1], a=a[:-1])
    s_end, v_end, a_end = (float(z[0]) for z in out.evaluate(np.array([t[-1]])))
    tol = FINAL_STATE_TOL * max(1.0, seg.length, float(t[-1]))
    if abs(s_end - seg.length) > tol or abs(v_end) > tol or abs(a_end) > tol:
        raise TimingError(
            TimingStatus.FINAL_STATE_MISSED,
            f"Ruckig profile ends at s={s_end!r}, v={v_end!r}, a={a_end!r} instead of ({seg.length}, 0, 0)",
        )
    # Extremes of v (where a = 0) and a (phase ends) lie on knots or inside phases; check densely + knots.
    tau = np.concatenate([t, np.linspace(0.0, t[-1], 64)])
    _, vv, aa = out.evaluate(tau)
    if (
        np.max(np.abs(vv)) > v_lim * (1 + LIMIT_RTOL) + 1e-12
        or np.max(np.abs(aa)) > a_lim * (1 + LIMIT_RTOL) + 1e-12
    ):
        raise TimingError(TimingStatus.LIMIT_EXCEEDED, "Ruckig profile exceeds the segment limits")
    if np.max(np.abs(j)) > j_lim * (1 + LIMIT_RTOL):
        raise TimingError(TimingStatus.LIMIT_EXCEEDED, "Ruckig profile exceeds the jerk limit")
    return out


def _time_at(prof: JerkProfile, s_target: float) -> float:
    """[s] the time at which the (non-decreasing) profile reaches ``s_target``: the phase whose start lies
    below it, then bisection of that phase's cubic (to rounding)."""
    k = int(np.clip(np.searchsorted(prof.p, s_target, side="right") - 1, 0, prof.j.shape[0] - 1))
    p0, v0, a0, j = float(prof.p[k]), float(prof.v[k]), float(prof.a[k]), float(prof.j[k])
    lo, hi = 0.0, float(prof.t[k + 1] - prof.t[k])
    for _ in range(SPLIT_BISECTION_STEPS):
        mid = 0.5 * (lo + hi)
        if p0 + mid * (v0 + mid * (0.5 * a0 + mid * j / 6.0)) < s_target:
            lo = mid
        else:
            hi = mid
    return float(prof.t[k]) + hi


def split_profile(prof: JerkProfile, lengths: list[float]) -> list[JerkProfile]:
    """The profile of a run of pieces (a zone) cut into one profile per piece (positions restarting at 0)."""
    if len(lengths) == 1:
        return [prof]
    cuts = [0.0, *(_time_at(prof, s) for s in np.cumsum(lengths)[:-1]), prof.duration]
    out = []
    for ta, tb in zip(cuts[:-1], cuts[1:], strict=True):
        inner = prof.t[(prof.t > ta) & (prof.t < tb)]
        starts = np.concatenate([[ta], inner])
        s, v, a = prof.evaluate(starts)
        k = np.clip(np.searchsorted(prof.t, starts, side="right") - 1, 0, prof.j.shape[0] - 1)
        t = np.concatenate([starts, [tb]]) - ta
        out.append(JerkProfile(t=t, j=prof.j[k].copy(), p=s - s[0], v=v, a=a))
    return out
