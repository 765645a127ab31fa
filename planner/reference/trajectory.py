"""The reference cart's trajectory: Reeds-Shepp segments timed by per-segment jerk profiles.

A :class:`ReferenceTrajectory` is pure numpy polynomial evaluation: for any t (float or
array) it returns the pose (x_r, y_r, theta_r) and (v_r, omega_r, a_r, alpha_r) with
``omega_r = kappa * v_r`` and ``alpha_r = kappa * a_r`` on each segment.  Its JSON carries
the start pose and each segment's jerk-profile knots, so :meth:`ReferenceTrajectory.from_json`
(through :func:`planner.reference.codec.from_json`) rebuilds it exactly, without re-planning.
"""

from __future__ import annotations

import numpy as np

from control.kinematics import arc_step, wrap_angle
from planner.errors import InvalidInput
from planner.geometry import Segment, end_poses, sample_path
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
from planner.timing.segment import JerkProfile, flatten_profiles

#: The JSON ``timing`` tag of a trajectory timed rest to rest along exact Reeds-Shepp segments.
TIMING_RS_EXACT = "rs_exact"


class ReferenceTrajectory:
    """A planned reference: rest-to-rest timed constant-curvature segments.

    Parameters
    ----------
    start, goal : (x [m], y [m], theta [rad])
        End poses; ``sample(duration)`` returns ``goal`` exactly.
    segments : list of Segment
        Path geometry (consecutive segments differ in curvature or direction).
    profiles : list of JerkProfile
        One arc-length profile per segment.
    limits : Limits
        The limits the profiles were computed under.
    turning_radius : float
        [m] minimum turning radius used by the path.
    """

    kind = "trajectory"

    def __init__(
        self,
        start,
        goal,
        segments: list[Segment],
        profiles: list[JerkProfile],
        limits: Limits,
        turning_radius: float,
    ) -> None:
        if len(segments) != len(profiles):
            raise ValueError("one profile per segment is required")
        self.start = tuple(float(v) for v in start)
        self.goal = (float(goal[0]), float(goal[1]), wrap_angle(float(goal[2])))
        self.segments = list(segments)
        self.profiles = list(profiles)
        self.limits = limits
        self.turning_radius = float(turning_radius)
        self._poses = end_poses(self.start, self.segments)  # (n+1, 3) unwrapped headings
        # all profiles' phases in one table for one vectorised search
        self._knots = flatten_profiles(self.profiles, [s.length for s in self.segments])
        self._t0 = self._knots.t0  # [s] segment start times, then the duration
        self._knot_t = self._knots.t  # [s] phase start times
        self.duration = self._knots.duration  # [s]
        self.length = float(sum(s.length for s in self.segments))  # [m]
        self._seg_kappa = np.array([s.kappa for s in self.segments])
        self._seg_dir = np.array([float(s.direction) for s in self.segments])

    # ------------------------------------------------------------------ evaluation
    def sample(self, t) -> RefSample:
        """Reference state at time(s) ``t`` [s], clipped to [0, duration]."""
        tt = clipped_times(t, self.duration)
        if not self.segments:
            return rest_sample(t, tt, self.start)
        seg, s, sd, sdd = self._knots.state(tt)
        kap, dirn = self._seg_kappa[seg], self._seg_dir[seg]
        sigma = dirn * s
        x, y, th = arc_step(self._poses[seg, 0], self._poses[seg, 1], self._poses[seg, 2], sigma, kap * sigma)
        v = dirn * sd
        a = dirn * sdd
        omega = kap * v
        alpha = kap * a
        th = wrap_angle(th)
        return ended_at_goal(t, tt, self.duration, self.goal, (x, y, th, v, omega, a, alpha))

    def arc_length(self, t) -> np.ndarray | float:
        """Path length travelled by time(s) ``t`` [m], t clipped to [0, duration] (progress = it / length)."""
        return self._knots.arc_length(t, self.length)

    # ------------------------------------------------------------------ geometry helpers
    @property
    def final_pose(self) -> tuple[float, float, float]:
        """(x [m], y [m], theta [rad]) at the end."""
        return self.goal

    @property
    def segment_times(self) -> np.ndarray:
        """Start time of each segment and the end time, shape (n_segments + 1,) [s]."""
        return self._t0.copy()

    @property
    def cusps(self) -> list[tuple[float, float, float, float]]:
        """(t [s], x [m], y [m], theta [rad]) of every change of direction."""
        out = []
        for i in range(1, len(self.segments)):
            if self.segments[i].direction != self.segments[i - 1].direction:
                x, y, th = self._poses[i]
                out.append((float(self._t0[i]), float(x), float(y), wrap_angle(float(th))))
        return out

    def path_poses(self, step: float = 0.05) -> np.ndarray:
        """Geometric path poses every ``step`` [m], shape (n, 3)."""
        return sample_path(self.start, self.segments, step)

    # ------------------------------------------------------------------ JSON
    def to_json(self, dt: float = DEFAULT_DT) -> dict:
        """JSON-ready dict: duration, limits, segments (with jerk-profile knots), samples every ``dt``."""
        segs = []
        for seg, prof, t0 in zip(self.segments, self.profiles, self._t0[:-1], strict=True):
            segs.append({**seg.to_dict(), "t0": float(t0), "profile": prof.to_dict()})
        return {
            "kind": self.kind,
            "timing": TIMING_RS_EXACT,
            "duration": self.duration,
            "length": self.length,
            "turning_radius": self.turning_radius,
            "start": list(self.start),
            "goal": list(self.goal),
            "limits": self.limits.to_dict(),
            "segments": segs,
            "cusps": [{"t": c[0], "x": c[1], "y": c[2], "theta": c[3]} for c in self.cusps],
            "samples": samples_dict(self, sample_times(self.duration, dt)),
        }

    @classmethod
    def from_json(cls, d: dict) -> ReferenceTrajectory:
        """Rebuild from :meth:`to_json` output (samples are ignored)."""
        try:
            segments = [
                Segment(float(s["kappa"]), int(s["direction"]), float(s["length"])) for s in d["segments"]
            ]
            profiles = [JerkProfile.from_dict(s["profile"]) for s in d["segments"]]
            return cls(
                start=[float(v) for v in d["start"]],
                goal=[float(v) for v in d["goal"]],
                segments=segments,
                profiles=profiles,
                limits=Limits.from_dict(d.get("limits")),
                turning_radius=float(d.get("turning_radius", 1.0)),
            )
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, InvalidInput):
                raise
            raise InvalidInput(f"not a planned trajectory JSON: {exc}", field="segments") from exc
