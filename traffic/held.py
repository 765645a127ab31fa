"""A held cart's reservations: it keeps its footprint where it stands, the rest shifts later by the hold.

A tracker holds a goal (:mod:`tracker.hold`) when its cart falls behind its reference by more than the margin
(``BEHIND``) or its poses go stale or jump (``POSE_STALE``, ``POSE_JUMP``): the cart is stopped, the reference
clock paused at the base time ``tau_p``.  On resume the tracker re-times the rest of the path from the path
point nearest the cart, ``tau_s``, with a clock that ramps from the cart's speed up to the planned timing
(:mod:`tracker.retime`): the reference is then at base time sigma(t) with

    tau_s + (t - t_r) - D  <=  sigma(t)  <=  tau_s + (t - t_r),    D = (v_max / a_max + 1/3) / 2,

for a resume at t_r: the clock rate never exceeds 1, and the ramp (acceleration a_max / v_max, jerk three
times that, from rate 0 in the worst case) loses at most D of base time.  The reservations here are built
from that bound, widened by :data:`RETIME_SLACK` for the tracker's own projection of a fresher pose:

- :func:`hold_hull`: the capsule from the cart's pose to the paused reference point, widened by the braking
  distance from its speed and one slice of travel — where the cart may be while it is held;
- :func:`held_region`: that hull with no end (a pose hold: the cart's state is unknown, it keeps its
  reservation where it stands until it reports again);
- :func:`resumed_motion`: the hull until the resume, then for every slice the path between the base times
  the bound allows, as :data:`WINDOW_SUBS` capsules (chords of equal base-time pieces, each widened by the
  farthest densely sampled path point).  A resume not known yet is a window [t_early, t_late] of resume
  times: the lower bound uses the latest, the upper bound the earliest.

A tracker gone **silent** (it reported a cart, then no report of that cart driving a path for
:data:`SILENT_AFTER`, counted from the goal's publication at the earliest: its process stopped, its session
lost) may have stopped its carts anywhere from where it last reported them, or still be driving
them, or resume them at any moment: the cart is held (:data:`SILENT`) on :func:`silent_region`, the hull
and the whole rest of its path with no end, so no other cart is scheduled across any of it (never the plan's
end alone, as a motion whose time passed) until the tracker speaks again.  Its first report after the
silence ends it: that report's hold if any, else the rest of the path from where the report puts the cart
and its reference, resuming now (:func:`resumed_motion`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from traffic.geometry import point_segment_distance, stray_bound
from traffic.reservations import (
    Grid,
    Reservation,
    ReservationKind,
    Track,
    region_reservation,
    stop_distance,
    swing_tail,
)

#: [s] base-time slack on both sides of the re-timed window (the tracker projects a fresher pose).
RETIME_SLACK = 0.3
#: Capsules per slice of a resumed motion (equal base-time pieces of the allowed path window).
WINDOW_SUBS = 3
#: [s] base-time step of the dense samples that size the window capsules.
DENSE_DT = 0.02
#: [s] a hold is assumed to last at least this much longer when it is reported (refreshed while it lasts).
HOLD_LOOKAHEAD = 1.0
#: [s] the tracker's search window for the path point nearest the cart (tracker.retime.PROJECTION_WINDOW).
PROJECTION_WINDOW = (-1.0, 3.0)
#: [s] no report of a robot driving a path for this long (five telemetry periods at 10 Hz): its tracker is
#: silent, the cart held where it may stand (:meth:`HeldCarts.silent`).
SILENT_AFTER = 0.5
#: The reason of a hold the schedule makes itself for a silent tracker (no tracker reports it).
SILENT = "SILENT"
#: [m] longest chord of the capsules of :func:`silent_region`.
SILENT_CHORD = 0.25


def _lim(limits, name: str, default: float) -> float:
    return float(getattr(limits, name, default))


def retime_deficit(limits) -> float:
    """[s] D + RETIME_SLACK: the most base time a re-timed reference loses to its clock ramp (module)."""
    v, a = _lim(limits, "v_max", 0.5), _lim(limits, "a_max", 0.5)
    return 0.5 * (v / a + 1.0 / 3.0) + RETIME_SLACK


def nearest_time(ref, xy, lo: float, hi: float) -> float:
    """[s] the base time in [lo, hi] (clipped to the reference) whose position is nearest to ``xy`` [m]."""
    lo, hi = max(0.0, float(lo)), min(float(ref.duration), float(hi))
    if hi <= lo:
        return min(max(lo, 0.0), float(ref.duration))
    t = np.linspace(lo, hi, max(2, math.ceil((hi - lo) / DENSE_DT) + 1))
    s = ref.sample(t)
    d = np.hypot(np.asarray(s.x) - float(xy[0]), np.asarray(s.y) - float(xy[1]))
    return float(t[int(np.argmin(d))])


def hold_hull(ref, tau_p: float, pose, speed: float, base: float, dt: float) -> tuple[np.ndarray, float]:
    """The held cart's capsule: segment (2, 2) [m] from ``pose`` to the reference at ``tau_p`` [s], and its
    radius [m]: ``base`` + braking distance from ``speed`` [m/s] + one slice at v_max."""
    s = ref.sample(min(max(tau_p, 0.0), float(ref.duration)))
    seg = np.array([[float(pose[0]), float(pose[1])], [float(s.x), float(s.y)]])
    lim = getattr(ref, "limits", None)
    brake = stop_distance(speed, _lim(lim, "a_max", 0.5), _lim(lim, "j_max", 1.0))
    return seg, base + brake + _lim(lim, "v_max", 0.5) * dt


def held_region(robot: str, goal_id: str | None, hull: np.ndarray, radius: float, t: float, base: float):
    """The hull with no end from ``t`` [s] (a pose hold: where the cart stands, for as long as it is held)."""
    return region_reservation(robot, goal_id, hull[0], hull[1], radius, t, base)


def silent_region(robot: str, goal_id: str | None, ref, tau_lo: float, hull: np.ndarray, hull_radius: float,
                  t: float, base: float) -> Reservation:
    """The hull and the rest of ``ref`` from base time ``tau_lo`` [s] to its end, with no end from ``t`` [s]:
    where a cart whose tracker is silent may be, standing or driving on (kind REGION).

    The rest of the path is cut into chords of at most :data:`SILENT_CHORD` [m], each a static capsule
    widened by ``base`` [m], by the farthest densely sampled path point from it and by how far the path may
    stray between two dense samples.
    """
    dur = float(ref.duration)
    lim = getattr(ref, "limits", None)
    stray = stray_bound(
        DENSE_DT, _lim(lim, "v_max", 0.5), _lim(lim, "a_max", 0.5), _lim(lim, "omega_max", 1.0)
    )
    lo = min(max(float(tau_lo), 0.0), dur)
    tt = np.linspace(lo, dur, max(2, math.ceil((dur - lo) / DENSE_DT) + 1))
    s = ref.sample(tt)
    pts = np.column_stack([np.asarray(s.x, dtype=float), np.asarray(s.y, dtype=float)])
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    cuts = np.unique(np.searchsorted(arc, np.arange(0.0, arc[-1], SILENT_CHORD)))
    if cuts.size == 0 or cuts[-1] != pts.shape[0] - 1:  # none: the rest is a point (tau_lo at the end)
        cuts = np.append(cuts, pts.shape[0] - 1)
    tracks = [Track.static(hull, hull_radius)]
    for i0, i1 in zip(cuts[:-1], cuts[1:], strict=True):
        sag = float(point_segment_distance(pts[i0:i1 + 1], pts[i0], pts[i1]).max())
        tracks.append(Track.static(np.array([pts[i0], pts[i1]]), base + sag + stray))
    if len(tracks) == 1:  # the rest is a point: the goal
        tracks.append(Track.static(np.array([pts[-1], pts[-1]]), base))
    return Reservation(robot, goal_id, ReservationKind.REGION, float(t), math.inf, tuple(tracks), base)


def resumed_motion(
    robot: str,
    goal_id: str | None,
    ref,
    tau_lo: float,
    tau_hi: float,
    t_early: float,
    t_late: float,
    grid: Grid,
    base: float,
    hull: np.ndarray,
    hull_radius: float,
) -> Reservation:
    """The held cart's reservation: the hull until it resumes, then the rest of ``ref`` re-timed.

    Parameters
    ----------
    ref : reference
        The goal's reference as planned (base time).
    tau_lo, tau_hi : float
        [s] base times between which the re-timed reference starts (the path point nearest the cart, the
        paused point).
    t_early, t_late : float
        [s] absolute times between which it resumes (equal once the resume is known).
    grid, base : Grid, float
        The schedule's grid and the footprint circumradius + margin [m].
    hull, hull_radius : ndarray (2, 2), float
        :func:`hold_hull`, held before the first slice that may start after ``t_early``.

    Returns
    -------
    Reservation
        Kind MOTION, ``WINDOW_SUBS`` tracks, ``t_end`` when the lower bound reaches the goal; its tails
        (the goal) have the hull's radius.
    """
    dur = float(ref.duration)
    lim = getattr(ref, "limits", None)
    deficit = retime_deficit(lim)
    k_r = grid.index(t_early) + 1
    t_end = t_late + (dur - tau_lo) + deficit
    n = max(1, int(math.ceil((t_end - float(grid.time(k_r))) / grid.dt)) + 1)
    t_k = np.asarray(grid.time(np.arange(k_r, k_r + n + 1)), dtype=float)
    lo = np.clip(tau_lo + (t_k[:-1] - t_late) - deficit, 0.0, dur)
    hi = np.clip(tau_hi + np.maximum(t_k[1:] - t_early, 0.0) + RETIME_SLACK, 0.0, dur)
    hi = np.maximum(hi, lo)
    dense_t = np.linspace(0.0, dur, max(2, math.ceil(dur / DENSE_DT) + 1))
    ds = ref.sample(dense_t)
    dense = np.column_stack([np.asarray(ds.x, dtype=float), np.asarray(ds.y, dtype=float)])
    stray = stray_bound(
        dense_t[1] - dense_t[0], _lim(lim, "v_max", 0.5), _lim(lim, "a_max", 0.5), _lim(lim, "omega_max", 1.0)
    )
    cuts = lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, WINDOW_SUBS + 1)[None, :]  # (n, S + 1)
    cs = ref.sample(cuts.reshape(-1))
    cut_xy = np.column_stack([np.asarray(cs.x), np.asarray(cs.y)]).reshape(n, WINDOW_SUBS + 1, 2)
    segs = np.stack([cut_xy[:, :-1], cut_xy[:, 1:]], axis=2)  # (n, S, 2, 2)
    sag = np.zeros(WINDOW_SUBS)
    idx_lo = np.searchsorted(dense_t, cuts, side="left")
    idx_hi = np.searchsorted(dense_t, cuts, side="right")
    for k in range(n):
        for j in range(WINDOW_SUBS):
            i0, i1 = idx_lo[k, j], idx_hi[k, j + 1]
            if i1 > i0:
                d = point_segment_distance(dense[i0:i1], segs[k, j, 0], segs[k, j, 1])
                sag[j] = max(sag[j], float(d.max()))
    tail = swing_tail(cut_xy[-1, -1], float(np.asarray(ref.sample(np.array([dur])).theta, dtype=float)[-1]))
    tracks = tuple(
        Track(k_r, segs[:, j], base + sag[j] + stray, hull, tail, max(hull_radius, base))
        for j in range(WINDOW_SUBS)
    )
    return Reservation(
        robot,
        goal_id,
        ReservationKind.MOTION,
        float(t_early),
        float(t_end),
        tracks,
        base,
        reference=ref,
        t0=float(t_late - tau_lo),
    )


@dataclass
class Hold:
    """A reported hold of one robot's goal, as the schedule follows it."""

    goal_id: str
    ref: object  # the goal's reference (base time)
    since: float  # [s] UNIX start of the hold (the tracker's)
    reason: str
    tau_lo: float  # [s] base times between which the re-timed reference restarts
    tau_hi: float
    hull: np.ndarray  # (2, 2) [m]
    hull_radius: float  # [m]
    t_late: float  # [s] latest resume the current reservation allows (inf: held_region)
    seen: float  # [s] last report


