"""The parking reference of the paper's Fig. 6: a periodic translational motion centred on the goal.

The reference cart oscillates along the goal heading,
``s(t) = A(t) sin(2 pi t / period)``, ``(x_r, y_r) = goal + s (cos theta_g, sin theta_g)``,
``theta_r = theta_g``, so omega_r = alpha_r = 0 and v_r = s'(t), a_r = s''(t).  The amplitude
A(t) starts at 0 (the reference starts from rest at the goal) and moves between levels by
quintic smoothstep transitions (C2 joins), so v_r is differentiable and |a_r| bounded.  Each
transition is as short as ``A(t) w + |A'(t)| <= v_max`` and ``A(t) w^2 + 2 |A'(t)| w + |A''(t)| <= a_max``
(w = 2 pi / period) allow at every instant of it, with the amplitude A(t) it has there (a shrink from a
large amplitude is slow only while the amplitude is still large).  With ``shrink=True`` the tracker calls
:meth:`ParkingReference.update` every tick with its pose error; the amplitude is then lowered
(never raised) towards ``shrink_gain * error``, one transition at a time.
"""

from __future__ import annotations

import math

import numpy as np

from control.kinematics import wrap_angle
from control.loop import DEFAULT_LOOP
from planner.errors import InvalidInput
from planner.limits import Limits
from planner.reference.sampling import DEFAULT_DT, RefSample, as_sample, sample_times, samples_dict

#: The parking reference's limits: half the loop's |v| and |v_dot| bounds (control.loop.DEFAULT_LOOP: 1 m/s,
#: 1.5 m/s^2) for the reference cart, the other half left to the feedback of law (28); jerk: a_max per
#: 0.5 s.  Its period is the shortest they allow (:meth:`ParkingReference.within_limits`): from the eight
#: offsets of bench/accuracy.py it parks in 9.4 s median, 11.7 s p90 (at the planner's default limits,
#: 0.5 m/s^2: 13.5 s, 16.1 s).
PARK_LIMITS = Limits(v_max=0.5 * DEFAULT_LOOP.v_max, a_max=0.5 * DEFAULT_LOOP.a_max, j_max=DEFAULT_LOOP.a_max)
#: [-] values of u in [0, 1] on which the bounds of a transition are met (ParkingReference.transition_time)
TRANSITION_SAMPLES = 201
#: [-] a transition lasts this much longer than its samples ask (its extremes may fall between them)
TRANSITION_MARGIN = 1.01
#: Fraction of each limit the steady oscillation may use (the rest is left to transitions).
STEADY_FRACTION = 0.8
#: An amplitude change smaller than this fraction of the initial amplitude is not started.
SHRINK_HYSTERESIS = 0.05


def _smoothstep(u):
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def _smoothstep_d(u):
    u = np.clip(u, 0.0, 1.0)
    return 30.0 * u * u * (1.0 - u) ** 2


def _smoothstep_dd(u):
    u = np.clip(u, 0.0, 1.0)
    return 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)


def _smoothstep_ddd(u):
    u = np.clip(u, 0.0, 1.0)
    return 60.0 * (1.0 - 6.0 * u + 6.0 * u * u)


_U = np.linspace(0.0, 1.0, TRANSITION_SAMPLES)
# h(u), |h'(u)|, |h''(u)|, |h'''(u)| on the samples of a transition
_H, _H1, _H2, _H3 = (_smoothstep(_U), np.abs(_smoothstep_d(_U)), np.abs(_smoothstep_dd(_U)),
                     np.abs(_smoothstep_ddd(_U)))
#: Newton steps on 1/T of the jerk bound of a transition (quadratic convergence from a bound within 3x)
JERK_NEWTON_STEPS = 12


