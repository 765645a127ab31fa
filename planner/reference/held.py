"""Holds and slower timing written into a planned reference: the reference cart stands still.

A planned reference (:class:`planner.reference.trajectory.ReferenceTrajectory`, or any reference with
``segments``, one jerk ``profiles`` entry per segment and ``segment_times``, such as the
curvature-continuous :class:`planner.reference.cc.CCTrajectory`) is a chain of *runs*, each travelled
from rest to rest; :func:`rest_boundaries` finds where the reference is at rest.  :class:`HeldReference`
re-times it by a piecewise-linear clock w(t) (held time -> base time):

- a hold of ``holds[i]`` seconds at rest point i before run i (rest point 0 is the start): w' = 0;
- run i travelled time-scaled by ``scales[i]`` = f in (0, 1]: w' = f, so v_r and omega_r are multiplied
  by f, a_r and alpha_r by f^2 (w'' = 0 inside a piece), and every limit still holds.

The clock bends only where the base is at rest (v_r = a_r = omega_r = alpha_r = 0 there), so v_r and
omega_r stay continuous and differentiable.  For a plain planned ReferenceTrajectory base,
:meth:`HeldReference.to_json` writes a plain ``"trajectory"`` document (a hold is a zero-length segment
with a constant zero jerk profile, a slower run has its profiles time-scaled exactly), so
:func:`planner.reference.codec.from_json` rebuilds it and every tracker follows it unchanged; its
``"traffic"`` block (holds, scales, delay) is informative.  Other bases are written as a trajectory of the
documented timing ``"held"`` (``{"kind": "trajectory", "timing": "held", "base": <base JSON>, "holds":
[...], "scales": [...]}``), rebuilt by :func:`held_from_json`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from planner.errors import InvalidInput
from planner.geometry import Segment
from planner.reference.sampling import DEFAULT_DT, as_sample, sample_times, samples_dict
from planner.timing.segment import JerkProfile

#: |v_r| [m/s] and |a_r| [m/s^2] below which a segment end counts as a rest.
REST_TOL = 1e-9
#: The JSON ``timing`` tag of a held reference whose base is not a plain planned trajectory.
TIMING_HELD = "held"


def scaled_profile(profile: JerkProfile, f: float) -> JerkProfile:
    """The profile time-scaled by ``f`` in (0, 1]: s'(tau) = s(f tau) (exact)."""
    return JerkProfile(
        t=profile.t / f, j=profile.j * f**3, p=profile.p.copy(), v=profile.v * f, a=profile.a * f * f
    )


def hold_profile(duration: float) -> JerkProfile:
    """A rest of ``duration`` [s]: one phase of zero jerk from s = v = a = 0."""
    z = np.zeros(1)
    return JerkProfile(t=np.array([0.0, float(duration)]), j=z, p=z.copy(), v=z.copy(), a=z.copy())


def _profile_end(profile: JerkProfile) -> tuple[float, float]:
    """(v [m/s], a [m/s^2]) at the end of a profile."""
    _, v, a = profile.evaluate(np.array([profile.duration]))
    return float(v[0]), float(a[0])


def rest_boundaries(ref) -> list[int]:
    """Segment indices i (0..n) at whose start the reference is at rest (n: the end).

    0 (the start) and n are always included; an inner junction i is a rest when segment i - 1 ends
    and segment i starts with |v_r|, |a_r| <= REST_TOL.
    """
    n = len(ref.segments)
    out = [0]
    for i in range(1, n):
        v_end, a_end = _profile_end(ref.profiles[i - 1])
        p = ref.profiles[i]
        if max(abs(v_end), abs(a_end), abs(float(p.v[0])), abs(float(p.a[0]))) <= REST_TOL:
            out.append(i)
    if n > 0:
        out.append(n)
    return out


