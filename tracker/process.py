"""The fixed-rate tracker: one process drives many carts over Zenoh.

:class:`TrackerCore` is the pure, vectorised controller (numpy arrays of shape (N,), one slot per
robot; no Zenoh).  :class:`TrackerNode` wires it to Zenoh: pose and reference subscribers,
per-robot command/telemetry/status publishers, a liveliness token and the stats key, and runs the
core in a :class:`wire.loop.FixedRateLoop`.

Every tick, for the active carts at once:

1. goals and cancels received since the last tick are applied (preempting the current goal);
2. carts whose newest pose is older than ``pose_timeout`` get a zero command and their goal fails
   with ``POSE_STALE``;
3. each pose is predicted to *now* with its own (v, omega) (exact arc, at most ``pose_timeout``);
4. references are sampled at ``time.time() - t0`` (:class:`tracker.refbank.RefBank`), the errors
   computed and each group of carts sharing a law evaluated in one call (eq28 by default, eq14 for
   point goals, any law of :mod:`control.laws` per goal);
5. limits: |v| <= v_max and |omega| <= omega_max (one common factor), the wheel-speed saturation
   (both keep the curvature), then |v_dot| <= a_max and |omega_dot| <= alpha_max as one step
   toward the new command;
6. non-finite commands are zeroed and their goal fails with ``NUMERIC_ERROR``;
7. goal logic: end of path -> succeeded or parking; parking/point within tolerance -> succeeded;
   no progress -> ``NO_PROGRESS`` (rule in :class:`TrackerParams`).

After a goal ends the cart receives zero commands for ``stop_hold`` seconds, then nothing.  A
cancel brings the cart to rest within the acceleration limits (smooth stop), then holds zero.
"""

from __future__ import annotations

import enum
import fnmatch
import json
import logging
import math
import os
import queue
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from control import catalogue, laws
from control import kinematics as kin
from tracker.refbank import RefBank
from wire.loop import FixedRateLoop
from wire.protocol import (
    DEFAULT_PARK,
    Cancel,
    GoalState,
    Keys,
    Mode,
    ProtocolError,
    Reason,
    Reference,
    Status,
    TrackerStats,
    decode_reference_message,
    validate_robot_id,
)

__all__ = ["TrackerParams", "TrackerCore", "TrackerNode", "Goal", "Phase", "default_tracker_id"]

log = logging.getLogger("refcart.tracker")

DEFAULT_TRACKING_LAW = {"name": "eq28", "gains": {"g1": 1.0, "g2": 20.0, "g3": 2.0}}
#: parking: target amplitude = PARK_SHRINK_GAIN * error, never below PARK_MIN_AMPLITUDE [m]
PARK_SHRINK_GAIN = 5.0
PARK_MIN_AMPLITUDE = 0.03
DEFAULT_POINT_LAW = {"name": "eq14", "gains": {"k1": 1.0, "k2": 5.0}}
#: below these [m/s], [rad/s] a smooth stop is over
STOP_V_EPS = 1e-3
STOP_OMEGA_EPS = 1e-3
#: parking-reference window refills started ahead of need per tick (the rest wait or are urgent)
BANK_REFILL_PER_TICK = 8
#: a tick longer than this many periods is logged with its breakdown
SLOW_TICK_PERIODS = 5
#: poses buffered between two ticks (the oldest are dropped beyond)
POSE_RING_CAPACITY = 65536
#: [s] period of the parking-amplitude update of each cart
PARK_UPDATE_PERIOD = 0.5
#: refill a window this long [s] before its end
BANK_REFILL_LEAD = 1.0


def default_tracker_id() -> str:
    """``tracker-<host>-<pid>`` with the host name reduced to protocol id characters."""
    host = "".join(c if c.isalnum() or c in "_.-" else "-" for c in socket.gethostname())[:24] or "host"
    return f"tracker-{host}-{os.getpid()}"


