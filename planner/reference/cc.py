"""The reference cart's trajectory along a curvature-continuous path (JSON ``"timing": "cc"``).

:class:`CCTrajectory` has the interface of :class:`planner.reference.trajectory.ReferenceTrajectory`
(``sample``, ``arc_length``, ``cusps``, ``to_json``, ...).  Its pieces are lines, arcs and clothoids
(:mod:`planner.smoothing.clothoid`), each timed by one jerk profile (:mod:`planner.timing.piece`), so

    omega_r = kappa(s) v_r,        alpha_r = direction * sharpness * v_r^2 + kappa(s) a_r.

The JSON (``"kind": "trajectory", "timing": "cc"``; each of its ``segments`` has a ``sharpness``) carries
the start pose and each piece's profile knots, so :meth:`CCTrajectory.from_json`
rebuilds it exactly; it also carries the Reeds-Shepp path it was made from and the deviation from it.
"""

from __future__ import annotations

import math

import numpy as np

from control.kinematics import wrap_angle
from planner.errors import InvalidInput
from planner.geometry import Segment
from planner.limits import Limits
from planner.reference.sampling import (
    DEFAULT_DT,
    RefSample,
    clipped_times,
    ended_at_goal,
    rest_sample,
    sample_times,
    samples_dict,
)
from planner.smoothing.clothoid import Piece, advance, piece_starts, rests, sample_pieces
from planner.timing.segment import JerkProfile, flatten_profiles

#: The JSON ``timing`` tag of this kind of trajectory.
TIMING_CC = "cc"


