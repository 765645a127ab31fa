"""A bank of reference windows: vectorised sampling of many carts' references in one call.

Each cart's reference (planned trajectory or parking reference) is an object with a vectorised
``sample(t)``; calling it once per cart per tick costs tens of microseconds each.  The bank keeps,
for every slot, a window of ``width`` samples spaced ``dt`` apart, filled by *one* vectorised
``sample`` call, and evaluates all slots at once by cubic Hermite interpolation with the exact
derivatives of the samples (x' = v cos theta, y' = v sin theta, theta' = omega, v' = a,
omega' = alpha).  With ``dt = 10 ms`` the interpolation error is below 1e-6 m on the planner's
trajectories (see the tests).  Headings are unwrapped inside a window and wrapped on output.
"""

from __future__ import annotations

import numpy as np

from control.kinematics import wrap_angle

__all__ = ["RefBank", "BANK_DT", "BANK_WIDTH"]

BANK_DT = 0.01  # [s] sample spacing of a window
BANK_WIDTH = 512  # [-] samples per window (5.12 s at BANK_DT)
#: window refills started ahead of need per call of :meth:`RefBank.ensure` (the rest wait or are urgent)
BANK_REFILL_PER_TICK = 8
#: [s] refill a window this long before its end
BANK_REFILL_LEAD = 1.0
_FIELDS = ("x", "y", "theta", "v", "omega", "a", "alpha")


class RefBank:
    """Windows of reference samples for ``capacity`` slots (grown on demand).

    Parameters
    ----------
    capacity : int
        Initial number of slots.
    dt : float
        Sample spacing [s].
    width : int
        Samples per window (>= 4).
    """

    def __init__(self, capacity: int = 16, dt: float = BANK_DT, width: int = BANK_WIDTH):
        if width < 4 or not dt > 0:
            raise ValueError("width must be >= 4 and dt > 0")
        self.dt = float(dt)
        self.width = int(width)
        self._offsets = np.arange(self.width) * self.dt
        self.data = np.zeros((len(_FIELDS), capacity, self.width))  # [field, slot, sample]
        self.t_start = np.full(capacity, np.inf)  # [s] reference time of sample 0 (inf: empty)
        self.fills = 0  # [-] number of window fills since creation

    @property
    def capacity(self) -> int:
        return self.t_start.size

    def grow(self, capacity: int) -> None:
        """Make room for at least ``capacity`` slots."""
        if capacity <= self.capacity:
            return
        data = np.zeros((len(_FIELDS), capacity, self.width))
        data[:, : self.capacity] = self.data
        t_start = np.full(capacity, np.inf)
        t_start[: self.capacity] = self.t_start
        self.data, self.t_start = data, t_start

    def clear(self, slot: int) -> None:
        """Forget slot ``slot``'s window."""
        self.t_start[slot] = np.inf

    @property
    def offsets(self) -> np.ndarray:
        """Sample times of a window relative to its start [s], shape (width,)."""
        return self._offsets

    def fill(self, slot: int, ref, t_from: float) -> None:
        """Fill slot ``slot`` with ``ref.sample`` over ``[t_from, t_from + (width-1) dt]``."""
        self.load(slot, t_from, ref.sample(t_from + self._offsets))

    def load(self, slot: int, t_from: float, s) -> None:
        """Store samples ``s`` (a RefSample at ``t_from + offsets``) as slot ``slot``'s window."""
        for k, name in enumerate(_FIELDS):
            self.data[k, slot] = np.asarray(getattr(s, name), dtype=float)
        self.data[2, slot] = np.unwrap(self.data[2, slot])
        self.t_start[slot] = t_from
        self.fills += 1

    def ensure(self, slots: np.ndarray, t: np.ndarray, goals) -> None:
        """Make the window of each slot of ``slots`` cover its reference time ``t`` [s] (shape (M,)).

        ``goals[slot]`` is the slot's :class:`tracker.goals.Goal`: its ``ref`` is sampled, and its first
        ``window`` (sampled when the goal arrived) used once.  Besides, up to
        :data:`BANK_REFILL_PER_TICK` windows ending within :data:`BANK_REFILL_LEAD` are refilled ahead
        of need (spreads the work of many carts over the ticks).
        """
        covered = self.covers(slots, t)
        span = (self.width - 1) * self.dt
        for i, ti in zip(slots[~covered].tolist(), t[~covered].tolist(), strict=True):
            goal = goals[i]
            if goal.window is not None:  # the first window, sampled when the goal arrived
                self.load(i, *goal.window)
                goal.window = None
                if self.t_start[i] <= ti <= self.t_start[i] + span:
                    continue
            self.fill(i, goal.ref, ti - self.dt)
        soon = np.flatnonzero(covered & (t > self.end(slots) - BANK_REFILL_LEAD))
        for j in soon[:BANK_REFILL_PER_TICK].tolist():
            self.fill(int(slots[j]), goals[int(slots[j])].ref, float(t[j]) - self.dt)

    def end(self, slots: np.ndarray) -> np.ndarray:
        """Reference time [s] of the last interpolable instant of each slot's window."""
        return self.t_start[slots] + (self.width - 1) * self.dt

    def covers(self, slots: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Boolean mask: the window of each slot contains time ``t`` [s]."""
        return (t >= self.t_start[slots]) & (t <= self.end(slots))

    def sample(self, slots: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """Interpolate every slot of ``slots`` at its reference time ``t`` (same shape (M,)).

        The caller makes sure that the windows cover ``t`` (:meth:`covers`); outside, the value
        is extrapolated from the nearest interval.

        Returns
        -------
        x, y, theta, v, omega, a, alpha : ndarray, shape (M,)
            [m, m, rad (wrapped), m/s, rad/s, m/s^2, rad/s^2]
        """
        h = self.dt
        rel = (t - self.t_start[slots]) / h
        k = np.clip(np.floor(rel).astype(np.intp), 0, self.width - 2)
        u = rel - k
        u2, u3 = u * u, u * u * u
        h00 = 2 * u3 - 3 * u2 + 1
        h10 = (u3 - 2 * u2 + u) * h
        h01 = -2 * u3 + 3 * u2
        h11 = (u3 - u2) * h
        d = self.data
        p0 = d[:, slots, k]  # (7, M)
        p1 = d[:, slots, k + 1]
        x0, y0, th0, v0, w0, a0, al0 = p0
        x1, y1, th1, v1, w1, a1, al1 = p1

        def herm(q0, q1, m0, m1):
            return h00 * q0 + h10 * m0 + h01 * q1 + h11 * m1

        x = herm(x0, x1, v0 * np.cos(th0), v1 * np.cos(th1))
        y = herm(y0, y1, v0 * np.sin(th0), v1 * np.sin(th1))
        th = herm(th0, th1, w0, w1)
        v = herm(v0, v1, a0, a1)
        w = herm(w0, w1, al0, al1)
        a = a0 + (a1 - a0) * u
        al = al0 + (al1 - al0) * u
        return x, y, wrap_angle(th), v, w, a, al