class ParkingReference:
    """Periodic reference about a goal pose.

    Parameters
    ----------
    goal : (x [m], y [m], theta [rad])
    amplitude : float [m] half-stroke of the oscillation, > 0
    period : float [s] of one oscillation, > 0
    shrink : bool
        Whether :meth:`update` lowers the amplitude as the tracking error falls.
    limits : Limits, default :data:`PARK_LIMITS`; the oscillation must fit within STEADY_FRACTION of them
    shrink_gain : float [-] target amplitude = shrink_gain * error
    min_amplitude : float [m] floor of the shrunk amplitude (the reference keeps moving)
    """

    kind = "park"
    duration = math.inf

    def __init__(
        self,
        goal,
        amplitude: float,
        period: float,
        shrink: bool = False,
        limits: Limits | None = None,
        shrink_gain: float = 1.0,
        min_amplitude: float | None = None,
        _transitions: list[tuple[float, float, float, float]] | None = None,
    ) -> None:
        try:
            gx, gy, gth = (float(v) for v in goal)
        except (TypeError, ValueError) as exc:
            raise InvalidInput(f"goal must be x,y,theta, got {goal!r}", field="goal") from exc
        if not all(math.isfinite(v) for v in (gx, gy, gth)):
            raise InvalidInput("goal must be finite", field="goal")
        for name, val in (("amplitude", amplitude), ("period", period), ("shrink_gain", shrink_gain)):
            if (
                isinstance(val, bool)
                or not isinstance(val, int | float)
                or not math.isfinite(val)
                or val <= 0
            ):
                raise InvalidInput(f"{name} must be finite and > 0, got {val!r}", field=name)
        self.goal = (gx, gy, wrap_angle(gth))
        self.amplitude = float(amplitude)  # [m]
        self.period = float(period)  # [s]
        self.shrink = bool(shrink)
        self.limits = limits or PARK_LIMITS
        self.shrink_gain = float(shrink_gain)
        self.min_amplitude = 0.1 * self.amplitude if min_amplitude is None else float(min_amplitude)
        if not (0.0 < self.min_amplitude <= self.amplitude):
            raise InvalidInput("min_amplitude must be in (0, amplitude]", field="min_amplitude")
        w = 2.0 * math.pi / self.period
        self._w = w
        v_peak, a_peak = self.amplitude * w, self.amplitude * w * w
        if v_peak > STEADY_FRACTION * self.limits.v_max or a_peak > STEADY_FRACTION * self.limits.a_max:
            raise InvalidInput(
                f"parking oscillation too fast: peak v {v_peak:.3g} m/s, a {a_peak:.3g} m/s^2 exceed "
                f"{STEADY_FRACTION:g} x (v_max {self.limits.v_max:g}, a_max {self.limits.a_max:g}); "
                "lower the amplitude or lengthen the period",
                field="amplitude",
            )
        # (t_start [s], duration [s], A_from [m], A_to [m]); the first ramps in from rest.
        if _transitions is None:
            _transitions = [(0.0, self.transition_time(0.0, self.amplitude), 0.0, self.amplitude)]
        self._tr = [tuple(float(v) for v in tr) for tr in _transitions]
        self._arrays()

    @classmethod
    def within_limits(
        cls, goal, limits: Limits | None = None, amplitude: float = 0.3, **kw
    ) -> ParkingReference:
        """A parking reference of the given amplitude with the shortest period the limits allow (default
        :data:`PARK_LIMITS`)."""
        limits = limits or PARK_LIMITS
        w = min(
            STEADY_FRACTION * limits.v_max / amplitude, math.sqrt(STEADY_FRACTION * limits.a_max / amplitude)
        )
        return cls(goal, amplitude, 2.0 * math.pi / w * (1.0 + 1e-9), limits=limits, **kw)

    def transition_time(self, a_from: float, a_to: float) -> float:
        """Shortest duration [s] of an amplitude change from ``a_from`` to ``a_to`` [m] (both within
        [0, amplitude]) that keeps |v_r| <= v_max, |a_r| <= a_max and |j_r| <= j_max (:meth:`_jerk_time`)
        at every instant (no change: one period).

        Along the change A(u) = a_from + delta h(u), A' = delta h'(u) / T and A'' = delta h''(u) / T^2
        (u = (t - t_start) / T, delta = a_to - a_from), and |v_r| <= A w + |A'|, |a_r| <= A w^2 + 2 |A'| w
        + |A''|.  Each bound gives, at each u, the least T that meets it (a linear, a quadratic, a cubic
        inequality in T); the change lasts the largest of them over :data:`TRANSITION_SAMPLES` values of u,
        times :data:`TRANSITION_MARGIN`.
        """
        delta = abs(float(a_to) - float(a_from))
        if delta == 0.0:
            return self.period
        w = self._w
        amp = float(a_from) + (float(a_to) - float(a_from)) * _H
        b_v = self.limits.v_max - amp * w  # [m/s] > 0: the steady oscillation keeps within STEADY_FRACTION
        b_a = self.limits.a_max - amp * w * w  # [m/s^2] > 0
        t_v = delta * _H1 / b_v
        # b_a T^2 - 2 w delta |h'| T - delta |h''| >= 0
        bq = 2.0 * w * delta * _H1
        t_a = (bq + np.sqrt(bq * bq + 4.0 * b_a * delta * _H2)) / (2.0 * b_a)
        return TRANSITION_MARGIN * max(float(np.max(t_v)), float(np.max(t_a)), self._jerk_time(amp, delta))

    def _jerk_time(self, amp: np.ndarray, delta: float) -> float:
        """[s] least duration of a change by ``delta`` [m] through the amplitudes ``amp`` (its samples, [m])
        with |j_r| <= |A'''| + 3 |A''| w + 3 |A'| w^2 + A w^3 <= j_max at each of them; 0 when the steady
        oscillation takes more than STEADY_FRACTION of j_max (the transitions would grow without bound as it
        nears j_max: the jerk is then left unbounded, v_max and a_max still hold).

        With x = 1/T the bound is c3 x^3 + c2 x^2 + c1 x <= b_j at each sample, convex and increasing in
        x > 0: Newton's steps from above (where one term alone reaches b_j) stay above the root and reach it
        in :data:`JERK_NEWTON_STEPS`."""
        w = self._w
        if self.amplitude * w**3 > STEADY_FRACTION * self.limits.j_max:
            return 0.0
        b_j = self.limits.j_max - amp * w**3  # [m/s^3] >= (1 - STEADY_FRACTION) j_max
        c1, c2, c3 = 3.0 * w * w * delta * _H1, 3.0 * w * delta * _H2, delta * _H3
        with np.errstate(divide="ignore"):  # a zero coefficient bounds nothing
            x = np.minimum(np.minimum(b_j / c1, np.sqrt(b_j / c2)), np.cbrt(b_j / c3))  # [1/s]
        for _ in range(JERK_NEWTON_STEPS):
            f = ((c3 * x + c2) * x + c1) * x - b_j
            x = x - f / ((3.0 * c3 * x + 2.0 * c2) * x + c1)
        return float(1.0 / np.min(x))

    def _arrays(self) -> None:
        tr = np.array(self._tr, dtype=float)
        self._ts = tr[:, 0]
        self._td = tr[:, 1]
        self._a0 = tr[:, 2]
        self._a1 = tr[:, 3]

    def _amplitude(self, t):
        k = np.clip(np.searchsorted(self._ts, t, side="right") - 1, 0, self._ts.shape[0] - 1)
        u = (t - self._ts[k]) / self._td[k]
        da = self._a1[k] - self._a0[k]
        amp = self._a0[k] + da * _smoothstep(u)
        d1 = da * _smoothstep_d(u) / self._td[k]
        d2 = da * _smoothstep_dd(u) / self._td[k] ** 2
        return amp, d1, d2

    def amplitude_at(self, t: float) -> float:
        """Current oscillation amplitude A(t) [m]."""
        return float(self._amplitude(np.array([max(0.0, float(t))]))[0][0])

    def sample(self, t) -> RefSample:
        """Reference state at time(s) ``t`` [s] (t < 0 is clipped to 0)."""
        tt = np.atleast_1d(np.asarray(t, dtype=float))
        if not np.all(np.isfinite(tt)):
            raise InvalidInput("sample times must be finite", field="t")
        tt = np.maximum(tt, 0.0)
        amp, d1, d2 = self._amplitude(tt)
        w = self._w
        sn, cs = np.sin(w * tt), np.cos(w * tt)
        s = amp * sn
        v = d1 * sn + amp * w * cs
        a = d2 * sn + 2.0 * d1 * w * cs - amp * w * w * sn
        gx, gy, gth = self.goal
        z = np.zeros_like(tt)
        return as_sample(t, [gx + s * math.cos(gth), gy + s * math.sin(gth), z + gth, v, z, a, z])

    def update(self, t: float, pose_error: float) -> float:
        """Lower the amplitude towards ``shrink_gain * pose_error`` (only with ``shrink=True``).

        Starts a new smooth transition at time ``t`` [s] when the previous one is over and the
        target is lower by more than the hysteresis.  Returns the amplitude reached at the end
        of the current transition [m].
        """
        if not self.shrink or not (math.isfinite(t) and math.isfinite(pose_error)):
            return float(self._a1[-1])
        t = max(0.0, float(t))
        last_end = self._ts[-1] + self._td[-1]
        current = float(self._a1[-1])
        target = min(current, max(self.min_amplitude, self.shrink_gain * abs(float(pose_error))))
        if t >= last_end and current - target > SHRINK_HYSTERESIS * self.amplitude:
            self._tr.append((t, self.transition_time(current, target), current, target))
            self._arrays()
        return float(self._a1[-1])

    def to_json(self, dt: float = DEFAULT_DT, horizon: float | None = None) -> dict:
        """JSON-ready dict; samples cover ``horizon`` [s] (default: ramp-in + 2 periods)."""
        last_end = float(self._ts[-1] + self._td[-1])
        horizon = last_end + 2.0 * self.period if horizon is None else float(horizon)
        return {
            "kind": self.kind,
            "duration": None,  # infinite (periodic)
            "goal": list(self.goal),
            "amplitude": self.amplitude,
            "period": self.period,
            "shrink": self.shrink,
            "shrink_gain": self.shrink_gain,
            "min_amplitude": self.min_amplitude,
            "limits": self.limits.to_dict(),
            "transitions": [list(tr) for tr in self._tr],
            "segments": [],
            "samples": samples_dict(self, sample_times(horizon, dt)),
        }

    @classmethod
    def from_json(cls, d: dict) -> ParkingReference:
        """Rebuild exactly (including past amplitude transitions) from :meth:`to_json` output."""
        try:
            return cls(
                d["goal"],
                d["amplitude"],
                d["period"],
                shrink=bool(d.get("shrink", False)),
                limits=Limits.from_dict(d.get("limits")),
                shrink_gain=d.get("shrink_gain", 1.0),
                min_amplitude=d.get("min_amplitude"),
                _transitions=d.get("transitions"),
            )
        except (KeyError, TypeError) as exc:
            raise InvalidInput(f"not a parking reference JSON: {exc}", field="kind") from exc