class CCTrajectory:
    """A planned reference along curvature-continuous pieces.

    Parameters
    ----------
    start, goal : (x [m], y [m], theta [rad])
    pieces : list of Piece
    profiles : list of JerkProfile
        One arc-length profile per piece.
    limits : Limits
    turning_radius : float
        [m] minimum turning radius of the Reeds-Shepp path the pieces were made from.
    rs_segments : list of Segment, optional
        That Reeds-Shepp path.
    rs_deviation : float, optional
        [m] distance between the two paths (symmetric Hausdorff, sampled).
    info : dict, optional
        JSON-ready extras (cost model, planner figures) written under ``"plan"``.
    """

    kind = "trajectory"
    timing = TIMING_CC

    def __init__(
        self,
        start,
        goal,
        pieces: list[Piece],
        profiles: list[JerkProfile],
        limits: Limits,
        turning_radius: float,
        rs_segments: list[Segment] | None = None,
        rs_deviation: float | None = None,
        info: dict | None = None,
    ) -> None:
        if len(pieces) != len(profiles):
            raise ValueError("one profile per piece is required")
        self.start = tuple(float(v) for v in start)
        self.goal = (float(goal[0]), float(goal[1]), wrap_angle(float(goal[2])))
        self.pieces = list(pieces)
        self.profiles = list(profiles)
        self.limits = limits
        self.turning_radius = float(turning_radius)
        self.rs_segments = list(rs_segments or [])
        self.rs_deviation = None if rs_deviation is None else float(rs_deviation)
        self.info = dict(info or {})
        self._poses = piece_starts(self.start, self.pieces)  # (n+1, 3) unwrapped headings
        self._knots = flatten_profiles(self.profiles, [p.length for p in self.pieces])
        self._t0 = self._knots.t0  # [s] piece start times, then the duration
        self._knot_t = self._knots.t  # [s] phase start times
        self.duration = self._knots.duration  # [s]
        self.length = float(sum(p.length for p in self.pieces))  # [m]
        self._kappa = np.array([p.kappa for p in self.pieces])
        self._sharp = np.array([p.sharpness for p in self.pieces])
        self._dir = np.array([float(p.direction) for p in self.pieces])

    @property
    def segments(self) -> list[Piece]:
        """The pieces (each has ``kappa``, ``direction``, ``length`` like a Segment, plus ``sharpness``)."""
        return self.pieces

    # ------------------------------------------------------------------ evaluation
    def sample(self, t) -> RefSample:
        """Reference state (:class:`planner.reference.sampling.RefSample`) at time(s) ``t`` [s], clipped to
        [0, T]."""
        tt = clipped_times(t, self.duration)
        if not self.pieces:
            return rest_sample(t, tt, self.start)
        seg, s, sd, sdd = self._knots.state(tt)
        kap0, sh, dirn = self._kappa[seg], self._sharp[seg], self._dir[seg]
        x, y, th = advance(self._poses[seg, 0], self._poses[seg, 1], self._poses[seg, 2], kap0, sh, dirn, s)
        v, omega, a, alpha = self._rates(seg, s, sd, sdd)
        th = wrap_angle(th)
        return ended_at_goal(t, tt, self.duration, self.goal, (x, y, th, v, omega, a, alpha))

    def _rates(self, seg: np.ndarray, s: np.ndarray, sd: np.ndarray, sdd: np.ndarray):
        """(v_r [m/s], omega_r [rad/s], a_r [m/s^2], alpha_r [rad/s^2]) from the piece index, the distance
        along it and its time derivatives, shape (N,) each."""
        kap0, sh, dirn = self._kappa[seg], self._sharp[seg], self._dir[seg]
        kap = kap0 + sh * s
        v = dirn * sd
        a = dirn * sdd
        return v, kap * v, a, dirn * sh * sd * sd + kap * a

    def rates(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(v_r [m/s], omega_r [rad/s], a_r [m/s^2], alpha_r [rad/s^2]) at times ``t`` [s] (shape (N,),
        within [0, duration]) as :meth:`sample` gives them, without the poses (the verification's need)."""
        tt = np.asarray(t, dtype=float)
        if not self.pieces:
            z = np.zeros_like(tt)
            return z, z, z, z
        seg, s, sd, sdd = self._knots.state(tt)
        out = self._rates(seg, s, sd, sdd)
        end = tt >= self.duration
        if np.any(end):
            out = tuple(np.where(end, 0.0, z) for z in out)
        return out

    def arc_length(self, t) -> np.ndarray | float:
        """Path length travelled by time(s) ``t`` [m], t clipped to [0, duration]."""
        return self._knots.arc_length(t, self.length)

    # ------------------------------------------------------------------ geometry helpers
    @property
    def final_pose(self) -> tuple[float, float, float]:
        return self.goal

    @property
    def segment_times(self) -> np.ndarray:
        """Start time of each piece and the end time, shape (n_pieces + 1,) [s]."""
        return self._t0.copy()

    @property
    def cusps(self) -> list[tuple[float, float, float, float]]:
        """(t [s], x [m], y [m], theta [rad]) of every change of direction."""
        return [
            c
            for c, i in zip(self._rest_points(), rests(self.pieces), strict=True)
            if self.pieces[i].direction != self.pieces[i + 1].direction
        ]

    @property
    def stops(self) -> list[tuple[float, float, float, float]]:
        """(t [s], x [m], y [m], theta [rad]) of every rest before the goal (cusps and curvature jumps)."""
        return self._rest_points()

    def _rest_points(self) -> list[tuple[float, float, float, float]]:
        out = []
        for i in rests(self.pieces):
            x, y, th = self._poses[i + 1]
            out.append((float(self._t0[i + 1]), float(x), float(y), wrap_angle(float(th))))
        return out

    def path_poses(self, step: float = 0.05) -> np.ndarray:
        """Geometric path poses every ``step`` [m], shape (n, 3)."""
        return sample_pieces(self.start, self.pieces, step)[0]

    # ------------------------------------------------------------------ JSON
    def to_json(self, dt: float = DEFAULT_DT) -> dict:
        """JSON-ready dict (kind ``trajectory``, timing ``cc``) with samples every ``dt`` [s]."""
        segments = [
            {**pc.to_dict(), "t0": float(t0), "profile": prof.to_dict()}
            for pc, prof, t0 in zip(self.pieces, self.profiles, self._t0[:-1], strict=True)
        ]
        return {
            "kind": self.kind,
            "timing": self.timing,
            "duration": self.duration,
            "length": self.length,
            "turning_radius": self.turning_radius,
            "start": list(self.start),
            "goal": list(self.goal),
            "limits": self.limits.to_dict(),
            "segments": segments,
            "cusps": [{"t": c[0], "x": c[1], "y": c[2], "theta": c[3]} for c in self.cusps],
            "stops": [{"t": c[0], "x": c[1], "y": c[2], "theta": c[3]} for c in self.stops],
            "reeds_shepp": {
                "segments": [s.to_dict() for s in self.rs_segments],
                "length": float(sum(s.length for s in self.rs_segments)),
                "deviation": self.rs_deviation,  # [m]
            },
            "plan": self.info,
            "samples": samples_dict(self, sample_times(self.duration, dt)),
        }

    @classmethod
    def from_json(cls, d: dict) -> CCTrajectory:
        """Rebuild from :meth:`to_json` output (samples are ignored)."""
        try:
            pieces = [Piece.from_dict(p) for p in d["segments"]]
            profiles = [JerkProfile.from_dict(p["profile"]) for p in d["segments"]]
            rs = d.get("reeds_shepp") or {}
            segs = [
                Segment(float(s["kappa"]), int(s["direction"]), float(s["length"]))
                for s in rs.get("segments", [])
            ]
            dev = rs.get("deviation")
            start = [float(v) for v in d["start"]]
            goal = [float(v) for v in d["goal"]]
            if len(start) != 3 or len(goal) != 3 or not all(math.isfinite(v) for v in start + goal):
                raise ValueError("start and goal must be three finite numbers")
            return cls(
                start=start,
                goal=goal,
                pieces=pieces,
                profiles=profiles,
                limits=Limits.from_dict(d.get("limits")),
                turning_radius=float(d.get("turning_radius", 1.0)),
                rs_segments=segs,
                rs_deviation=None if dev is None else float(dev),
                info=d.get("plan") if isinstance(d.get("plan"), dict) else None,
            )
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, InvalidInput):
                raise
            msg = f"not a curvature-continuous trajectory JSON: {exc}"
            raise InvalidInput(msg, field="segments") from exc