class HeldReference:
    """A planned reference with holds at its rest points and time-scaled runs.

    Parameters
    ----------
    base : reference with ``sample``, ``duration``, ``length``, ``limits``, ``segments``, ``profiles``,
        ``segment_times`` (a ReferenceTrajectory or a CCTrajectory).
    holds : sequence of float, length n_runs
        [s] wait at rest point i before run i (>= 0).
    scales : sequence of float, length n_runs, optional
        Time-scaling factor f of run i, in (0, 1] (default all 1).

    Attributes
    ----------
    base, holds, scales, rests (segment indices of the base's rest points), duration [s], delay [s]
    (duration - base.duration), start, goal, limits, length [m], kind.
    """

    def __init__(self, base, holds: Sequence[float], scales: Sequence[float] | None = None) -> None:
        rests = rest_boundaries(base)
        n_runs = max(0, len(rests) - 1)
        holds = tuple(float(h) for h in holds)
        scales = (1.0,) * n_runs if scales is None else tuple(float(f) for f in scales)
        if len(holds) != n_runs or len(scales) != n_runs:
            raise InvalidInput(
                f"need {n_runs} holds and scales (one per run), got {len(holds)}, {len(scales)}",
                field="holds",
            )
        if not all(math.isfinite(h) and h >= 0.0 for h in holds):
            raise InvalidInput("holds must be finite and >= 0", field="holds")
        if not all(math.isfinite(f) and 0.0 < f <= 1.0 for f in scales):
            raise InvalidInput("scales must be in (0, 1]", field="scales")
        self.base = base
        self.holds = holds
        self.scales = scales
        self.rests = rests
        self.start = base.start
        self.goal = base.goal
        self.limits = base.limits
        self.length = float(base.length)  # [m]
        self.turning_radius = getattr(base, "turning_radius", None)
        self.kind = "trajectory"
        self.timing = None if self.has_structural_form else TIMING_HELD
        b = np.asarray(base.segment_times, dtype=float)[rests]  # [s] base time of each rest point
        knot_t, knot_w, slope = [0.0], [float(b[0]) if b.size else 0.0], []
        for i in range(n_runs):
            knot_t.append(knot_t[-1] + holds[i])
            knot_w.append(float(b[i]))
            slope.append(0.0)
            knot_t.append(knot_t[-1] + (b[i + 1] - b[i]) / scales[i])
            knot_w.append(float(b[i + 1]))
            slope.append(scales[i])
        self._knot_t = np.array(knot_t)  # [s] held time of each clock knot
        self._knot_w = np.array(knot_w)  # [s] base time at each knot
        self._slope = np.array(slope + [0.0])  # [-] w' after each knot
        self.duration = float(self._knot_t[-1])  # [s]
        self.delay = self.duration - float(base.duration)  # [s]

    # ------------------------------------------------------------------ clock
    def base_time(self, t) -> tuple[np.ndarray, np.ndarray]:
        """(w(t) [s], w'(t) [-]) at held time(s) ``t``, clipped to [0, duration]."""
        tt = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.duration)
        k = np.clip(np.searchsorted(self._knot_t, tt, side="right") - 1, 0, self._knot_t.shape[0] - 1)
        w = self._knot_w[k] + self._slope[k] * (tt - self._knot_t[k])
        w = np.minimum(w, self._knot_w[np.minimum(k + 1, self._knot_w.shape[0] - 1)])
        return w, self._slope[k]

    def held_time(self, w: float) -> float:
        """The first held time [s] at which the base time ``w`` [s] is reached (arrival, before a hold)."""
        for k in range(len(self._slope) - 1):
            if self._slope[k] > 0.0 and self._knot_w[k] <= w <= self._knot_w[k + 1]:
                return float(self._knot_t[k] + (w - self._knot_w[k]) / self._slope[k])
        return 0.0 if w <= self._knot_w[0] else self.duration

    # ------------------------------------------------------------------ evaluation
    def sample(self, t):
        """Reference state at time(s) ``t`` [s], clipped to [0, duration]."""
        if not np.all(np.isfinite(np.asarray(t, dtype=float))):
            raise InvalidInput("sample times must be finite", field="t")
        w, f = self.base_time(t)
        s = self.base.sample(w)
        return as_sample(
            t,
            [
                np.asarray(s.x),
                np.asarray(s.y),
                np.asarray(s.theta),
                np.asarray(s.v) * f,
                np.asarray(s.omega) * f,
                np.asarray(s.a) * f * f,
                np.asarray(s.alpha) * f * f,
            ],
        )

    def arc_length(self, t):
        """Path length travelled by time(s) ``t`` [m]."""
        w, _ = self.base_time(t)
        out = self.base.arc_length(w)
        return float(np.asarray(out).reshape(-1)[0]) if np.ndim(t) == 0 else out

    @property
    def final_pose(self) -> tuple[float, float, float]:
        return self.goal

    @property
    def segments(self):
        return self.base.segments

    @property
    def cusps(self) -> list[tuple[float, float, float, float]]:
        """(t [s], x [m], y [m], theta [rad]) of every change of direction, on the held clock."""
        return [(self.held_time(c[0]), c[1], c[2], c[3]) for c in self.base.cusps]

    def hold_times(self) -> list[tuple[float, float]]:
        """(held time [s] at which each non-zero hold starts, its duration [s])."""
        return [(float(self._knot_t[2 * i]), h) for i, h in enumerate(self.holds) if h > 0.0]

    def path_poses(self, step: float = 0.05) -> np.ndarray:
        return self.base.path_poses(step)

    # ------------------------------------------------------------------ JSON
    @property
    def has_structural_form(self) -> bool:
        """Whether the base is a plain planned trajectory (Reeds-Shepp segments, no ``timing`` tag)."""
        base = self.base
        return (
            getattr(base, "kind", None) == "trajectory"
            and getattr(base, "timing", None) in (None, "rs_exact")
            and all(isinstance(s, Segment) for s in base.segments)
        )

    def structural(self):
        """The same reference as a plain ReferenceTrajectory (base must be one): zero-length hold segments
        with zero jerk profiles, time-scaled profiles for slower runs."""
        base = self.base
        if not self.has_structural_form:
            raise InvalidInput("only a planned trajectory base has a structural form", field="kind")
        segments: list[Segment] = []
        profiles: list[JerkProfile] = []
        for r in range(len(self.holds)):
            lo, hi = self.rests[r], self.rests[r + 1]
            if self.holds[r] > 0.0:
                # the hold keeps the direction of the motion before it (no spurious cusp)
                direction = base.segments[lo - 1].direction if lo > 0 else base.segments[lo].direction
                segments.append(Segment(0.0, direction, 0.0))
                profiles.append(hold_profile(self.holds[r]))
            f = self.scales[r]
            for i in range(lo, hi):
                segments.append(base.segments[i])
                profiles.append(base.profiles[i] if f == 1.0 else scaled_profile(base.profiles[i], f))
        return type(base)(base.start, base.goal, segments, profiles, base.limits, base.turning_radius)

    def traffic_info(self) -> dict:
        """Holds (held time, duration [s]), scales, delay [s] and the base duration [s]."""
        return {
            "holds": [{"t": t, "duration": h} for t, h in self.hold_times()],
            "scales": list(self.scales),
            "delay": self.delay,
            "base_duration": float(self.base.duration),
        }

    def to_json(self, dt: float = DEFAULT_DT) -> dict:
        """A plain trajectory document for a ReferenceTrajectory base, else the timing ``"held"``."""
        if self.has_structural_form:
            doc = self.structural().to_json(dt)
            doc["traffic"] = self.traffic_info()
            return doc
        return {
            "kind": "trajectory",
            "timing": TIMING_HELD,
            "duration": self.duration,
            "length": self.length,
            "start": list(self.start),
            "goal": list(self.goal),
            "limits": self.limits.to_dict(),
            "base": self.base.to_json(dt),
            "holds": list(self.holds),
            "scales": list(self.scales),
            "traffic": self.traffic_info(),
            "samples": samples_dict(self, sample_times(self.duration, dt)),
        }


def held_from_json(d: dict, base_from_json) -> HeldReference:
    """Rebuild a timing ``"held"`` document; ``base_from_json`` rebuilds its base
    (:func:`planner.reference.codec.from_json`, passed in so that this module does not import
    it)."""
    try:
        return HeldReference(base_from_json(d["base"]), d["holds"], d.get("scales"))
    except (KeyError, TypeError) as exc:
        raise InvalidInput(f"not a held reference JSON: {exc}", field="kind") from exc
