"""The traffic schedule: space-time reservations of the reference carts, and goals that respect them.

Pure planning logic (no I/O, no clock: every time is passed in, absolute, in seconds).

- :mod:`traffic.reservations`: :class:`Reservation` (robot, goal, window, swept capsules per time slice),
  the exact conflict test, builders for motions, idle carts and static regions;
- :mod:`traffic.geometry`: exact segment/capsule distances, the stray bound that certifies a
  slice's capsule;
- :mod:`traffic.resolve`: safe-interval scheduling of one path;
- :mod:`planner.reference.held`: :class:`HeldReference`, holds and slower runs written into the reference;
- :mod:`traffic.outcome`: :class:`ScheduleOutcome` and its status, resolution and wait reason.

:meth:`TrafficSchedule.schedule` resolves a new goal, first come first served, preferring in turn
holds at the reference's rest points (its start, its cusps and the junctions where it already stops),
slower timing of runs, and a replan around the blocking reservations (a ``replan(keepouts)`` callable
of the caller); a goal that cannot be scheduled within the horizon is a :attr:`ScheduleStatus.WAIT`
with reason ``TRAFFIC`` and the blocking robots, a final pose in another cart's footprint a
:attr:`ScheduleStatus.GOAL_OCCUPIED` naming the cart.  Nothing is reserved until :meth:`commit`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import threading
from collections.abc import Callable, Collection, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from control.loop import DEFAULT_LOOP, LoopParams, rest_margin
from planner.errors import InvalidInput, PlannerError
from planner.limits import DEFAULT_V_MAX
from planner.reference.held import HeldReference, rest_boundaries
from traffic.envelope import Envelope, park_envelope, point_envelope
from traffic.geometry import capsule_gap, stray_bound
from traffic.index import ReservationIndex, track_boxes, widen
from traffic.keepouts import Keepout, may_reduce, mover_clearance, static_keepouts, static_radius
from traffic.outcome import Resolution, ScheduleOutcome, ScheduleStatus, WaitReason
from traffic.reservations import (
    DEFAULT_FOOTPRINT_RADIUS,
    DEFAULT_SLICE,
    TRACKING_MARGIN,
    Grid,
    Reservation,
    ReservationKind,
    Track,
    idle_reservation,
    motion_reservation,
    reference_track,
    region_reservation,
    rest_reservation,
    stop_distance,
)
from traffic.resolve import (
    SEARCH_SLACK,
    RunSearch,
    certify,
    clear_of_start,
    direct_conflicts,
    hold_at_start,
    timed,
)

#: ``Keepout``, ``ScheduleOutcome`` and ``ScheduleStatus`` stay importable from here for the service.
__all__ = [
    "DEFAULT_HORIZON",
    "TrafficSettings",
    "TrafficSchedule",
    "Keepout",
    "ScheduleOutcome",
    "ScheduleStatus",
]

#: Default horizon [s]: the most delay a goal is given before it waits.
DEFAULT_HORIZON = 60.0
#: Default slower timings tried for a run (time-scale factors).
DEFAULT_SLOW_FACTORS = (0.7, 0.5, 0.35)
#: Default number of replans around blocking reservations.
DEFAULT_MAX_REPLANS = 2
#: Park and point envelopes kept (:meth:`TrafficSchedule.park_region`: a waiting goal is retried).
ENVELOPE_CACHE = 64
#: A keepout point is kept when it lies this far [m] from the last kept one along a blocking motion.
KEEPOUT_STEP = 0.1
#: [m] the index is asked for a box this much wider than the capsules a query can reach (rounding).
INDEX_SLACK = 1e-3


@dataclass(frozen=True)
class TrafficSettings:
    """Settings of the schedule."""

    dt: float = DEFAULT_SLICE  # [s] time slice
    margin: float = TRACKING_MARGIN  # [m] tracking margin the tracker enforces
    horizon: float = DEFAULT_HORIZON  # [s] most delay before a goal waits
    footprint_radius: float = DEFAULT_FOOTPRINT_RADIUS  # [m] circumradius about M
    slow_factors: tuple[float, ...] = DEFAULT_SLOW_FACTORS  # [-] time scales tried for a run
    max_replans: int = DEFAULT_MAX_REPLANS  # [-]
    loop: LoopParams = DEFAULT_LOOP  # the trackers' closed loop, simulated for park and point regions

    def __post_init__(self) -> None:
        for name in ("dt", "horizon", "footprint_radius"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise InvalidInput(f"traffic.{name} must be finite and > 0, got {v!r}", field=name)
        if not (math.isfinite(self.margin) and self.margin >= 0):
            raise InvalidInput(f"traffic.margin must be finite and >= 0, got {self.margin!r}", field="margin")
        if not all(0.0 < f < 1.0 for f in self.slow_factors):
            raise InvalidInput("traffic.slow_factors must lie in (0, 1)", field="slow_factors")

    @property
    def base_radius(self) -> float:
        """[m] reserved radius of an idle cart, or one moving: footprint circumradius + tracking margin."""
        return self.footprint_radius + self.margin

    def rest_radius(self, tol_xy: float) -> float:
        """[m] reserved radius of a cart parked by a goal of position tolerance ``tol_xy`` [m]: footprint
        circumradius + at-rest margin (:func:`control.loop.rest_margin`: the tolerance and the tracker's
        stand-still bound), never more than :attr:`base_radius`."""
        return min(self.footprint_radius + rest_margin(tol_xy), self.base_radius)


ReplanFn = Callable[[list[Keepout]], object]


def _key(value) -> str:
    """A cache key of a pose or law (JSON text; floats exact)."""
    return json.dumps(value, sort_keys=True, default=list)


class TrafficSchedule:
    """The live schedule: one current reservation per robot.

    Parameters
    ----------
    settings : TrafficSettings
    origin : float
        [s] absolute time of slice 0 (choose one near the times used, e.g. the service's start).
    """

    def __init__(self, settings: TrafficSettings | None = None, origin: float = 0.0) -> None:
        self.settings = settings or TrafficSettings()
        self.grid = Grid(float(origin), self.settings.dt)
        self._res: dict[str, Reservation] = {}
        self.index = ReservationIndex()  # where and when each reservation is (traffic.index)
        self.version = 0  # bumped on every change (waiting goals are rescheduled on a change)
        self._envelopes: dict[tuple, Envelope] = {}  # the last ENVELOPE_CACHE park / point envelopes
        self._envelope_lock = threading.Lock()

    # ------------------------------------------------------------------ the reservations
    def __iter__(self) -> Iterator[Reservation]:
        return iter(list(self._res.values()))

    def __len__(self) -> int:
        return len(self._res)

    def copy(self) -> TrafficSchedule:
        """A copy with the same settings, grid, version and reservations (shared: they are immutable) and
        the same envelope cache (under its lock), which :meth:`schedule` can read on another thread while
        this one changes."""
        other = TrafficSchedule(self.settings)
        other.grid = self.grid
        other._res = dict(self._res)
        other.index = self.index.copy()
        other.version = self.version
        other._envelopes, other._envelope_lock = self._envelopes, self._envelope_lock
        return other

    def get(self, robot: str) -> Reservation | None:
        """The robot's current reservation."""
        return self._res.get(robot)

    def put(self, res: Reservation) -> Reservation:
        """Replace the robot's reservation atomically (no instant in which it is unreserved)."""
        self._res[res.robot] = res
        self.index.put(res)
        self.version += 1
        return res

    def remove(self, robot: str) -> None:
        """Forget a robot (it left the floor)."""
        if self._res.pop(robot, None) is not None:
            self.index.remove(robot)
            self.version += 1

    def set_idle(self, robot: str, pose, t: float, goal_id: str | None = None) -> Reservation:
        """The robot stands at ``pose`` from ``t`` [s] on, with no end."""
        return self.put(idle_reservation(robot, pose, t, self.settings.base_radius, goal_id))

    def set_rest(self, robot: str, xy, t: float, tol_xy: float, goal_id: str | None = None) -> Reservation:
        """The robot is parked at ``xy`` [m] (its goal ended there within ``tol_xy`` [m]) from ``t`` [s] on,
        with no end: its footprint plus the at-rest margin (:meth:`TrafficSettings.rest_radius`)."""
        st = self.settings
        return self.put(rest_reservation(robot, xy, t, st.rest_radius(tol_xy), st.base_radius, goal_id))

    def park_region(
        self, robot: str, goal_id: str | None, pose, goal, amplitude: float, t: float, law=None
    ) -> Reservation:
        """A park goal's region from ``t`` [s], no end: what the tracker's closed loop sweeps from ``pose``
        (at rest) while law ``law`` (``{"name", "gains"}``; None: the loop's default) brings the cart onto
        the parking reference of ``amplitude`` [m] about ``goal`` and follows it
        (:func:`traffic.envelope.park_envelope`), widened by the footprint and margin.

        Raises control.laws.LawError when the law cannot be built."""
        key = ("park", _key(pose), _key(goal), float(amplitude), _key(law))
        env = self._envelope(key, lambda: park_envelope(pose, goal, amplitude, law, self.settings.loop))
        return self._region(robot, goal_id, env, t)

    def point_region(
        self, robot: str, goal_id: str | None, pose, goal, d: float | None, t: float, law=None
    ) -> Reservation:
        """A point goal's region from ``t`` [s], no end: what the closed loop sweeps from ``pose`` (at rest)
        while law ``law`` (None: the loop's default point law) brings the controlled point N, ``d`` [m]
        ahead of M (None: the law's default), to the goal (:func:`traffic.envelope.point_envelope`),
        widened by the footprint and margin.

        Raises control.laws.LawError when the law cannot be built."""
        key = ("point", _key(pose), _key(goal[:2]), None if d is None else float(d), _key(law))
        env = self._envelope(key, lambda: point_envelope(pose, goal, law, d, self.settings.loop))
        return self._region(robot, goal_id, env, t)

    def _envelope(self, key: tuple, make: Callable[[], Envelope]) -> Envelope:
        """The envelope of ``key`` (a retried goal from the same pose is not simulated again)."""
        with self._envelope_lock:  # the service builds regions in worker threads
            env = self._envelopes.get(key)
        if env is None:
            env = make()
            with self._envelope_lock:
                self._envelopes[key] = env
                while len(self._envelopes) > ENVELOPE_CACHE:
                    self._envelopes.pop(next(iter(self._envelopes)))
        return env

    def _region(self, robot: str, goal_id: str | None, env: Envelope, t: float) -> Reservation:
        base = self.settings.base_radius
        tracks = tuple(Track.static(seg, base + r) for seg, r in zip(env.segs, env.radii, strict=True))
        return Reservation(robot, goal_id, ReservationKind.REGION, float(t), math.inf, tracks, base)

    def reserve_park(
        self, robot: str, goal_id: str | None, pose, goal, amplitude: float, t: float, law=None
    ) -> Reservation:
        """Reserve :meth:`park_region`."""
        return self.put(self.park_region(robot, goal_id, pose, goal, amplitude, t, law))

    def reserve_point(
        self, robot: str, goal_id: str | None, pose, goal, d: float | None, t: float, law=None
    ) -> Reservation:
        """Reserve :meth:`point_region`."""
        return self.put(self.point_region(robot, goal_id, pose, goal, d, t, law))

    def region_conflicts(self, res: Reservation, start, t: float) -> list[tuple[str, float, int]]:
        """Other robots a region reservation would meet from ``t`` [s] on, but standing carts on the footprint
        at ``start`` and motions ending on it (:meth:`overlapping`); a passing motion is met (it waits)."""
        me, base, skip = np.array([start[:2], start[:2]], dtype=float), self.settings.base_radius, set()
        for o in (self._res[r] for r in self.overlapping(res.robot, start, t)):
            tails = (capsule_gap(me, base, tr.tail, tr.tail_radius) for tr in o.tracks)
            if o.kind != ReservationKind.MOTION or min(tails) <= 0.0:
                skip.add(o.robot)
        return [c for c in self.conflicts(res, t) if c[0] not in skip]

    def release(self, robot: str, t: float, pose, speed: float = 0.0, limits=None) -> Reservation:
        """A goal ends early (cancel, preempt, stop, fault) at ``t`` [s], the cart at ``pose``.

        Reserved from then on, with no end: the hull from the cart's pose to its reference's position at
        ``t`` widened by the braking distance from ``speed`` [m/s] (:func:`stop_distance`); replace it by
        :meth:`set_idle` when the cart reports it stands still.
        """
        cur = self._res.get(robot)
        a = (float(pose[0]), float(pose[1]))
        b = a
        if cur is not None and cur.kind == ReservationKind.MOTION and cur.reference is not None:
            s = cur.reference.sample(min(max(t - cur.t0, 0.0), cur.reference.duration))
            b = (float(s.x), float(s.y))
        a_max = limits.a_max if limits is not None else 0.5
        j_max = limits.j_max if limits is not None else 1.0
        r = self.settings.base_radius + stop_distance(speed, a_max, j_max)
        goal_id = cur.goal_id if cur is not None else None
        return self.put(region_reservation(robot, goal_id, a, b, r, t, self.settings.base_radius))

    def others(self, robot: str, among: Collection[str] | None = None) -> list[tuple[str, Track]]:
        """(robot, track) of every other robot's reservation (of those ``among``, in order, when given)."""
        if among is None:
            return [(r.robot, tr) for r in self._res.values() if r.robot != robot for tr in r.tracks]
        return [(name, tr) for name in among if name != robot for tr in self._res[name].tracks]

    def near(self, robot: str, tracks: Sequence[Track], k: int, extra: float = 0.0, timed: bool = True):
        """Other robots whose reservation may meet ``tracks`` (widened by ``extra`` [m]) from slice ``k`` on,
        in the order of the reservations (:class:`traffic.index.ReservationIndex`: a superset of the ones the
        exact test finds); ``timed=False`` asks each track's boxes for every slice from ``k`` on."""
        boxes, lo, hi = zip(*(track_boxes(tr) for tr in tracks), strict=True)
        k_lo = np.maximum(np.concatenate(lo), k) if timed else float(k)
        k_hi = np.concatenate(hi) if timed else math.inf
        return self.index.near(widen(np.concatenate(boxes), extra + INDEX_SLACK), k_lo, k_hi, (robot,))

    def _near_disc(self, robot: str, xy, radius: float, k_lo: float, k_hi: float = math.inf) -> list[str]:
        """Other robots whose reservation may meet the disc of ``radius`` [m] about ``xy`` in slices
        ``k_lo <= k < k_hi`` (a superset, in the order of the reservations)."""
        x, y, d = float(xy[0]), float(xy[1]), radius + INDEX_SLACK
        return self.index.near(np.array([[x - d, y - d, x + d, y + d]]), k_lo, k_hi, (robot,))

    def conflicts(self, res: Reservation, t: float) -> list[tuple[str, float, int]]:
        """(robot, gap [m], slice) of every other reservation ``res`` meets from ``t`` [s] on."""
        k = self.grid.index(t)
        others = self.others(res.robot, self.near(res.robot, res.tracks, k))
        out = []
        for tr in res.tracks:
            out.extend(direct_conflicts(tr, others, k))
        return out

    def check(self, t: float) -> list[tuple[str, str, float]]:
        """Every pair of current reservations that meet from ``t`` [s] on (empty: the schedule is safe)."""
        k = self.grid.index(t)
        items = list(self._res.values())
        out = []
        for i, a in enumerate(items):
            for b in items[i + 1 :]:
                g, _ = a.gap(b, k)
                if g <= 0.0:
                    out.append((a.robot, b.robot, g))
        return out

    # ------------------------------------------------------------------ goals
    def occupants(self, robot: str, pose, t: float, start=None, rest_tol: float | None = None) -> list[str]:
        """Other robots whose held footprint (idle, region, or the final pose of a motion) the footprint at
        ``pose`` would meet — a goal there can never be reached while they stay (robots already overlapping
        the footprint at ``start`` are left out, see :meth:`overlapping`).

        Footprints at rest are compared: the new goal's widened by the at-rest margin of its position
        tolerance ``rest_tol`` [m] (a goal that parks its cart within it, :meth:`TrafficSettings.rest_radius`;
        None: the moving margin), a motion's final pose by the radius it keeps once parked there
        (:attr:`Reservation.rest_radius`), every other held capsule as reserved."""
        skip = set(self.overlapping(robot, start, t)) if start is not None else set()
        return self._occupants(robot, pose, skip, rest_tol)

    def _occupants(self, robot: str, pose, skip: Collection[str], rest_tol: float | None = None) -> list[str]:
        """:meth:`occupants`, the robots ``skip`` left out."""
        me = np.array([[pose[0], pose[1]], [pose[0], pose[1]]], dtype=float)
        mine = self.settings.base_radius if rest_tol is None else self.settings.rest_radius(rest_tol)
        candidates = self._near_disc(robot, pose, self.settings.base_radius, -math.inf)
        held = []
        for name in candidates:
            if name in skip:
                continue
            res = self._res[name]
            parked = res.rest_radius if res.kind == ReservationKind.MOTION else None
            held.extend((name, tr.tail, tr.tail_radius if parked is None else min(tr.tail_radius, parked))
                        for tr in res.tracks)
        if not held:
            return []
        caps, rads = np.stack([h[1] for h in held]), np.array([h[2] for h in held])
        gap = capsule_gap(me[None], mine, caps, rads)  # every held capsule at once
        return list(dict.fromkeys(held[i][0] for i in np.flatnonzero(gap <= 0.0)))

    def idle_keepouts(self, robot: str, poses: Sequence = (), limits=None) -> list[Keepout]:
        """Keepouts of the other carts that stand still (idle and region reservations), to plan around.

        ``poses``: the planning cart's start and goal, ``limits``: its reference's bounds; the radii are
        the ones :meth:`schedule` certifies with (:func:`traffic.keepouts.static_keepouts`).
        """
        r_move = mover_clearance(self.settings.base_radius, self.settings.dt, limits)
        out = []
        for r in self._res.values():
            if r.robot == robot or r.kind == ReservationKind.MOTION:
                continue
            for tr in r.tracks:
                out.extend(static_keepouts(r.robot, tr.head, tr.head_radius, r_move, poses)[0])
        return out

    def certified_tracks(
        self,
        robot: str,
        poses: Sequence = (),
        limits=None,
        skip=(),
        among: Collection[str] | None = None,
        *,
        t0: float,
    ) -> list[tuple[str, Track]]:
        """(robot, track) of every other reservation (of those ``among``, when given) as the conflict test
        sees it from ``t0`` [s] on: the held capsules with the radii their keepouts were made with (reduced
        near the planning cart's ``poses``).

        Each end has its own radius: a reduction one end needs never shrinks the other (a motion's tail,
        where its cart parks, keeps its radius however near a pose its start lies).  A head whose hold has
        ended by ``t0``'s slice (``k0 <= k``) is never met again and is left as it is, so a pose on the
        spot a cart has since left reduces nothing."""
        r_move = mover_clearance(self.settings.base_radius, self.settings.dt, limits)
        k = self.grid.index(t0)
        items = [(name, tr) for name, tr in self.others(robot, among) if name not in skip]
        if not items:
            return []
        # which held capsules a pose is near enough to reduce (static_radius on those only): head, tail
        ends = np.array([[tr.head, tr.tail] for _, tr in items]).reshape(-1, 2, 2)
        radii = np.array([[tr.head_radius, tr.tail_radius] for _, tr in items]).ravel()
        near = may_reduce(ends, radii, r_move, poses).reshape(-1, 2)
        out = []
        for (name, tr), (near_head, near_tail) in zip(items, near.tolist(), strict=True):
            if not (near_head or near_tail):
                out.append((name, tr))
                continue
            if tr.is_static:  # one capsule held at every time: one radius
                rad = static_radius(tr.head, tr.head_radius, r_move, poses)
                if rad < tr.head_radius:
                    tr = Track(tr.k0, tr.segs, tr.radius, tr.head, tr.tail, rad, rad)
            else:
                head_r = tr.head_radius
                if k < tr.k0 and near_head:  # the head is still held from t0 on
                    head_r = static_radius(tr.head, tr.head_radius, r_move, poses)
                tail_r = tr.tail_radius
                if near_tail:
                    tail_r = static_radius(tr.tail, tr.tail_radius, r_move, poses)
                if head_r < tr.head_radius or tail_r < tr.tail_radius:
                    tr = Track(tr.k0, tr.segs, tr.radius, tr.head, tr.tail, head_r, tail_r)
            out.append((name, tr))
        return out

    def blocker_keepouts(
        self, blockers: Sequence[str], start, goal, limits=None, *, t0: float
    ) -> list[Keepout]:
        """Keepouts covering everything the blocking robots reserve (their swept motion, held capsules),
        but the swept ones that hold the new goal's start or goal pose: only time can resolve them.

        Each held capsule gets its own radius (:func:`traffic.keepouts.static_keepouts`).  What has ended
        by the slice of ``t0`` [s] (the new goal's start) is left out: a head whose hold has ended and the
        motion slices before it (only what is still reserved can block the new goal)."""
        r_move = mover_clearance(self.settings.base_radius, self.settings.dt, limits)
        k_now = self.grid.index(t0)
        held = []
        swept = []
        v_step = DEFAULT_V_MAX * self.settings.dt  # [m] bound of one slice's chord
        for robot in blockers:
            res = self._res.get(robot)
            if res is None:
                continue
            for tr in res.tracks:
                if not tr.segs.size:  # a static capsule, held at every time
                    caps = [(tr.head, tr.head_radius)]
                else:
                    caps = [(tr.head, tr.head_radius)] if k_now < tr.k0 else []
                    caps.append((tr.tail, tr.tail_radius))
                for cap, rad in caps:
                    held.extend(static_keepouts(robot, cap, rad, r_move, (start, goal))[0])
                segs = tr.segs[max(0, k_now - tr.k0) :]  # the motion slices not yet over
                if not segs.size:
                    continue
                pts = np.concatenate([segs[:, 0], segs[-1:, 1]])
                last = pts[0]
                for p in pts[1:]:
                    if np.hypot(*(p - last)) >= KEEPOUT_STEP:
                        seg = np.array([last, p])
                        swept.extend(
                            static_keepouts(robot, seg, tr.radius + KEEPOUT_STEP + v_step, r_move)[0]
                        )
                        last = p
        return held + [
            k
            for k in swept
            if math.hypot(k.x - start[0], k.y - start[1]) > k.clearance
            and math.hypot(k.x - goal[0], k.y - goal[1]) > k.clearance
        ]

    def schedule(
        self,
        robot: str,
        goal_id: str | None,
        ref,
        t0: float,
        replan: ReplanFn | None = None,
        rest_tol: float | None = None,
    ) -> ScheduleOutcome:
        """Make a timed reference conflict-free against every other reservation (first come, first served).

        Parameters
        ----------
        robot, goal_id : str
        ref : ReferenceTrajectory
            The goal's reference as planned (around the idle carts), starting at rest.
        t0 : float
            [s] absolute time of its t = 0.
        replan : callable, optional
            ``replan(keepouts) -> ReferenceTrajectory``: the same goal planned with the given
            :class:`Keepout` discs as extra obstacles (raising a PlannerError when it cannot).
        rest_tol : float, optional
            [m] the position tolerance within which the goal parks its cart at its final pose (the tracker
            then keeps it within the at-rest margin, :meth:`TrafficSettings.rest_radius`); None: its final
            pose keeps the moving margin.  The goal's final footprint is checked against the others' at rest
            (:meth:`occupants`) and its reservation keeps that radius (:attr:`Reservation.rest_radius`).

        Returns
        -------
        ScheduleOutcome
            Never raises for traffic: WAIT (reason TRAFFIC, blocking robots) when no timing is found within
            the horizon, GOAL_OCCUPIED when the final pose lies in another cart's held footprint.
        """
        st = self.settings
        base_duration = float(ref.duration)
        near = self.overlapping(robot, ref.start, t0)  # already on the start footprint
        occupied = self._occupants(robot, ref.goal, set(near), rest_tol)
        if occupied:
            detail = f"the goal lies in the footprint of {', '.join(occupied)}"
            return ScheduleOutcome(
                ScheduleStatus.GOAL_OCCUPIED,
                robot,
                goal_id,
                blocking=tuple(occupied),
                detail=detail,
                base_duration=base_duration,
            )
        # motions already on the start footprint: held at the start until they left it (clear_of_start)
        moving = {r for r in near if self._res[r].kind == ReservationKind.MOTION}
        skip = set(near) - moving
        track = reference_track(ref, t0, self.grid, st.base_radius)
        others = self._path_tracks(robot, ref, ref, t0, skip, track)
        on_start = [o for o in others if o[0] in moving]
        t_go, never = clear_of_start(ref, t0, on_start, self.grid, st.base_radius)
        others, wait = [o for o in others if o[0] not in never], t_go - t0  # [s] held at the start
        blockers: list[str] = []
        tried_replans = 0
        cur = ref
        while True:
            same = cur is ref and t_go == t0  # the track built above
            track, direct = certify(cur, t_go, others, self.grid, st.base_radius, track if same else None)
            if not direct:
                held = hold_at_start(cur, [0.0] * (len(rest_boundaries(cur)) - 1), None, wait)
                res = Resolution.REPLAN if tried_replans else Resolution.HOLD if wait > 0 else Resolution.NONE
                return self._ok(robot, goal_id, held, t0, res, base_duration, tried_replans, rest_tol)
            blockers.extend(b for b, _, _ in direct if b not in blockers)
            slow = (1.0, *st.slow_factors)
            runs = RunSearch(cur, t_go, others, self.grid, st.base_radius, max(st.horizon - wait, 0.0), slow)
            for stage, factors in ((Resolution.HOLD, (1.0,)), (Resolution.SLOW, slow)):
                timing = runs.timing(factors)  # the second stage reuses what the first one tested
                if timing is None:
                    continue
                held = timed(cur, timing)
                _, left = certify(held, t_go, others, self.grid, st.base_radius)
                if not left:
                    res = Resolution.REPLAN if tried_replans else stage
                    held = hold_at_start(cur, held.holds, held.scales, wait)
                    return self._ok(robot, goal_id, held, t0, res, base_duration, tried_replans, rest_tol)
            if replan is None or tried_replans >= st.max_replans:
                break
            tried_replans += 1
            try:
                cur = replan(self.blocker_keepouts(blockers, cur.start, cur.goal, cur.limits, t0=t0))
            except PlannerError:
                break
            others = [o for o in self._path_tracks(robot, ref, cur, t0, skip) if o[0] not in never]
        names = ", ".join(blockers)
        return ScheduleOutcome(
            ScheduleStatus.WAIT,
            robot,
            goal_id,
            reason=WaitReason.TRAFFIC,
            blocking=tuple(blockers),
            replans=tried_replans,
            base_duration=base_duration,
            detail=f"no conflict-free timing within {st.horizon:g} s (blocked by {names})",
        )

    def _path_tracks(
        self, robot: str, ref, path, t0: float, skip: set[str], track: Track | None = None
    ) -> list[tuple[str, Track]]:
        """:meth:`certified_tracks` (for ``ref``'s poses and limits) of the robots ``path`` may meet from
        ``t0`` [s] on at any timing: the index is asked for the boxes of its track widened to hold every
        capsule :func:`traffic.resolve.search` and the certificate give it (a capsule of radius
        base + stray + SEARCH_SLACK about a chord whose ends lie within stray of one chunk's chords);
        ``track``: ``path``'s track from ``t0`` when the caller has built it."""
        if not any(name != robot for name in self._res):  # nothing to ask for (an empty floor)
            return []
        k = self.grid.index(t0)
        if track is None:
            track = reference_track(path, t0, self.grid, self.settings.base_radius)
        lim = path.limits
        extra = stray_bound(self.grid.dt, lim.v_max, lim.a_max, lim.omega_max) + SEARCH_SLACK
        among = self.near(robot, (track,), k, extra, timed=False)
        return self.certified_tracks(robot, (ref.start, ref.goal), ref.limits, skip, among, t0=t0)

    def overlapping(self, robot: str, start, t0: float) -> list[str]:
        """Other robots already on the footprint of ``robot`` at ``start`` at ``t0`` [s]: the motions whose
        reservation meets it (:meth:`schedule` holds the goal at its start until they left it, then
        respects them: :func:`traffic.resolve.clear_of_start`), and the standing carts whose
        footprint it touches (left out: a collision the schedule cannot undo; one only nearer than its
        reserved radius is kept, that radius reduced, :meth:`certified_tracks`)."""
        k = self.grid.index(t0)
        me = np.array([[start[0], start[1]], [start[0], start[1]]], dtype=float)
        body = self.settings.footprint_radius
        names, segs, radii, mine = [], [], [], []  # every nearby track's capsule at t0, at once
        for r in (self._res[n] for n in self._near_disc(robot, start, self.settings.base_radius, k, k + 1)):
            for tr in r.tracks:
                seg, rad = tr.window(k, 1)
                names.append(r.robot)
                segs.append(seg[0])
                if r.kind != ReservationKind.MOTION:  # a standing cart: footprint against footprint
                    radii.append(body)
                    mine.append(body)
                else:
                    radii.append(rad[0])
                    mine.append(self.settings.base_radius)
        if not names:
            return []
        gap = capsule_gap(me[None], np.array(mine), np.stack(segs), np.array(radii))
        return list(dict.fromkeys(names[i] for i in np.flatnonzero(gap <= 0.0)))

    def _ok(
        self,
        robot,
        goal_id,
        held: HeldReference,
        t0: float,
        resolution: Resolution,
        base_duration: float,
        replans: int,
        rest_tol: float | None = None,
    ) -> ScheduleOutcome:
        res = motion_reservation(robot, goal_id, held, t0, self.grid, self.settings.base_radius)
        if rest_tol is not None:  # its final footprint, once parked (occupants)
            res = dataclasses.replace(res, rest_radius=self.settings.rest_radius(rest_tol))
        return ScheduleOutcome(
            ScheduleStatus.OK,
            robot,
            goal_id,
            resolution=resolution,
            reference=held,
            reservation=res,
            t0=t0,
            delay=float(held.duration) - base_duration,
            replans=replans,
            base_duration=base_duration,
        )

    def commit(self, outcome: ScheduleOutcome) -> Reservation:
        """Reserve an OK outcome (replacing the robot's idle reservation with no gap)."""
        if outcome.status != ScheduleStatus.OK or outcome.reservation is None:
            raise InvalidInput(f"only an OK outcome can be committed, got {outcome.status}", field="outcome")
        return self.put(outcome.reservation)

    # ------------------------------------------------------------------ JSON
    def to_json(self, t: float | None = None) -> dict:
        """``GET /v1/traffic``-ready: settings and every reservation (see :meth:`Reservation.to_json`)."""
        items = sorted(self._res.values(), key=lambda r: r.robot)
        return {
            "time": t,
            "slice": self.settings.dt,
            "margin": self.settings.margin,
            "horizon": self.settings.horizon,
            "footprint_radius": self.settings.footprint_radius,
            "version": self.version,
            "reservations": [r.to_json(self.grid) for r in items],
        }
