"""Space-time reservations of the reference carts and the exact test that two of them never meet.

Time is cut into slices of ``dt`` on one absolute grid (:class:`Grid`): slice k is
[origin + k dt, origin + (k + 1) dt].  A :class:`Track` gives one capsule per slice (the chord between
the reference's positions at the slice ends, widened by the footprint's circumradius, the tracking
margin and the stray bound of :func:`traffic.geometry.stray_bound`), a *head* capsule held
before its first slice and a *tail* capsule held after its last, for ever.  Two tracks conflict when,
in some common slice at or after a given one, their capsules meet; both live on the same grid, so
slice k of one and slice k of the other cover the same time interval and disjoint capsules certify
that the carts within them never meet during it.

A :class:`Reservation` is a robot's tracks (one for a motion or an idle cart, several for a region):

- ``MOTION``: an executing goal's reference from its absolute start ``t_start`` to ``t_end``; its tail
  (the final pose) is held with no end until the service replaces the reservation (success, cancel);
- ``IDLE``: an idle, parked, stopped or undriven cart's footprint, ``t_end = inf``: widened by the moving
  tracking margin, or (:func:`rest_reservation`) for a cart the tracker parked after a goal that ended
  within tolerance, by the at-rest margin only (:func:`control.loop.rest_margin`) about the goal;
- ``REGION``: a static region with no end (park goals: a disc of amplitude + footprint + margin around
  the goal; point goals: the hull of the segment to the goal; a stopping cart).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from planner.errors import InvalidInput
from traffic.geometry import capsule_gap, capsule_polygon, chunk_discs, stray_bound
from wire.payloads import PATH_PARK

#: Default time slice of the schedule [s].
DEFAULT_SLICE = 0.1
#: Default tracking margin [m]: how far the tracker lets a cart be from its reference cart.
TRACKING_MARGIN = 0.10
#: Default footprint circumradius about the mid-axle point M [m] (planner.maps.footprint.DEFAULT_RADIUS).
DEFAULT_FOOTPRINT_RADIUS = 0.25
#: [m] half length of a path's tail along its final heading: the swing of the parking a path goal ends with
#: when its cart ends outside tolerance (the service sends it, ``wire.payloads.PATH_PARK``)
FINAL_SWING = float(PATH_PARK["amplitude"])
#: Most points per motion written in the JSON (the sampled footprints are decimated to it).
MAX_JSON_POINTS = 400


class ReservationKind(StrEnum):
    """What a reservation holds."""

    MOTION = "motion"
    IDLE = "idle"
    REGION = "region"


@dataclass(frozen=True)
class Grid:
    """The absolute slice grid: slice k covers [origin + k dt, origin + (k + 1) dt] [s]."""

    origin: float = 0.0  # [s] absolute time of slice 0's start
    dt: float = DEFAULT_SLICE  # [s] slice length

    def index(self, t: float) -> int:
        """The slice containing absolute time ``t`` [s] (its start for a grid time)."""
        return int(math.floor((t - self.origin) / self.dt + 1e-9))

    def time(self, k) -> np.ndarray | float:
        """Absolute start time [s] of slice(s) ``k``."""
        if np.ndim(k) == 0:
            return self.origin + float(k) * self.dt
        return self.origin + np.asarray(k, dtype=float) * self.dt


class Track:
    """One capsule per slice over [k0, k0 + n), a head capsule before, a tail capsule after.

    Parameters
    ----------
    k0 : int
        First motion slice.
    segs : ndarray, shape (n, 2, 2)
        [m] chord of each motion slice.
    radius : float
        [m] capsule radius of the motion slices.
    head, tail : ndarray, shape (2, 2)
        [m] capsules held before k0 and from k0 + n on (a == b for a disc).
    head_radius : float
        [m] radius of the head capsule.
    tail_radius : float, optional
        [m] radius of the tail capsule (None: ``head_radius``).  The two ends have their own radii so that
        one end's radius can be reduced near a planning cart's pose without shrinking the other end
        (:meth:`traffic.schedule.TrafficSchedule.certified_tracks`).
    """

    __slots__ = (
        "k0",
        "k1",
        "segs",
        "radius",
        "head",
        "tail",
        "head_radius",
        "tail_radius",
        "_ext",
        "_ext_r",
        "_chunks",
        "_pieces",
    )

    def __init__(
        self,
        k0: int,
        segs: np.ndarray,
        radius: float,
        head,
        tail,
        head_radius: float,
        tail_radius: float | None = None,
    ):
        segs = np.asarray(segs, dtype=float).reshape(-1, 2, 2)
        self.k0 = int(k0)
        self.k1 = self.k0 + segs.shape[0]
        self.segs = segs
        self.radius = float(radius)
        self.head = np.asarray(head, dtype=float).reshape(2, 2)
        self.tail = np.asarray(tail, dtype=float).reshape(2, 2)
        self.head_radius = float(head_radius)
        self.tail_radius = self.head_radius if tail_radius is None else float(tail_radius)
        self._ext = np.concatenate([self.head[None], segs, self.tail[None]])  # (n + 2, 2, 2)
        self._chunks: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._pieces: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}
        self._ext_r = np.concatenate(
            [[self.head_radius], np.full(segs.shape[0], self.radius), [self.tail_radius]]
        )

    @classmethod
    def static(cls, seg, radius: float) -> Track:
        """A capsule held at every time."""
        seg = np.asarray(seg, dtype=float).reshape(2, 2)
        return cls(0, np.zeros((0, 2, 2)), radius, seg, seg, radius)

    @property
    def is_static(self) -> bool:
        """One capsule held at every time (no motion slices, head and tail the same capsule)."""
        return (
            self.k1 == self.k0
            and np.array_equal(self.head, self.tail)
            and self.head_radius == self.tail_radius
        )

    def chunk_discs(self, size: int) -> tuple[np.ndarray, np.ndarray]:
        """Bounding discs of its motion slices by chunks of ``size`` (:func:`chunk_discs`), cached;
        the radii include the capsule radius."""
        if size not in self._chunks:
            c, r = chunk_discs(self.segs, size)
            self._chunks[size] = (c, r + self.radius)
        return self._chunks[size]

    def pieces(self, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The track cut into pieces held over slice ranges, each in a bounding disc, cached: its head (slices
        before k0), its motion slices by chunks of ``size`` (:meth:`chunk_discs`) and its tail (from k1 on).

        Returns
        -------
        lo, hi : ndarray, shape (p,)
            [slices] piece i holds the track's capsules of slices ``lo[i] <= k < hi[i]`` (-inf, +inf at the
            ends).
        centres : ndarray, shape (p, 2)
            [m] centre of each piece's disc.
        radii : ndarray, shape (p,)
            [m] radius of each disc, the capsule radius included.
        """
        if size not in self._pieces:
            ends = np.stack([self.head, self.tail])  # (2, 2, 2)
            end_c = 0.5 * (ends[:, 0] + ends[:, 1])
            end_r = 0.5 * np.hypot(*(ends[:, 1] - ends[:, 0]).T)
            end_r = end_r + np.array([self.head_radius, self.tail_radius])
            lo, hi, centres, radii = [-math.inf], [float(self.k0)], [end_c[:1]], [end_r[:1]]
            n = self.k1 - self.k0
            if n:
                c, r = self.chunk_discs(size)
                starts = self.k0 + np.arange(0, n, size)
                lo.extend(starts.astype(float))
                hi.extend(np.minimum(starts + size, self.k1).astype(float))
                centres.append(c)
                radii.append(r)
            lo.append(float(self.k1))
            hi.append(math.inf)
            centres.append(end_c[1:])
            radii.append(end_r[1:])
            self._pieces[size] = (
                np.asarray(lo),
                np.asarray(hi),
                np.concatenate(centres),
                np.concatenate(radii),
            )
        return self._pieces[size]

    def capsules(self, ks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Capsules of the absolute slices ``ks`` (n,): segments (n, 2, 2) [m], radii (n,) [m]."""
        idx = np.minimum(np.maximum(np.asarray(ks, dtype=np.int64) - self.k0 + 1, 0), self.k1 - self.k0 + 1)
        return self._ext[idx], self._ext_r[idx]

    def window(self, k_lo: int, length: int) -> tuple[np.ndarray, np.ndarray]:
        """Capsules of slices k_lo .. k_lo + length - 1: segments (length, 2, 2) [m], radii (length,) [m]."""
        idx = np.minimum(np.maximum(np.arange(k_lo, k_lo + length) - self.k0 + 1, 0), self.k1 - self.k0 + 1)
        return self._ext[idx], self._ext_r[idx]


def track_gap(a: Track, b: Track, k_from: int) -> tuple[float, int]:
    """Least capsule gap [m] of two tracks over the slices k >= k_from, and the first slice where it is hit.

    A gap <= 0 is a conflict.  Before both tracks' first slices they are both in their heads and after
    both last slices both in their tails, so one slice on either side stands for all of them.
    """
    lo = max(k_from, min(a.k0, b.k0) - 1)
    hi = max(a.k1, b.k1, lo) + 1
    sa, ra = a.window(lo, hi - lo)
    sb, rb = b.window(lo, hi - lo)
    gap = capsule_gap(sa, ra, sb, rb)
    i = int(np.argmin(gap))
    return float(gap[i]), lo + i


@dataclass(frozen=True, eq=False)
class Reservation:
    """A robot's claim on the floor over time.

    ``t_end`` is the end of the motion [s] (``inf`` for idle and region reservations); a motion's final
    footprint stays reserved after it (the tail) until the reservation is replaced.
    """

    robot: str
    goal_id: str | None
    kind: ReservationKind
    t_start: float  # [s] absolute
    t_end: float  # [s] absolute, inf when open-ended
    tracks: tuple[Track, ...]
    base_radius: float  # [m] footprint circumradius + margin
    reference: object | None = field(default=None, repr=False)  # the motion's reference (for JSON)
    t0: float | None = None  # [s] absolute time of the reference's t = 0
    #: [m] radius of the final footprint once its cart is parked there (footprint + at-rest margin: a goal
    #: that will end within tolerance, or a parked cart); None: it keeps the moving margin (base_radius)
    rest_radius: float | None = None

    def gap(self, other: Reservation, k_from: int) -> tuple[float, int]:
        """Least gap [m] to another reservation from slice ``k_from`` on, and the slice where it is hit."""
        best = (math.inf, k_from)
        for a in self.tracks:
            for b in other.tracks:
                g = track_gap(a, b, k_from)
                if g[0] < best[0]:
                    best = g
        return best

    def to_json(self, grid: Grid) -> dict:
        """JSON-ready dict: robot, goal, kind, window, radius and the swept footprints.

        ``footprints``: the reserved footprint centres of a motion at slice ends, ``{"t": [...] [s],
        "x": [...], "y": [...] [m]}`` (decimated to at most MAX_JSON_POINTS), each reserved with radius
        ``radius`` [m] (a parked cart's: footprint + at-rest margin); ``rest_radius``: [m] the radius of its
        final footprint once parked, or null (the moving margin); ``regions``: the held capsules as
        GeoJSON-like closed polygon rings ``[[x, y], ...]`` (circumscribed, so they contain the reserved
        set) with their kind (``head``, ``tail``, ``static``).
        """
        fp: dict[str, list[float]] = {"t": [], "x": [], "y": []}
        regions = []
        parked = self.kind == ReservationKind.IDLE and self.rest_radius is not None
        motion_r = self.rest_radius if parked else self.base_radius
        for tr in self.tracks:
            if tr.is_static:
                regions.append(
                    {
                        "role": "static",
                        "polygon": capsule_polygon(tr.head, tr.head_radius),
                        "radius": tr.head_radius,
                    }
                )
                continue
            motion_r = tr.radius
            pts = np.concatenate([tr.segs[:, 0, :], tr.segs[-1:, 1, :]]) if tr.segs.size else tr.head[:1]
            ks = np.arange(tr.k0, tr.k0 + pts.shape[0])
            stride = max(1, math.ceil(pts.shape[0] / MAX_JSON_POINTS))
            keep = np.unique(np.concatenate([np.arange(0, pts.shape[0], stride), [pts.shape[0] - 1]]))
            fp = {
                "t": [float(v) for v in grid.time(ks[keep])],
                "x": pts[keep, 0].tolist(),
                "y": pts[keep, 1].tolist(),
            }
            regions.append(
                {
                    "role": "head",
                    "polygon": capsule_polygon(tr.head, tr.head_radius),
                    "radius": tr.head_radius,
                }
            )
            regions.append(
                {
                    "role": "tail",
                    "polygon": capsule_polygon(tr.tail, tr.tail_radius),
                    "radius": tr.tail_radius,
                }
            )
        return {
            "robot": self.robot,
            "goal_id": self.goal_id,
            "kind": self.kind.value,
            "t_start": self.t_start,
            "t_end": None if math.isinf(self.t_end) else self.t_end,
            "radius": motion_r,
            "rest_radius": self.rest_radius,
            "footprints": fp,
            "regions": regions,
        }


# ---------------------------------------------------------------------- builders
def _seg(p, q=None) -> np.ndarray:
    q = p if q is None else q
    seg = np.array([[float(p[0]), float(p[1])], [float(q[0]), float(q[1])]])
    if not np.all(np.isfinite(seg)):
        raise InvalidInput(f"reserved points must be finite, got {seg.tolist()}", field="pose")
    return seg


def idle_reservation(
    robot: str, pose, t: float, base_radius: float, goal_id: str | None = None
) -> Reservation:
    """An idle, parked, stopped or undriven cart's footprint at ``pose`` (x [m], y [m], ...) from ``t``
    [s], with no end."""
    return Reservation(
        robot,
        goal_id,
        ReservationKind.IDLE,
        float(t),
        math.inf,
        (Track.static(_seg(pose), base_radius),),
        base_radius,
    )


def rest_reservation(
    robot: str, xy, t: float, radius: float, base_radius: float, goal_id: str | None = None
) -> Reservation:
    """A parked cart's footprint from ``t`` [s], with no end: the disc of ``radius`` [m] (footprint + at-rest
    margin) about the point ``xy`` [m] its goal ended at within tolerance (kind IDLE, ``rest_radius`` set)."""
    return Reservation(
        robot,
        goal_id,
        ReservationKind.IDLE,
        float(t),
        math.inf,
        (Track.static(_seg(xy), radius),),
        base_radius,
        rest_radius=float(radius),
    )


def region_reservation(
    robot: str, goal_id: str | None, a, b, radius: float, t: float, base_radius: float
) -> Reservation:
    """A static capsule of ``radius`` [m] around the segment from point ``a`` to ``b`` [m], from ``t`` [s]."""
    return Reservation(
        robot,
        goal_id,
        ReservationKind.REGION,
        float(t),
        math.inf,
        (Track.static(_seg(a, b), radius),),
        base_radius,
    )


def swing_tail(end, heading: float, swing: float = FINAL_SWING) -> np.ndarray:
    """The tail segment (2, 2) [m] of a path ending at ``end`` (x, y) [m] with ``heading`` [rad]: ``end`` +-
    ``swing`` [m] along the heading, where the parking that may follow the path swings the reference cart
    (:data:`FINAL_SWING`)."""
    u = np.array([math.cos(float(heading)), math.sin(float(heading))]) * float(swing)
    e = np.asarray(end, dtype=float)[:2]
    return _seg(e - u, e + u)


def reference_track(ref, t0: float, grid: Grid, base_radius: float) -> Track:
    """The track of a finite reference whose t = 0 is the absolute time ``t0`` [s].

    The reference is sampled at every grid time of [t0, t0 + duration] (clipped to it, so the first and
    last slices hold the start and final positions around the motion) and each slice's capsule has
    radius ``base_radius + stray_bound(dt, limits)``.  Head: the start footprint; tail: the final one,
    along the swing of a final parking (:func:`swing_tail`).
    """
    duration = float(ref.duration)
    k0 = grid.index(t0)
    k1 = max(k0 + 1, int(math.ceil((t0 + duration - grid.origin) / grid.dt - 1e-9)))
    ks = np.arange(k0, k1 + 1)
    tau = np.clip(grid.time(ks) - t0, 0.0, duration)
    s = ref.sample(tau)
    pts = np.column_stack([np.asarray(s.x, dtype=float), np.asarray(s.y, dtype=float)])
    segs = np.stack([pts[:-1], pts[1:]], axis=1)
    lim = ref.limits
    radius = base_radius + stray_bound(grid.dt, lim.v_max, lim.a_max, lim.omega_max)
    tail = swing_tail(pts[-1], float(np.asarray(s.theta, dtype=float)[-1]))
    return Track(k0, segs, radius, _seg(pts[0]), tail, base_radius)


def motion_reservation(
    robot: str, goal_id: str | None, ref, t0: float, grid: Grid, base_radius: float
) -> Reservation:
    """An executing goal's reservation: its reference's swept footprint from ``t0`` [s] on."""
    track = reference_track(ref, t0, grid, base_radius)
    return Reservation(
        robot,
        goal_id,
        ReservationKind.MOTION,
        float(t0),
        float(t0) + float(ref.duration),
        (track,),
        base_radius,
        reference=ref,
        t0=float(t0),
    )


def stop_distance(v: float, a_max: float, j_max: float) -> float:
    """Upper bound [m] of the distance a cart at speed |v| [m/s] travels while braking.

    Reaching full deceleration takes a_max / j_max at most, during which it still travels at most
    |v| a_max / j_max; then v^2 / (2 a_max).
    """
    v = abs(float(v))
    return v * a_max / j_max + v * v / (2.0 * a_max)