class HeldCarts:
    """Follows the holds the trackers report and gives the reservation each robot must have (pure).

    :meth:`note` takes a robot's telemetry (``goal_id``, ``state``, ``held`` {reason, since, duration,
    total} or None, ``pose``, ``cmd``) with its current reservation and returns the reservation that
    replaces it (or None: nothing to change):

    - a new hold of a path goal: ``BEHIND`` (the cart is tracked, it lags) gives :func:`resumed_motion`
      with a resume between now and now + :data:`HOLD_LOOKAHEAD`, refreshed while the hold lasts; a pose
      hold (``POSE_STALE``, ``POSE_JUMP``: where the cart is, is not known) :func:`held_region`, no end;
    - the end of a hold (the goal still active, ``held`` None): :func:`resumed_motion` resuming now.

    :meth:`expire` turns a ``BEHIND`` hold whose reports stopped before its latest resume into the
    held region (the cart is not known to move on).  :meth:`silent` holds a path whose tracker stopped
    reporting (:data:`SILENT`); :meth:`heard` (a goal published) and :meth:`note` tell when it last spoke.
    """

    def __init__(self, grid: Grid, base: float) -> None:
        self.grid = grid
        self.base = base
        self.holds: dict[str, Hold] = {}
        #: robot -> ([s] time its tracker last spoke of it, or its goal was published; that report or None)
        self.last_heard: dict[str, tuple[float, dict | None]] = {}
        self.silences = 0  # [-] carts held because their tracker went silent

    def heard(self, robot: str, now: float, tel: dict | None = None) -> None:
        """``robot``'s tracker spoke of it at ``now`` [s] (``tel``), or (``tel`` None) a goal of it was just
        published: the reports of a robot its tracker reported before are due from now (a robot no tracker
        ever reported is not followed: whether a goal is confirmed at all is the goal log's concern)."""
        if tel is not None or robot in self.last_heard:
            self.last_heard[robot] = (now, tel)

    def note(self, robot: str, tel: dict, cur: Reservation | None, now: float) -> Reservation | None:
        """The reservation that replaces ``cur`` after the telemetry ``tel`` at ``now`` [s], or None.

        Parameters
        ----------
        robot : str
        tel : dict
            A decoded ``wire.payloads.Telemetry`` (``goal_id``, ``state``, ``held``, ``pose``,
            ``reference``, ``cmd``).
        cur : Reservation or None
            The robot's current reservation (its goal's motion when a hold starts).
        now : float
            [s] absolute time.
        """
        gid, held = tel.get("goal_id"), tel.get("held")
        self.heard(robot, now, tel)
        h = self.holds.get(robot)
        if h is not None and h.goal_id != gid:
            self.holds.pop(robot, None)
            h = None
        silence = None
        if h is not None and h.reason == SILENT:  # the tracker speaks again: its own word from now on
            self.holds.pop(robot, None)
            if held is None:
                return self._after_silence(robot, h, tel, now)
            silence, h = h, None
        if held is None:
            if h is None or tel.get("state") not in ("executing", "accepted"):
                return None
            self.holds.pop(robot, None)
            return self._resumed(robot, h, now - 0.2, now)  # the resume came at most a report ago
        if cur is None or cur.goal_id != gid or gid is None:
            return None
        if silence is not None:  # a hold reported as the silence ends: from where the silence left the cart
            h = self._new(robot, gid, silence.ref, tel, held, cur, now, self._since_silence(silence, now))
            self.holds[robot] = h
        elif h is None or h.since != held.get("since"):
            ref = cur.reference if cur.reference is not None else (h.ref if h is not None else None)
            if ref is None or cur.t0 is None:
                return None  # a park or point goal: its region stands anyway
            h = self._new(robot, gid, ref, tel, held, cur, now)
            self.holds[robot] = h
        else:
            h.seen = now
            if h.t_late - now > 0.5 * HOLD_LOOKAHEAD:
                return None
        if h.reason != "BEHIND":
            h.t_late = math.inf
            return held_region(robot, gid, h.hull, h.hull_radius, now, self.base)
        h.t_late = now + HOLD_LOOKAHEAD
        return self._resumed(robot, h, now, h.t_late)

    def expire(self, robot: str, now: float) -> Reservation | None:
        """The held region of a ``BEHIND`` hold whose reports stopped (None when it is not due)."""
        h = self.holds.get(robot)
        if h is None or math.isinf(h.t_late) or now < h.t_late - 0.25 * HOLD_LOOKAHEAD:
            return None
        h.t_late = math.inf
        return held_region(robot, h.goal_id, h.hull, h.hull_radius, now, self.base)

    def silent(self, robot: str, cur: Reservation | None, now: float) -> Reservation | None:
        """The reservation of ``robot`` at ``now`` [s] if its tracker has just been found silent while it
        drives a path (no report for :data:`SILENT_AFTER`; ``cur`` its motion, or a ``BEHIND`` hold's
        reservation): :func:`silent_region`, held until the tracker speaks again (:meth:`note`) or the goal
        ends (:meth:`forget`).  None when it spoke lately, is held otherwise already, or drives no path."""
        last = self.last_heard.get(robot)
        if last is None or cur is None or cur.goal_id is None or now - last[0] <= SILENT_AFTER:
            return None
        h = self.holds.get(robot)
        if h is not None:
            if h.reason != "BEHIND" or h.goal_id != cur.goal_id:
                return None  # a pose hold stands where the cart is with no end; a silence is held already
            h = Hold(h.goal_id, h.ref, last[0], SILENT, h.tau_lo, h.tau_hi, h.hull, h.hull_radius, now, now)
        elif cur.kind == ReservationKind.MOTION and cur.reference is not None and cur.t0 is not None:
            h = self._silence(robot, cur, last[0], last[1], now)
        else:
            return None
        h.t_late = math.inf  # held until it speaks: never expired
        self.holds[robot] = h
        self.silences += 1
        return silent_region(robot, h.goal_id, h.ref, h.tau_lo, h.hull, h.hull_radius, now, self.base)

    def forget(self, robot: str) -> None:
        """The robot's goal ended: its hold is no longer followed."""
        self.holds.pop(robot, None)

    def prune(self, keep: set[str]) -> None:
        """Forget when the robots not in ``keep`` (those the schedule no longer knows) were last heard."""
        for r in [r for r in self.last_heard if r not in keep]:
            del self.last_heard[r]

    def _silence(self, robot: str, cur: Reservation, since: float, tel: dict | None, now: float) -> Hold:
        """The :data:`SILENT` hold of ``cur`` whose tracker last spoke at ``since`` [s] (``tel``, the report
        then, None if it never reported this goal): the path from the point its last report gives (else the
        plan's point at ``since``), the plan run on at rate 1 from it as the upper bound."""
        ref = cur.reference
        est = min(max(since - float(cur.t0), 0.0), float(ref.duration))
        if tel is not None and tel.get("goal_id") == cur.goal_id:
            held = {"since": since, "reason": SILENT}
            h = self._new(robot, cur.goal_id, ref, tel, held, cur, now)
        else:
            s = ref.sample(est)
            pose = (float(s.x), float(s.y))
            hull, r = hold_hull(ref, est, pose, float(abs(s.v)), self.base, self.grid.dt)
            h = Hold(cur.goal_id, ref, since, SILENT, est, est, hull, r, now, now)
        return h

    @staticmethod
    def _since_silence(h: Hold, now: float) -> tuple[float, float]:
        """[s] the base times the reference of a cart silent since ``h.since`` may be at ``now``: from a
        second before where the silence began to the plan run on at rate 1 since."""
        return h.tau_lo - 1.0, h.tau_hi + (now - h.since) + RETIME_SLACK

    def _after_silence(self, robot: str, h: Hold, tel: dict, now: float) -> Reservation | None:
        """The first report after a silence, with no hold: the rest of the path from the point of the
        reference it reports (:meth:`_since_silence`), from now."""
        if tel.get("state") not in ("executing", "accepted", "parking"):
            return None
        refpose, pose = tel.get("reference"), tel.get("pose")
        tau_p = nearest_time(h.ref, refpose, *self._since_silence(h, now)) if refpose else h.tau_lo
        lo, up = PROJECTION_WINDOW
        tau_s = nearest_time(h.ref, pose, tau_p + lo, tau_p + up) if pose else tau_p
        if not pose:
            s = h.ref.sample(tau_p)
            pose = (float(s.x), float(s.y))
        speed = abs(float((tel.get("cmd") or (0.0, 0.0))[0]))
        hull, r = hold_hull(h.ref, tau_p, pose, speed, self.base, self.grid.dt)
        end = Hold(h.goal_id, h.ref, now, SILENT, min(tau_s, tau_p), max(tau_s, tau_p), hull, r, now, now)
        return self._resumed(robot, end, now - 0.2, now)  # the resume came at most a report ago

    def _new(self, robot, gid, ref, tel, held, cur, now, window: tuple[float, float] | None = None) -> Hold:
        """The hold ``held`` reported by ``tel``: its paused reference point searched within ``window``
        [s] of base time (default: 2 s around the time ``cur``'s clock gives its start)."""
        pose = tel.get("pose") or (math.nan, math.nan)
        if window is None:
            est = float(held.get("since", now)) - float(cur.t0 if cur.t0 is not None else now)
            window = (est - 2.0, est + 2.0)
        est = 0.5 * (window[0] + window[1])
        refpose = tel.get("reference")
        tau_p = (
            nearest_time(ref, refpose, *window) if refpose else min(max(est, 0.0), ref.duration)
        )
        lo, hi = PROJECTION_WINDOW
        tau_s = nearest_time(ref, pose, tau_p + lo, tau_p + hi) if math.isfinite(pose[0]) else tau_p
        if not math.isfinite(pose[0]):
            s = ref.sample(tau_p)
            pose = (float(s.x), float(s.y))
        speed = abs(float((tel.get("cmd") or (0.0, 0.0))[0]))
        hull, r = hold_hull(ref, tau_p, pose, speed, self.base, self.grid.dt)
        return Hold(
            gid,
            ref,
            float(held.get("since", now)),
            str(held.get("reason")),
            min(tau_s, tau_p),
            max(tau_s, tau_p),
            hull,
            r,
            now,
            now,
        )

    def _resumed(self, robot: str, h: Hold, t_early: float, t_late: float) -> Reservation:
        return resumed_motion(
            robot,
            h.goal_id,
            h.ref,
            h.tau_lo,
            h.tau_hi,
            t_early,
            t_late,
            self.grid,
            self.base,
            h.hull,
            h.hull_radius,
        )