@dataclass(frozen=True)
class TrackerParams:
    """Tracker configuration.

    No-progress rule: the goal error g = |M - goal| + half_axle * |wrap(theta - theta_goal)| [m]
    (for point goals g = |N - O|) is remembered at its best; every improvement by more than
    ``progress_eps`` restarts a timer, and so does every tick of the path phase in which the
    position tracking error stays below ``max_tracking_error`` (the reference moving on counts as
    progress).  The goal fails with NO_PROGRESS when the timer exceeds ``no_progress_timeout``.
    """

    tracker_id: str = field(default_factory=default_tracker_id)
    rate: float = 50.0  # [Hz] control rate
    pose_timeout: float = 0.2  # [s] newest pose older than this -> zero command, POSE_STALE
    telemetry_rate: float = 10.0  # [Hz] telemetry of carts with a goal
    idle_telemetry_rate: float = 1.0  # [Hz] telemetry of idle carts
    stats_period: float = 1.0  # [s] stats key publication period
    v_max: float = 1.0  # [m/s]
    omega_max: float = 2.0  # [rad/s]
    a_max: float = 1.5  # [m/s^2] |v_dot| bound
    alpha_max: float = 6.0  # [rad/s^2] |omega_dot| bound
    wheel_radius: float = 0.05  # [m] r
    half_axle: float = 0.2  # [m] R
    max_wheel_speed: float = 25.0  # [rad/s]
    stop_hold: float = 1.0  # [s] zero commands after a goal ends
    no_progress_timeout: float = 30.0  # [s]
    progress_eps: float = 0.002  # [m]
    max_tracking_error: float = 1.0  # [m]
    predict: bool = True  # predict the pose to now with its (v, omega)
    tracking_law: dict = field(default_factory=lambda: dict(DEFAULT_TRACKING_LAW))
    point_law: dict = field(default_factory=lambda: dict(DEFAULT_POINT_LAW))
    park_amplitude: float = DEFAULT_PARK["amplitude"]  # [m] default parking amplitude
    robots: tuple[str, ...] = ("*",)  # fnmatch patterns of the robots this tracker drives

    def __post_init__(self) -> None:
        validate_robot_id(self.tracker_id, "tracker")
        for name in ("rate", "pose_timeout", "telemetry_rate", "idle_telemetry_rate", "stats_period", "v_max",
                     "omega_max", "a_max", "alpha_max", "wheel_radius", "half_axle", "max_wheel_speed",
                     "no_progress_timeout", "progress_eps", "max_tracking_error", "park_amplitude"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be a positive finite number, got {v!r}")
        if not (self.stop_hold >= 0 and math.isfinite(self.stop_hold)):
            raise ValueError(f"stop_hold must be >= 0, got {self.stop_hold!r}")
        for spec, kind in ((self.tracking_law, laws.LawKind.TRACKING), (self.point_law, laws.LawKind.POINT)):
            law = catalogue.make_law(spec)  # at the law's own default d (the catalogue's)
            if law.kind != kind:
                raise ValueError(f"law {spec.get('name')!r} is not a {kind.name.lower()} law")


class Phase(enum.IntEnum):
    """What a slot is doing this tick."""

    IDLE = 0  # no command sent
    TRACK = 1  # path: following the planned trajectory
    PARK = 2  # parking reference around the goal
    POINT = 3  # eq14-type stabilisation of N
    STOPPING = 4  # smooth stop after cancel (rate-limited to zero)
    HOLD = 5  # zero commands until hold_until


ACTIVE_PHASES = (Phase.TRACK, Phase.PARK, Phase.POINT)
_ACTIVE_CODES = np.array([int(p) for p in ACTIVE_PHASES], dtype=np.int8)
_PARK = int(Phase.PARK)
_TRACK = int(Phase.TRACK)
_POINT = int(Phase.POINT)
_ACTIVE_SET = frozenset(int(p) for p in ACTIVE_PHASES)


@dataclass
class Goal:
    """One accepted goal (owned by the loop thread once applied)."""

    goal_id: str
    robot: str
    mode: Mode
    t0: float  # [s] UNIX stamp of reference time 0
    goal: tuple[float, float, float]  # [m, m, rad]
    tolerance: tuple[float, float]  # [m, rad]
    law: Any  # control.laws.Law
    law_id: int
    d: float  # [m]
    ref: Any = None  # planner reference (trajectory or parking), None for point
    park: dict = field(default_factory=dict)  # parking parameters for the parking phase
    duration: float = math.inf  # [s]
    length: float = 0.0  # [m] path length
    s_t: np.ndarray | None = None  # [s] times of the arc-length table
    s_s: np.ndarray | None = None  # [m] arc length travelled at s_t
    amplitude: float | None = None  # [m] last parking amplitude (window refilled when it changes)
    window: tuple[float, Any] | None = None  # first reference window (t_from [s], RefSample), see RefBank


@dataclass
class Event:
    """A status transition produced by a tick."""

    robot: str
    goal_id: str | None
    state: GoalState
    reason: str | None = None
    detail: str | None = None


class TrackerCore:
    """The vectorised controller of many carts (no I/O).

    Thread model: :meth:`set_pose` and :meth:`submit` may be called from any thread; :meth:`tick`
    from one thread (the loop).
    """

    def __init__(self, params: TrackerParams | None = None,
                 reference_from_json: Callable[[dict], Any] | None = None,
                 parking_factory: Callable[..., Any] | None = None):
        self.p = params or TrackerParams()
        if reference_from_json is None or parking_factory is None:
            from planner.parking import ParkingReference
            from planner.trajectory import reference_from_json as rfj

            reference_from_json = reference_from_json or rfj
            parking_factory = parking_factory or ParkingReference.within_limits
        self._ref_from_json = reference_from_json
        self._parking = parking_factory
        self.index: dict[str, int] = {}
        self.robots: list[str] = []
        self._lock = threading.Lock()
        self._fresh: dict[int, tuple[float, float, float, float, float, float]] = {}
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._laws: dict[tuple, tuple[int, Any]] = {}
        self._law_by_id: list[Any] = []
        self.bank = RefBank(16)
        self._alloc(16)
        self.goals: list[Goal | None] = [None] * 16
        self.goal_json: list[str] = ["null"] * 16  # JSON of each slot's goal id (commands)
        self.ticks = 0

    # ------------------------------------------------------------------------------- slots
    def _alloc(self, cap: int) -> None:
        def grow(a: np.ndarray | None, fill: float, dtype=float) -> np.ndarray:
            out = np.full(cap, fill, dtype=dtype)
            if a is not None:
                out[: a.size] = a
            return out

        g = getattr
        # newest pose (written by set_pose under the lock)
        self.px = grow(g(self, "px", None), 0.0)  # [m]
        self.py = grow(g(self, "py", None), 0.0)  # [m]
        self.pth = grow(g(self, "pth", None), 0.0)  # [rad]
        self.pv = grow(g(self, "pv", None), 0.0)  # [m/s]
        self.pw = grow(g(self, "pw", None), 0.0)  # [rad/s]
        self.pt = grow(g(self, "pt", None), -math.inf)  # [s] UNIX stamp
        # loop state
        self.phase = grow(g(self, "phase", None), Phase.IDLE, np.int8)
        self.law_id = grow(g(self, "law_id", None), -1, np.int32)
        self.d = grow(g(self, "d", None), 0.0)  # [m]
        self.cmd_v = grow(g(self, "cmd_v", None), 0.0)  # [m/s] last command
        self.cmd_w = grow(g(self, "cmd_w", None), 0.0)  # [rad/s]
        self.seq = grow(g(self, "seq", None), 0, np.int64)
        self.accepted_at = grow(g(self, "accepted_at", None), -math.inf)  # [s] UNIX
        self.hold_until = grow(g(self, "hold_until", None), -math.inf)  # [s] UNIX
        self.best_g = grow(g(self, "best_g", None), math.inf)  # [m]
        self.progress_at = grow(g(self, "progress_at", None), -math.inf)  # [s] UNIX
        self.ref_t0 = grow(g(self, "ref_t0", None), 0.0)  # [s] UNIX stamp of reference time 0
        self.goal_x = grow(g(self, "goal_x", None), 0.0)  # [m] goal of the active goal
        self.goal_y = grow(g(self, "goal_y", None), 0.0)  # [m]
        self.goal_th = grow(g(self, "goal_th", None), 0.0)  # [rad]
        self.tol_xy = grow(g(self, "tol_xy", None), 0.0)  # [m]
        self.tol_th = grow(g(self, "tol_th", None), 0.0)  # [rad]
        self.dur = grow(g(self, "dur", None), math.inf)  # [s] duration of the reference
        self.g0 = grow(g(self, "g0", None), math.nan)  # [m] goal error at start
        # last tick's values (telemetry)
        self.ref_pose = grow(g(self, "ref_pose", None), math.nan)  # x_r only; y, theta below
        self.ref_y = grow(g(self, "ref_y", None), math.nan)
        self.ref_th = grow(g(self, "ref_th", None), math.nan)
        self.err_x = grow(g(self, "err_x", None), math.nan)
        self.err_y = grow(g(self, "err_y", None), math.nan)
        self.err_th = grow(g(self, "err_th", None), math.nan)
        self.bank.grow(cap)
        if hasattr(self, "goals"):
            self.goals.extend([None] * (cap - len(self.goals)))
            self.goal_json.extend(["null"] * (cap - len(self.goal_json)))

    def slot(self, robot: str) -> int:
        """Slot index of ``robot`` (created on first use)."""
        i = self.index.get(robot)
        if i is not None:
            return i
        with self._lock:
            i = self.index.get(robot)
            if i is None:
                i = len(self.robots)
                if i >= self.px.size:
                    self._alloc(2 * self.px.size)
                self.robots.append(robot)
                self.index[robot] = i
        return i

    def handles(self, robot: str) -> bool:
        """Whether ``robot`` matches the tracker's robot patterns."""
        return any(fnmatch.fnmatchcase(robot, pat) for pat in self.p.robots)

    # ------------------------------------------------------------------------------- inputs
    def set_pose(self, robot: str, t: float, x: float, y: float, theta: float, v: float,
                 omega: float) -> None:
        """Store the newest pose of ``robot`` (merged into the arrays at the next tick; a stamp older
        than the stored one is ignored)."""
        i = self.index.get(robot)
        if i is None:
            i = self.slot(robot)
        with self._lock:
            prev = self._fresh.get(i)
            if prev is None or t >= prev[0]:
                self._fresh[i] = (t, x, y, theta, v, omega)

    def _merge_poses(self) -> None:
        with self._lock:
            fresh, self._fresh = self._fresh, {}
        if not fresh:
            return
        idx = np.fromiter(fresh.keys(), dtype=np.intp, count=len(fresh))
        vals = np.array(list(fresh.values()), dtype=float).reshape(-1, 6)
        newer = vals[:, 0] >= self.pt[idx]
        idx, vals = idx[newer], vals[newer]
        self.pt[idx], self.px[idx], self.py[idx] = vals[:, 0], vals[:, 1], vals[:, 2]
        self.pth[idx], self.pv[idx], self.pw[idx] = vals[:, 3], vals[:, 4], vals[:, 5]

    def submit(self, robot: str, msg: Reference | Cancel | Exception, goal_id: str | None = None) -> None:
        """Queue a decoded reference message (or the error it raised) for the next tick.

        A :class:`Reference` is turned into a :class:`Goal` here (planner reference rebuilt, law
        validated), so that the tick only swaps it in.
        """
        if isinstance(msg, Reference):
            try:
                item: Any = self._make_goal(robot, msg)
            except (ProtocolError, ValueError, TypeError, KeyError) as exc:
                item = Event(robot, msg.goal_id, GoalState.FAILED, Reason.INVALID_REFERENCE.value, str(exc))
        elif isinstance(msg, Cancel):
            item = msg
        else:
            item = Event(robot, goal_id, GoalState.FAILED, Reason.INVALID_REFERENCE.value, str(msg))
        self._inbox.put((robot, item))

    def _law(self, spec: dict, d: float) -> tuple[int, Any]:
        key = (spec["name"], json.dumps(spec.get("gains") or {}, sort_keys=True), float(d))
        hit = self._laws.get(key)
        if hit is None:
            law = catalogue.make_law({"name": spec["name"], "gains": spec.get("gains") or {}}, d)
            with self._lock:
                hit = self._laws.setdefault(key, (len(self._law_by_id), law))
                if hit[1] is law:
                    self._law_by_id.append(law)
        return hit

    def _make_goal(self, robot: str, ref: Reference) -> Goal:
        if ref.robot != robot:
            raise ProtocolError("robot", f"message for {ref.robot!r} published on the key of {robot!r}")
        mode = Mode(ref.mode)
        spec = ref.law or (self.p.point_law if mode == Mode.POINT else self.p.tracking_law)
        want = laws.LawKind.POINT if mode == Mode.POINT else laws.LawKind.TRACKING
        name = spec.get("name") if isinstance(spec, dict) else None
        d = ref.d if ref.d is not None else catalogue.default_d(name)
        law_id, law = self._law(spec, d)
        if law.kind != want:
            raise ProtocolError("law.name", f"{spec['name']!r} is a {law.kind.name.lower()} law; mode "
                                            f"{mode.value!r} needs a {want.name.lower()} law")
        park = {**DEFAULT_PARK, "amplitude": self.p.park_amplitude, **(ref.park or {})}
        goal = Goal(goal_id=ref.goal_id, robot=robot, mode=mode, t0=ref.t0,
                    goal=(ref.goal[0], ref.goal[1], float(kin.wrap_angle(ref.goal[2]))),
                    tolerance=ref.tolerance, law=law, law_id=law_id, d=d, park=park)
        if mode == Mode.PATH:
            goal.ref = self._ref_from_json(ref.trajectory)
            goal.duration = float(goal.ref.duration)
            if not math.isfinite(goal.duration) or goal.duration < 0:
                raise ProtocolError("trajectory", "a path trajectory needs a finite duration")
            goal.length = float(getattr(goal.ref, "length", 0.0))
            n = int(min(2000, max(2, goal.duration / 0.02)))
            ts = np.linspace(0.0, goal.duration, n)
            vs = np.abs(np.asarray(goal.ref.sample(ts).v, dtype=float))
            goal.s_t = ts
            goal.s_s = np.concatenate([[0.0], np.cumsum(0.5 * (vs[1:] + vs[:-1]) * np.diff(ts))])
            goal.length = float(goal.s_s[-1]) if goal.length <= 0 else goal.length
        elif mode == Mode.PARK:
            goal.ref = self._ref_from_json(ref.trajectory) if ref.trajectory else self._parking_ref(goal)
        if goal.ref is not None:  # sample the first window here, off the loop thread
            bank = self.bank
            back = (hash(goal.goal_id) % 1000) / 1000.0 * 0.5 * (bank.width - 1) * bank.dt
            t_from = max(time.time() - goal.t0, 0.0) - 5 * bank.dt - back
            goal.window = (t_from, goal.ref.sample(t_from + bank.offsets))
        return goal

    def _parking_ref(self, goal: Goal):
        park = goal.park
        if park.get("period") is None:
            return self._parking(goal.goal, amplitude=park["amplitude"], shrink=bool(park["shrink"]),
                                 shrink_gain=PARK_SHRINK_GAIN,
                                 min_amplitude=min(PARK_MIN_AMPLITUDE, park["amplitude"]))
        from planner.parking import ParkingReference

        return ParkingReference(goal.goal, park["amplitude"], park["period"], shrink=bool(park["shrink"]),
                                shrink_gain=PARK_SHRINK_GAIN,
                                min_amplitude=min(PARK_MIN_AMPLITUDE, park["amplitude"]))

    # ---------------------------------------------------------------------------------- tick
    def tick(self, now: float | None = None) -> tuple[np.ndarray, list[Event]]:
        """Compute one control step at UNIX time ``now``.

        Returns
        -------
        send : ndarray of int, shape (M,)
            Slots to which a command must be sent this tick (``cmd_v``/``cmd_w`` hold it).
        events : list of Event
            Goal state changes, in order.
        """
        now = time.time() if now is None else now
        p = self.p
        dt = 1.0 / p.rate
        events: list[Event] = []
        self._apply_inbox(now, events)
        self._merge_poses()
        n = len(self.robots)
        x, y, th = self.px[:n].copy(), self.py[:n].copy(), self.pth[:n].copy()
        pv, pw, pt = self.pv[:n].copy(), self.pw[:n].copy(), self.pt[:n].copy()
        phase = self.phase[:n]
        # HOLD ends -> IDLE
        done_hold = (phase == Phase.HOLD) & (now >= self.hold_until[:n])
        phase[done_hold] = Phase.IDLE
        active = np.isin(phase, ACTIVE_PHASES)
        v_new = np.zeros(n)
        w_new = np.zeros(n)
        # pose staleness (grace from acceptance for the first pose)
        age = now - np.maximum(pt, self.accepted_at[:n])
        stale = active & ~(age <= p.pose_timeout)
        for i in np.flatnonzero(stale):
            self._finish(i, now, events, GoalState.FAILED, Reason.POSE_STALE.value,
                         f"no pose newer than {p.pose_timeout:g} s (newest {now - pt[i]:.3f} s old)"
                         if math.isfinite(pt[i]) else "no pose received")
        if np.any(stale):
            self.cmd_v[:n][stale] = 0.0  # immediate zero, not rate-limited: the pose is unknown
            self.cmd_w[:n][stale] = 0.0
        active &= ~stale
        active &= np.isfinite(pt)  # no pose yet (within the grace): nothing to control, nothing sent
        # pose predicted to now
        if p.predict:
            lag = np.clip(now - pt, 0.0, p.pose_timeout)
            ok = active & np.isfinite(pt)
            if np.any(ok):
                x[ok], y[ok], th[ok] = kin.integrate_exact(x[ok], y[ok], th[ok], pv[ok], pw[ok], lag[ok])
        self._control(now, active, phase, x, y, th, v_new, w_new, events)
        # smooth stop targets zero
        stopping = phase == Phase.STOPPING
        hold = phase == Phase.HOLD
        # limits
        ctrl = active | stopping
        send = np.flatnonzero(ctrl | hold | stale)
        if np.any(ctrl):
            v, w = self._limit(v_new[ctrl], w_new[ctrl], self.cmd_v[:n][ctrl], self.cmd_w[:n][ctrl], dt)
            bad = ~(np.isfinite(v) & np.isfinite(w))
            if np.any(bad):
                idx = np.flatnonzero(ctrl)[bad]
                for i in idx:
                    if self.phase[i] in ACTIVE_PHASES:
                        self._finish(i, now, events, GoalState.FAILED, Reason.NUMERIC_ERROR.value,
                                     "non-finite command computed (zeroed)")
                v[bad] = 0.0
                w[bad] = 0.0
            self.cmd_v[:n][ctrl] = v
            self.cmd_w[:n][ctrl] = w
        if np.any(stopping):
            s_idx = np.flatnonzero(stopping)
            rest = (np.abs(self.cmd_v[s_idx]) < STOP_V_EPS) & (np.abs(self.cmd_w[s_idx]) < STOP_OMEGA_EPS)
            for i in s_idx[rest]:
                self.phase[i] = Phase.HOLD
                self.hold_until[i] = now + p.stop_hold
                self.cmd_v[i] = 0.0
                self.cmd_w[i] = 0.0
        if np.any(hold):
            self.cmd_v[:n][hold] = 0.0
            self.cmd_w[:n][hold] = 0.0
        self.seq[send] += 1
        self.ticks += 1
        return send, events

    def _limit(self, v, w, v_prev, w_prev, dt):
        """|v| <= v_max and |omega| <= omega_max by one common factor, then the wheel saturation
        (both keep the curvature), then the rate limits as a step along the segment from the
        previous command: the result is a convex combination of two admissible commands, so every
        bound holds at once (given an admissible previous command)."""
        p = self.p
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.minimum(1.0, np.minimum(p.v_max / np.abs(v), p.omega_max / np.abs(w)))
        s = np.where(np.isfinite(s), s, 1.0)
        v, w = kin.saturate_wheels(v * s, w * s, p.wheel_radius, p.half_axle, p.max_wheel_speed)
        dv, dw = v - v_prev, w - w_prev
        with np.errstate(divide="ignore", invalid="ignore"):
            k = np.minimum(1.0, np.minimum(p.a_max * dt / np.abs(dv), p.alpha_max * dt / np.abs(dw)))
        k = np.where(np.isnan(k), 1.0, k)
        return v_prev + k * dv, w_prev + k * dw

    def _control(self, now, active, phase, x, y, th, v_new, w_new, events) -> None:
        p = self.p
        tracking = active & ((phase == Phase.TRACK) | (phase == Phase.PARK))
        idx = np.flatnonzero(tracking)
        if idx.size:
            t_ref = now - self.ref_t0[idx]
            self._ensure_windows(idx, t_ref)
            xr, yr, thr, vr, wr, _, _ = self.bank.sample(idx, t_ref)
            d = self.d[idx]
            ex, ey, eth = kin.tracking_error(x[idx], y[idx], th[idx], xr, yr, thr, d)
            self.ref_pose[idx], self.ref_y[idx], self.ref_th[idx] = xr, yr, thr
            self.err_x[idx], self.err_y[idx], self.err_th[idx] = ex, ey, eth
            self._eval_laws(idx, ex, ey, eth, vr, wr, v_new, w_new, now, events)
        pidx = np.flatnonzero(active & (phase == Phase.POINT))
        if pidx.size:
            gx, gy = self.goal_x[pidx], self.goal_y[pidx]
            ex, ey = kin.point_error(x[pidx], y[pidx], th[pidx], gx, gy, self.d[pidx])
            self.ref_pose[pidx], self.ref_y[pidx], self.ref_th[pidx] = gx, gy, np.nan
            self.err_x[pidx], self.err_y[pidx], self.err_th[pidx] = ex, ey, np.nan
            z = np.zeros(pidx.size)
            self._eval_laws(pidx, ex, ey, z, z, z, v_new, w_new, now, events)
        # goal logic, vectorised; Python only for the carts that change state
        aidx = np.flatnonzero(active & np.isin(phase, ACTIVE_PHASES))
        if aidx.size == 0:
            return
        ph = phase[aidx]
        gxa, gya, gtha = self.goal_x[aidx], self.goal_y[aidx], self.goal_th[aidx]
        tol_xy, tol_th = self.tol_xy[aidx], self.tol_th[aidx]
        xa, ya, tha = x[aidx], y[aidx], th[aidx]
        pos_err = np.hypot(gxa - xa, gya - ya)
        head_err = np.abs(kin.wrap_angle(tha - gtha))
        is_point = ph == Phase.POINT
        if np.any(is_point):
            pos_err = np.where(is_point, np.hypot(self.err_x[aidx], self.err_y[aidx]), pos_err)
            head_err = np.where(is_point, 0.0, head_err)
        g = pos_err + p.half_axle * head_err
        g0 = self.g0[aidx]
        self.g0[aidx] = np.where(np.isnan(g0), g, g0)
        track = ph == Phase.TRACK
        # within tolerance, and slow enough to stop inside half the position tolerance at a_max
        # (the error allows for one more tick of motion before the zero command takes effect)
        v_abs = np.abs(self.cmd_v[aidx])
        slow = v_abs <= np.sqrt(p.a_max * tol_xy)
        within = (pos_err + v_abs / p.rate <= tol_xy) & (head_err <= tol_th) & (slow | track)
        # progress bookkeeping
        best = self.best_g[aidx]
        improved = g < best - p.progress_eps
        self.best_g[aidx] = np.where(improved, g, best)
        t_ref = now - self.ref_t0[aidx]
        path_over = track & (t_ref >= self.dur[aidx])
        e_pos = np.hypot(self.err_x[aidx], self.err_y[aidx])
        prog = improved | (track & ~path_over & (e_pos < p.max_tracking_error))
        self.progress_at[aidx[prog]] = now
        stuck = (now - self.progress_at[aidx]) > p.no_progress_timeout
        done = within & ~track
        change = np.flatnonzero(path_over | done | stuck)
        for j in change.tolist():
            i = int(aidx[j])
            if path_over[j]:
                if within[j]:
                    self._finish(i, now, events, GoalState.SUCCEEDED, None,
                                 f"end of path within tolerance ({pos_err[j]:.4f} m, {head_err[j]:.4f} rad)")
                    v_new[i] = w_new[i] = 0.0
                else:
                    self._start_parking(i, now, events,
                                        f"end of path: error {pos_err[j]:.4f} m, {head_err[j]:.4f} rad")
            elif done[j]:
                self._finish(i, now, events, GoalState.SUCCEEDED, None,
                             f"within tolerance ({pos_err[j]:.4f} m, {head_err[j]:.4f} rad)")
                v_new[i] = w_new[i] = 0.0
                self.cmd_v[i] = self.cmd_w[i] = 0.0  # stop at once (not rate-limited): goal reached
            else:
                self._finish(i, now, events, GoalState.FAILED, Reason.NO_PROGRESS.value,
                             f"goal error {g[j]:.3f} m did not improve by {p.progress_eps:g} m "
                             f"in {p.no_progress_timeout:g} s (best {self.best_g[i]:.3f} m)")
        # parking amplitude: shrink on the part of the error the oscillation must remove (tracking
        # error, offset across the goal axis with the heading error); each cart every
        # PARK_UPDATE_PERIOD, staggered over the ticks
        k_upd = max(1, round(PARK_UPDATE_PERIOD * p.rate))
        upd = (ph == Phase.PARK) & ((aidx + self.ticks) % k_upd == 0) & (self.phase[aidx] == Phase.PARK)
        if np.any(upd):
            e_lat = np.abs(-np.sin(gtha) * (xa - gxa) + np.cos(gtha) * (ya - gya)) + p.half_axle * head_err
            e_trk = e_pos + p.half_axle * np.abs(self.err_th[aidx])
            err = np.maximum(e_trk, e_lat)
            for j in np.flatnonzero(upd).tolist():
                i = int(aidx[j])
                goal = self.goals[i]
                if not getattr(goal.ref, "shrink", False):
                    continue
                amp = goal.ref.update(float(t_ref[j]), float(err[j]))
                if goal.amplitude is not None and amp != goal.amplitude:
                    self.bank.clear(i)  # the future of the window changed
                goal.amplitude = amp

    def _eval_laws(self, idx, ex, ey, eth, vr, wr, v_new, w_new, now, events) -> None:
        lid = self.law_id[idx]
        for law_id in np.unique(lid):
            m = lid == law_id
            law = self._law_by_id[int(law_id)]
            args = (ex[m], ey[m], eth[m], vr[m], wr[m])
            finite = np.logical_and.reduce([np.isfinite(a) for a in args])
            sel = idx[m]
            if not np.all(finite):
                for i in sel[~finite]:
                    self._finish(int(i), now, events, GoalState.FAILED, Reason.NUMERIC_ERROR.value,
                                 "non-finite tracking error (pose or reference)")
                args = tuple(a[finite] for a in args)
                sel = sel[finite]
            if sel.size == 0:
                continue
            try:
                v, w = law(*args)
            except laws.LawError as exc:
                for i in sel:
                    self._finish(int(i), now, events, GoalState.FAILED, Reason.NUMERIC_ERROR.value, str(exc))
                continue
            v_new[sel] = v
            w_new[sel] = w

    def _ensure_windows(self, idx: np.ndarray, t_ref: np.ndarray) -> None:
        bank = self.bank
        covered = bank.covers(idx, t_ref)
        for i, t in zip(idx[~covered].tolist(), t_ref[~covered].tolist(), strict=True):
            goal = self.goals[i]
            if goal.window is not None:  # the first window, sampled when the goal arrived
                bank.load(i, *goal.window)
                goal.window = None
                if bank.t_start[i] <= t <= bank.t_start[i] + (bank.width - 1) * bank.dt:
                    continue
            bank.fill(i, goal.ref, t - bank.dt)
        # refill ahead of need, a bounded number per tick (spreads the work of many carts)
        soon = np.flatnonzero(covered & (t_ref > bank.end(idx) - BANK_REFILL_LEAD))
        for j in soon[:BANK_REFILL_PER_TICK].tolist():
            bank.fill(int(idx[j]), self.goals[int(idx[j])].ref, float(t_ref[j]) - bank.dt)

    # ---------------------------------------------------------------------------- goal state
    def _apply_inbox(self, now: float, events: list[Event]) -> None:
        while True:
            try:
                robot, item = self._inbox.get_nowait()
            except queue.Empty:
                return
            i = self.slot(robot)
            current = self.goals[i] if self.phase[i] in ACTIVE_PHASES else None
            if isinstance(item, Event):
                events.append(item)
            elif isinstance(item, Cancel):
                if current is not None and item.goal_id in (None, current.goal_id):
                    self._finish(i, now, events, GoalState.CANCELED, Reason.CANCELED.value, "cancel received",
                                 smooth=True)
                else:
                    log.info("%s: cancel of %s ignored (current goal %s)", robot, item.goal_id,
                             current.goal_id if current else None)
            elif isinstance(item, Goal):
                if current is not None and current.goal_id == item.goal_id:
                    log.info("%s: duplicate reference %s ignored", robot, item.goal_id)
                    continue
                if current is not None:
                    self._finish(i, now, events, GoalState.PREEMPTED, Reason.PREEMPTED.value,
                                 f"replaced by goal {item.goal_id}")
                self._accept(i, item, now, events)

    def _accept(self, i: int, goal: Goal, now: float, events: list[Event]) -> None:
        self.goals[i] = goal
        self.goal_json[i] = json.dumps(goal.goal_id)
        self.goal_x[i], self.goal_y[i], self.goal_th[i] = goal.goal
        self.tol_xy[i], self.tol_th[i] = goal.tolerance
        self.dur[i] = goal.duration if goal.mode == Mode.PATH else math.inf
        self.g0[i] = math.nan
        self.law_id[i] = goal.law_id
        self.d[i] = goal.d
        self.accepted_at[i] = now
        self.best_g[i] = math.inf
        self.progress_at[i] = now
        self.bank.clear(i)
        if self.phase[i] not in (Phase.STOPPING, Phase.HOLD):
            self.cmd_v[i] = self.pv[i] if math.isfinite(self.pt[i]) and now - self.pt[i] < 1.0 else 0.0
            self.cmd_w[i] = self.pw[i] if math.isfinite(self.pt[i]) and now - self.pt[i] < 1.0 else 0.0
        events.append(Event(goal.robot, goal.goal_id, GoalState.ACCEPTED, None, f"mode {goal.mode.value}"))
        if goal.mode == Mode.PATH:
            self.phase[i] = Phase.TRACK
            self.ref_t0[i] = goal.t0
            events.append(Event(goal.robot, goal.goal_id, GoalState.EXECUTING))
        elif goal.mode == Mode.PARK:
            self.phase[i] = Phase.PARK
            self.ref_t0[i] = goal.t0
            events.append(Event(goal.robot, goal.goal_id, GoalState.PARKING))
        else:
            self.phase[i] = Phase.POINT
            events.append(Event(goal.robot, goal.goal_id, GoalState.EXECUTING))

    def _start_parking(self, i: int, now: float, events: list[Event], detail: str) -> None:
        goal = self.goals[i]
        try:
            goal.ref = self._parking_ref(goal)
        except (ValueError, TypeError) as exc:
            self._finish(i, now, events, GoalState.FAILED, Reason.INVALID_REFERENCE.value,
                         f"cannot build the parking reference: {exc}")
            return
        goal.mode = Mode.PARK
        goal.amplitude = None
        self.dur[i] = math.inf
        self.phase[i] = Phase.PARK
        self.ref_t0[i] = now
        self.bank.clear(i)
        events.append(Event(goal.robot, goal.goal_id, GoalState.PARKING, None, detail))

    def _finish(self, i: int, now: float, events: list[Event], state: GoalState, reason: str | None,
                detail: str | None, smooth: bool = False) -> None:
        goal = self.goals[i]
        if goal is None or self.phase[i] not in ACTIVE_PHASES:
            return
        events.append(Event(goal.robot, goal.goal_id, state, reason, detail))
        self.goals[i] = None
        self.bank.clear(i)
        if smooth:
            self.phase[i] = Phase.STOPPING
        else:
            self.phase[i] = Phase.HOLD
            self.hold_until[i] = now + self.p.stop_hold
            self.cmd_v[i] = 0.0
            self.cmd_w[i] = 0.0

    def shutdown(self, now: float | None = None) -> tuple[np.ndarray, list[Event]]:
        """Fail every active goal with TRACKER_SHUTDOWN; return the slots that must get a zero command."""
        now = time.time() if now is None else now
        events: list[Event] = []
        n = len(self.robots)
        for i in range(n):
            self._finish(i, now, events, GoalState.FAILED, Reason.TRACKER_SHUTDOWN.value, "tracker stopped")
        send = np.flatnonzero(self.phase[:n] != Phase.IDLE)
        self.cmd_v[send] = 0.0
        self.cmd_w[send] = 0.0
        self.seq[send] += 1
        return send, events

    # ------------------------------------------------------------------------------ reports
    def telemetry_state(self, i: int) -> tuple[str, str | None]:
        """(state, goal_id) of slot ``i`` for telemetry."""
        ph = int(self.phase[i])
        goal = self.goals[i]
        if ph in _ACTIVE_SET and goal is not None:
            return ("parking" if ph == _PARK else "executing"), goal.goal_id
        return "idle", None

    def progress(self, i: int, now: float) -> dict | None:
        """Progress of slot ``i``'s goal: fraction [-], distance_left [m], time_left [s] or None."""
        goal = self.goals[i]
        ph = int(self.phase[i])
        if goal is None or ph not in _ACTIVE_SET:
            return None
        if ph == _TRACK:
            t = min(max(now - self.ref_t0[i], 0.0), goal.duration)
            s = float(np.interp(t, goal.s_t, goal.s_s)) if goal.s_t is not None else 0.0
            frac = t / goal.duration if goal.duration > 0 else 1.0
            return {"fraction": float(min(max(frac, 0.0), 1.0)),
                    "distance_left": float(max(goal.length - s, 0.0)),
                    "time_left": float(max(goal.duration - t, 0.0))}
        if ph == _POINT:
            dist = math.hypot(self.err_x[i], self.err_y[i])
        else:
            dist = math.hypot(goal.goal[0] - self.px[i], goal.goal[1] - self.py[i])
        g0 = float(self.g0[i]) if math.isfinite(self.g0[i]) else 0.0
        frac = 1.0 - dist / g0 if g0 > 0 else 0.0
        if not math.isfinite(dist):
            return None
        return {"fraction": float(min(max(frac, 0.0), 1.0)), "distance_left": float(dist), "time_left": None}


_NUM = (float, int)


def _pose_from_bytes(data: bytes) -> tuple[float, float, float, float, float, float]:
    """Fast path of :class:`wire.protocol.Pose` decoding (same checks, no dataclass)."""
    d = json.loads(data.decode())  # str: skips the encoding detection of bytes
    if type(d) is not dict:
        raise ProtocolError("", "pose must be a JSON object")
    try:
        vals = (d["t"], d["x"], d["y"], d["theta"], d.get("v", 0.0), d.get("omega", 0.0))
    except KeyError as exc:
        raise ProtocolError(exc.args[0], "is required") from None
    for k, v in zip(("t", "x", "y", "theta", "v", "omega"), vals, strict=True):
        if type(v) not in _NUM or not math.isfinite(v):  # bool is not accepted (type is bool)
            raise ProtocolError(k, "must be a finite number")
    return vals  # type: ignore[return-value]


class TrackerNode:
    """A :class:`TrackerCore` on Zenoh.

    Parameters
    ----------
    session : zenoh.Session
    params : TrackerParams
    keys : Keys
    """

    def __init__(self, session, params: TrackerParams | None = None, keys: Keys | None = None,
                 core: TrackerCore | None = None, stats_window: int = 1000):
        from wire.zconf import declare_publisher, publisher_options

        self._declare = declare_publisher
        self.session = session
        self.keys = keys or Keys()
        self.core = core or TrackerCore(params)
        self.p = self.core.p
        self.tid = self.p.tracker_id
        self._tid_json = json.dumps(self.tid)
        self.loop = FixedRateLoop(self.p.rate, window=stats_window)
        # publishers are declared, and status messages (RELIABLE, BLOCK) sent, by a worker thread:
        # a burst of new robots or of goal transitions never stalls the control loop; until a
        # robot's publishers exist its commands go out through session.put with the same QoS
        self._cmd_pubs: dict[int, Any] = {}
        self._tel_pubs: dict[int, Any] = {}
        self._status_pubs: dict[str, Any] = {}
        self._declared = 0  # slots whose publishers were requested
        self._outbox: queue.SimpleQueue = queue.SimpleQueue()
        self._put_opts = {kind: {k: v for k, v in publisher_options(kind).items() if k != "reliability"}
                          for kind in ("cmd", "telemetry")}
        self._worker = threading.Thread(target=self._work, name="tracker-outbox", daemon=True)
        self._worker.start()
        self.poses_rejected = 0
        self.refs_rejected = 0
        self._last_stats = -math.inf
        self._last_log = time.monotonic()
        self.stats_log_period = 10.0  # [s]
        self._stats_pub = declare_publisher(session, self.keys.stats(self.tid), "stats")
        self._token = session.liveliness().declare_token(self.keys.alive_tracker(self.tid))
        # poses go through a bounded ring (newest win) drained by the loop: no backlog can build up
        # behind a busy interpreter, as it would with a callback per sample
        import zenoh

        self._pose_ring = session.declare_subscriber(self.keys.all("pose"),
                                                     zenoh.handlers.RingChannel(POSE_RING_CAPACITY))
        self._robot_of_key: dict[str, str | None] = {}
        self._ref_sub = session.declare_subscriber(self.keys.all("reference"), self._on_reference)

    # ------------------------------------------------------------------------- subscribers
    def _robot(self, key: str) -> str | None:
        try:
            robot = self.keys.robot_of(key)
            validate_robot_id(robot)
        except ProtocolError:
            return None
        return robot if self.core.handles(robot) else None

    def _drain_poses(self) -> int:
        """Take every pose waiting in the ring; decode the newest of each robot.  Returns the count."""
        latest: dict[str, Any] = {}
        recv = self._pose_ring.try_recv
        n = 0
        while n < POSE_RING_CAPACITY:
            sample = recv()
            if sample is None:
                break
            latest[str(sample.key_expr)] = sample
            n += 1
        cache = self._robot_of_key
        for key, sample in latest.items():
            robot = cache.get(key, "")
            if robot == "":
                robot = cache[key] = self._robot(key)
            if robot is None:
                continue
            try:
                t, x, y, th, v, w = _pose_from_bytes(sample.payload.to_bytes())
            except (ProtocolError, ValueError) as exc:
                self.poses_rejected += 1
                if self.poses_rejected < 10 or self.poses_rejected % 1000 == 0:
                    log.warning("%s: pose rejected (%d so far): %s", robot, self.poses_rejected, exc)
                continue
            self.core.set_pose(robot, t, x, y, th, v, w)
        return n

    def _on_reference(self, sample) -> None:
        robot = self._robot(str(sample.key_expr))
        if robot is None:
            return
        raw = sample.payload.to_bytes()
        try:
            msg = decode_reference_message(raw)
        except ProtocolError as exc:
            self.refs_rejected += 1
            goal_id = None
            try:
                goal_id = json.loads(raw).get("goal_id")
                goal_id = goal_id if isinstance(goal_id, str) and goal_id else None
            except Exception:  # noqa: BLE001 - unreadable message: no goal id
                pass
            log.warning("%s: reference rejected: %s", robot, exc)
            self.core.submit(robot, exc, goal_id)
            return
        try:
            self.core.submit(robot, msg)
        except Exception as exc:  # noqa: BLE001 - a planner error must not kill the callback
            log.warning("%s: reference rejected: %s", robot, exc)
            self.core.submit(robot, exc, getattr(msg, "goal_id", None))

    # ---------------------------------------------------------------------------- publishing
    def _pubs_for(self, n: int) -> None:
        """Ask the worker for the publishers of slots not yet requested."""
        while self._declared < n:
            self._outbox.put(("declare", self._declared, self.core.robots[self._declared]))
            self._declared += 1

    def _status(self, ev: Event, now: float) -> None:
        st = Status(t=now, robot=ev.robot, tracker=self.tid, goal_id=ev.goal_id, state=ev.state.value,
                    reason=ev.reason, detail=ev.detail)
        self._outbox.put(("status", ev, st.encode()))

    def _work(self) -> None:
        """Worker: declare publishers, publish status messages in order, log transitions."""
        while True:
            item = self._outbox.get()
            if item is None:
                return
            try:
                if item[0] == "declare":
                    _, i, robot = item
                    self._tel_pubs[i] = self._declare(self.session, self.keys.telemetry(robot), "telemetry")
                    self._cmd_pubs[i] = self._declare(self.session, self.keys.cmd(robot), "cmd")
                elif item[0] == "status":
                    _, ev, payload = item
                    pub = self._status_pubs.get(ev.robot)
                    if pub is None:
                        pub = self._declare(self.session, self.keys.status(ev.robot), "status")
                        self._status_pubs[ev.robot] = pub
                    pub.put(payload)
                    (log.warning if ev.state == GoalState.FAILED else log.info)(
                        "%s goal %s: %s%s%s", ev.robot, ev.goal_id, ev.state.value,
                        f" {ev.reason}" if ev.reason else "", f" ({ev.detail})" if ev.detail else "")
                elif item[0] == "flush":
                    item[1].set()
            except Exception as exc:  # noqa: BLE001 - a closed session on the way out
                log.warning("outbox: %s", exc)

    def _flush_outbox(self, timeout: float = 5.0) -> None:
        done = threading.Event()
        self._outbox.put(("flush", done))
        done.wait(timeout)

    def _put(self, i: int, kind: str, pubs: dict[int, Any], key: Callable[[str], str],
             payload: bytes) -> None:
        pub = pubs.get(i)
        if pub is not None:
            pub.put(payload)
        else:
            self.session.put(key(self.core.robots[i]), payload, **self._put_opts[kind])

    def _send_cmds(self, send: np.ndarray, now: float) -> None:
        core = self.core
        p = self.p
        v = core.cmd_v[send]
        w = core.cmd_w[send]
        finite = np.isfinite(v) & np.isfinite(w)
        v = np.where(finite, v, 0.0)  # never publish NaN/Inf (already zeroed by the core)
        w = np.where(finite, w, 0.0)
        q_r, q_l = kin.wheels_from_twist(v, w, p.wheel_radius, p.half_axle)
        active = np.isin(core.phase[send], _ACTIVE_CODES).tolist()
        tid = self._tid_json
        head = f'{{"t":{now!r},"seq":'
        gids = core.goal_json
        put = self._put
        pubs = self._cmd_pubs
        for i, a, seq, vj, wj, qr, ql in zip(send.tolist(), active, core.seq[send].tolist(), v.tolist(),
                                              w.tolist(), q_r.tolist(), q_l.tolist(), strict=True):
            gid = gids[i] if a else "null"
            payload = (f'{head}{seq},"tracker":{tid},"goal_id":{gid},"v":{vj!r},"omega":{wj!r},'
                       f'"wheel_right":{qr!r},"wheel_left":{ql!r}}}')
            pub = pubs.get(i)
            if pub is not None:
                pub.put(payload.encode())
            else:
                put(i, "cmd", pubs, self.keys.cmd, payload.encode())

    def _telemetry(self, now: float, n: int) -> None:
        """Telemetry, spread over the ticks: slot i is published when (i + tick) % k == 0, with
        k = rate / telemetry_rate for carts with a goal (or stopping) and rate / idle_telemetry_rate
        for idle carts, so no tick carries the whole fleet."""
        core = self.core
        if n == 0:
            return
        k_busy = max(1, round(self.p.rate / self.p.telemetry_rate))
        k_idle = max(1, round(self.p.rate / self.p.idle_telemetry_rate))
        tick = core.ticks
        slots = np.arange(n)
        busy = core.phase[:n] != Phase.IDLE
        due = np.where(busy, (slots + tick) % k_busy == 0, (slots + tick) % k_idle == 0)
        due &= np.isfinite(core.pt[:n])
        for i in np.flatnonzero(due).tolist():
            self._telemetry_one(i, now)

    def _telemetry_one(self, i: int, now: float) -> None:
        core = self.core
        pose = [float(core.px[i]), float(core.py[i]), float(core.pth[i])]
        state, goal_id = core.telemetry_state(i)
        has_goal = goal_id is not None
        ref = [float(core.ref_pose[i]), float(core.ref_y[i]), float(core.ref_th[i])] if has_goal else None
        err = [float(core.err_x[i]), float(core.err_y[i]), float(core.err_th[i])] if has_goal else None
        if ref is not None and int(core.phase[i]) == _POINT:
            ref[2] = core.goals[i].goal[2]
            err[2] = 0.0
        if ref is not None and not all(math.isfinite(a) for a in ref + err):
            ref = err = None
        d = {"t": now, "robot": core.robots[i], "tracker": self.tid, "goal_id": goal_id, "state": state,
             "pose": pose, "reference": ref, "error": err,
             "cmd": [float(core.cmd_v[i]), float(core.cmd_w[i])], "progress": core.progress(i, now)}
        try:
            self._put(i, "telemetry", self._tel_pubs, self.keys.telemetry,
                      json.dumps(d, separators=(",", ":"), allow_nan=False).encode())
        except ValueError:  # non-finite somewhere: never published
            log.error("%s: telemetry not published (non-finite value)", core.robots[i])

    def stats(self, now: float | None = None) -> TrackerStats:
        """Current loop statistics as the stats payload."""
        s = self.loop.snapshot()
        core = self.core
        n = len(core.robots)
        return TrackerStats(t=time.time() if now is None else now, tracker=self.tid, rate=s.rate,
                            carts=n, active=int(np.isin(core.phase[:n], ACTIVE_PHASES).sum()),
                            ticks=s.ticks, overruns=s.overruns, window=s.window, tick_p50=s.tick_p50,
                            tick_p99=s.tick_p99, tick_max=s.tick_max, jitter_p50=s.jitter_p50,
                            jitter_p99=s.jitter_p99)

    def _stats(self, now: float) -> None:
        if now - self._last_stats < self.p.stats_period:
            return
        self._last_stats = now
        st = self.stats(now)
        self._stats_pub.put(st.encode())
        mono = time.monotonic()
        if mono - self._last_log >= self.stats_log_period:
            self._last_log = mono
            log.info("stats: %d carts (%d active), %d ticks, %d overruns, tick p50 %.2f ms p99 %.2f ms "
                     "max %.2f ms, jitter p50 %.2f ms p99 %.2f ms", st.carts, st.active, st.ticks,
                     st.overruns, 1e3 * st.tick_p50, 1e3 * st.tick_p99, 1e3 * st.tick_max,
                     1e3 * st.jitter_p50, 1e3 * st.jitter_p99)

    # --------------------------------------------------------------------------------- loop
    def tick(self, k: int = 0, deadline: float = 0.0) -> None:
        """One control tick: compute, publish commands, statuses, telemetry and stats."""
        c0 = time.perf_counter()
        drained = self._drain_poses()
        now = time.time()
        c1 = time.perf_counter()
        send, events = self.core.tick(now)
        c2 = time.perf_counter()
        n = len(self.core.robots)  # robots may appear meanwhile (pose callbacks): use one count
        self._pubs_for(n)
        if send.size:
            self._send_cmds(send, now)
        c3 = time.perf_counter()
        for ev in events:
            self._status(ev, now)
        c4 = time.perf_counter()
        self._telemetry(now, n)
        self._stats(now)
        c5 = time.perf_counter()
        if c5 - c0 > SLOW_TICK_PERIODS * self.loop.period:
            log.warning("slow tick %.1f ms: poses %.1f ms (%d samples), control %.1f ms, "
                        "%d commands %.1f ms, %d status %.1f ms, telemetry+stats %.1f ms",
                        1e3 * (c5 - c0), 1e3 * (c1 - c0), drained, 1e3 * (c2 - c1), send.size,
                        1e3 * (c3 - c2), len(events), 1e3 * (c4 - c3), 1e3 * (c5 - c4))

    def run(self) -> None:
        """Run at ``params.rate`` until :meth:`stop`, then stop every cart."""
        log.info("tracker %s at %.0f Hz under %r (robots %s)", self.tid, self.p.rate, self.keys.prefix,
                 ",".join(self.p.robots))
        try:
            self.loop.run(self.tick)
        finally:
            self._shutdown()

    def stop(self) -> None:
        self.loop.stop()

    def _shutdown(self) -> None:
        now = time.time()
        send, events = self.core.shutdown(now)
        self._pubs_for(len(self.core.robots))
        try:
            if send.size:
                self._send_cmds(send, now)
            for ev in events:
                self._status(ev, now)
            self._flush_outbox()
        except Exception as exc:  # noqa: BLE001 - best effort on the way out
            log.warning("shutdown: %s", exc)

    def close(self) -> None:
        """Undeclare every Zenoh entity of the node."""
        self._outbox.put(None)
        self._worker.join(5.0)
        for obj in [self._pose_ring, self._ref_sub, self._token, self._stats_pub, *self._cmd_pubs.values(),
                    *self._tel_pubs.values(), *self._status_pubs.values()]:
            try:
                obj.undeclare()
            except Exception:  # noqa: BLE001 - session may already be closed
                pass
