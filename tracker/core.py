"""The tracker core: one control tick for many carts at once (pure, vectorised, no I/O).

:class:`TrackerCore` owns the slot table (:mod:`tracker.slots`), the reference bank
(:mod:`tracker.refbank`), the goal factory (:mod:`tracker.goals`) and the tick, and composes
collaborators that are each given only what they need:

- :class:`tracker.hold.Holds` (slot table, bank, params, ``finish``): pose plausibility, the pose and
  BEHIND holds, their grace and their resume;
- :class:`tracker.lawrun.LawRunner` (slot table, the factory's laws, ``finish``): one law call per
  group of carts sharing a law;
- :class:`tracker.checkers.GoalChecker` and :class:`tracker.checkers.ProgressChecker`: goal reached,
  progress made;
- :func:`control.limiter.limit` with :class:`control.limiter.CommandLimits`: the command limits;
- :class:`tracker.reports.Reports` (slot table, read only): state and progress for telemetry;
- :class:`tracker.rest.Parked` (slot table): where a cart parked and its ``DRIFT`` hold;
- an :class:`tracker.ownership.Ownership` policy: which carts this tracker runs and speaks for
  (:class:`tracker.ownership.SoleOwnership`, every cart, by default;
  :class:`tracker.fleet.ownership.FleetOwnership` for a fleet tracker), called before and after each tick
  and at shutdown.

``finish`` is the core's :meth:`TrackerCore._finish`: the one place a goal ends (event, phase, command).
:class:`tracker.node.TrackerNode` puts the core on Zenoh.

Every tick, for the active carts at once:

0. a gap since the last tick longer than :attr:`tracker.hold.Holds.gap_limit` (the process stopped or
   starved) holds the goals through it: their clocks pause for the gap and the path goals re-time from
   where their carts are (:meth:`tracker.hold.Holds.tick_gap`); a goal received during the gap starts
   with its clock paused for the part of the gap after its t0 (:meth:`tracker.hold.Holds.pause_received`);
1. goals and cancels received since the last tick are applied (preempting the current goal); a goal
   the policy continues from elsewhere keeps its owner's clock, but a path whose cart is not within
   ``reservation_margin`` of its reference at that time is re-timed from the cart once its pose is known
   (:meth:`tracker.hold.Holds.continued`): never parked straight at the goal from afar;
2. carts whose newest pose is older than ``pose_timeout``, or implausible (a jump, out of bounds), get
   a zero command at once and their goal is held, its reference clock paused
   (:mod:`tracker.hold`); fresh plausible poses within ``hold_grace`` resume it, re-timed from the
   cart's pose (:mod:`tracker.retime`), else it fails with ``POSE_STALE`` / ``POSE_JUMP``;
3. each pose is predicted to *now* with its own (v, omega) (exact arc, at most ``pose_timeout``);
4. references are sampled at ``now - t0`` (:class:`tracker.refbank.RefBank`), the errors computed
   and each group of carts sharing a law evaluated in one call (eq28 by default, eq14 for point
   goals, any law of :mod:`control.catalogue` per goal, :mod:`tracker.lawrun`); a path cart lagging
   its reference by more than ``reservation_margin`` is held ``BEHIND`` (reference paused);
5. limits (:func:`control.limiter.limit`);
6. non-finite commands are zeroed and their goal fails with ``NUMERIC_ERROR``; a law whose condition
   fails on a cart's sample (:class:`control.laws.LawConditionError`) fails that goal with
   ``LAW_CONDITION``;
7. goal logic: end of path -> succeeded or parking; parking/point within tolerance -> succeeded;
   no progress -> ``NO_PROGRESS`` (rule in :class:`tracker.params.TrackerParams`).

After a goal ends the cart receives zero commands for ``stop_hold`` seconds, then nothing.  A path or
park goal that succeeds parks its cart at the goal (:class:`tracker.rest.Parked`): a parked cart found
further than its at-rest margin from there is held ``DRIFT`` (zero commands, reported) until its next
goal.  A cancel (and a NO_PROGRESS or LAW_CONDITION failure) brings the cart to rest within the acceleration
limits (smooth stop), then holds zero.  A preempting goal starts from the last command: every goal
change is rate-limited from the command last sent.
"""

from __future__ import annotations

import fnmatch
import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from control import kinematics as kin
from control.limiter import CommandLimits, limit
from tracker.checkers import GoalChecker, ProgressChecker
from tracker.goals import RETIMED, Event, Goal, GoalFactory
from tracker.hold import BEHIND, Holds
from tracker.lawrun import LawRunner
from tracker.ownership import Ownership, SoleOwnership
from tracker.params import TrackerParams
from tracker.refbank import RefBank
from tracker.reports import Reports
from tracker.rest import Parked
from tracker.slots import ACTIVE_LUT, ACTIVE_PHASES, Phase, SlotTable
from wire.codecs import goal_id_json
from wire.errors import ProtocolError
from wire.payloads import Cancel, Reference
from wire.states import GoalState, Mode, Reason

__all__ = ["TrackerCore"]

log = logging.getLogger("refcart.tracker")

#: below these [m/s], [rad/s] a smooth stop is over
STOP_V_EPS = 1e-3
STOP_OMEGA_EPS = 1e-3
#: [s] period of the parking-amplitude update of each cart
PARK_UPDATE_PERIOD = 0.5
#: [s] a new goal starts from the measured (v, omega) if the pose is younger than this, else from rest
START_FROM_POSE_AGE = 1.0


class TrackerCore:
    """The vectorised controller of many carts (no I/O).

    Thread model: :meth:`set_pose` and :meth:`submit` may be called from any thread; :meth:`tick`
    from one thread (the loop).

    Parameters
    ----------
    params : TrackerParams, optional
    reference_from_json, parking_factory : callable, optional
        See :class:`tracker.goals.GoalFactory`.
    policy : Ownership, optional
        Which carts this tracker runs and speaks for; default :class:`SoleOwnership` (all of them).
        It is attached to the core (:meth:`Ownership.attach`).
    """

    def __init__(self, params: TrackerParams | None = None,
                 reference_from_json: Callable[[dict], Any] | None = None,
                 parking_factory: Callable[..., Any] | None = None, policy: Ownership | None = None):
        p = self.p = params or TrackerParams()
        self._lock = threading.Lock()
        self._fresh: dict[int, tuple[float, float, float, float, float, float]] = {}
        self._fresh_blocks: list[tuple[np.ndarray, np.ndarray]] = []  # pose batches: (slots (M,), (M, 6))
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.slots = SlotTable(16)
        self.bank = RefBank(self.slots.size)
        self.goal_factory = GoalFactory(p.tracking_law, p.point_law, p.park_amplitude, self.bank,
                                        reference_from_json, parking_factory)
        self.limits = CommandLimits.of(p)
        self.goal_checker = GoalChecker(half_axle=p.half_axle, a_max=p.a_max, rate=p.rate)
        self.progress_checker = ProgressChecker(p.progress_eps, p.max_tracking_error, p.no_progress_timeout)
        self.holds = Holds(self.slots, self.bank, p, self._finish)
        self.laws = LawRunner(self.slots, self.goal_factory.law_by_id, self._finish)
        self.reports = Reports(self.slots)
        self.parked = Parked(self.slots)
        self.ticks = 0  # [-] control steps computed (staggers the parking-amplitude updates)
        self._last_now = math.nan  # [s] time of the last tick (NaN: none yet)
        self._loaded: list[int] = []  # slots that took a goal or a revision this tick (not taken over)
        self._continued: list[int] = []  # slots that took a goal continued from elsewhere this tick
        self._gap_since = math.inf  # [s] start of the tick gap this tick ends (inf: none)
        self.policy = policy or SoleOwnership()
        self.policy.attach(self)

    # ------------------------------------------------------------------------------- slots
    @property
    def robots(self) -> list[str]:
        """Robot of each slot."""
        return self.slots.robots

    @property
    def index(self) -> dict[str, int]:
        """Slot of each robot."""
        return self.slots.index

    def slot(self, robot: str) -> int:
        """Slot index of ``robot`` (created on first use)."""
        i = self.slots.index.get(robot)
        if i is not None:
            return i
        with self._lock:
            i = self.slots.add(robot)
            self.bank.grow(self.slots.size)
        return i

    def free(self, robot: str) -> int:
        """Give ``robot``'s slot back (:meth:`tracker.slots.SlotTable.free`: every column reset, its
        reference bank and hold state cleared); returns the slot, -1 if it had none.  The caller decides
        when (:meth:`departed`); call from the loop thread, between ticks."""
        with self._lock:
            i = self.slots.free(robot)
            if i >= 0:
                self._fresh.pop(i, None)
                self._fresh_blocks = [(idx[idx != i], vals[idx != i]) for idx, vals in self._fresh_blocks]
        if i >= 0:
            self.bank.clear(i)
            self.holds.forget(i)
        return i

    def departed(self, now: float, gone: np.ndarray) -> list[str]:
        """The robots whose slot may be given back at ``now`` [s UNIX]: no goal and not stopping or holding
        after one (phase IDLE), and either silent (newest pose older than ``departure_time``, or none) or
        ``gone`` (per slot, shape (len(robots),): its liveliness token left).

        Returns
        -------
        list of str
            Robot ids, in slot order (free slots never named).
        """
        s = self.slots
        n = len(s.robots)
        with self._lock:
            idle = s.phase[:n] == Phase.IDLE
            silent = ~(now - s.pt[:n] <= self.p.departure_time)  # -inf: never a pose
        out = np.flatnonzero(idle & (silent | gone[:n]))
        robots = s.robots
        return [robots[i] for i in out.tolist() if robots[i]]

    def handles(self, robot: str) -> bool:
        """Whether ``robot`` matches the tracker's robot patterns."""
        return any(fnmatch.fnmatchcase(robot, pat) for pat in self.p.robots)

    @property
    def tick_gaps(self) -> int:
        """[-] Gaps between two ticks the goals were held through (:meth:`tracker.hold.Holds.tick_gap`)."""
        return self.holds.tick_gaps

    @property
    def poses_implausible(self) -> int:
        """[-] Poses not used: a jump or out of bounds (:class:`tracker.hold.Holds`)."""
        return self.holds.poses_implausible

    def pose_ages(self, now: float) -> np.ndarray:
        """[s] Age at ``now`` of each slot's newest merged pose, shape (n,) (inf: none yet)."""
        n = len(self.robots)
        with self._lock:
            return now - self.slots.pt[:n]

    # ------------------------------------------------------------------------------ reports
    def telemetry_state(self, i: int) -> tuple[str, str | None]:
        """(state, goal_id) of slot ``i`` for telemetry (:meth:`tracker.reports.Reports.telemetry_state`)."""
        return self.reports.telemetry_state(i)

    def progress(self, i: int, now: float) -> dict | None:
        """Progress of slot ``i``'s goal at ``now`` [s] (:meth:`tracker.reports.Reports.progress`)."""
        return self.reports.progress(i, now)

    def hold_info(self, i: int, now: float) -> dict | None:
        """Slot ``i``'s hold at ``now`` [s] (:meth:`tracker.hold.Holds.hold_info`), or a parked cart's
        ``DRIFT`` hold (:meth:`tracker.rest.Parked.hold_info`)."""
        return self.holds.hold_info(i, now) or self.parked.hold_info(i, now)

    # ------------------------------------------------------------------------------- inputs
    def set_pose(self, robot: str, t: float, x: float, y: float, theta: float, v: float,
                 omega: float) -> None:
        """Store the newest pose of ``robot`` (merged into the arrays at the next tick; a stamp older
        than the stored one is ignored)."""
        i = self.slots.index.get(robot)
        if i is None:
            i = self.slot(robot)
        with self._lock:
            prev = self._fresh.get(i)
            if prev is None or t >= prev[0]:
                self._fresh[i] = (t, x, y, theta, v, omega)

    def put_poses(self, idx: np.ndarray, vals: np.ndarray) -> None:
        """Queue a block of poses (merged at the next tick with the per-robot ones, newest stamp wins).

        Parameters
        ----------
        idx : ndarray of int, shape (M,)
            Slots (distinct).
        vals : ndarray, shape (M, 6)
            ``t [s], x [m], y [m], theta [rad], v [m/s], omega [rad/s]`` per slot.
        """
        with self._lock:
            self._fresh_blocks.append((idx, vals))

    def _merge_poses(self) -> None:
        """Hand the poses received since the last tick to :meth:`tracker.hold.Holds.merge_poses`."""
        with self._lock:
            fresh, self._fresh = self._fresh, {}
            blocks, self._fresh_blocks = self._fresh_blocks, []
        if fresh:
            blocks.append((np.fromiter(fresh.keys(), dtype=np.intp, count=len(fresh)),
                           np.array(list(fresh.values()), dtype=float).reshape(-1, 6)))
        self.holds.merge_poses(blocks)

    def submit(self, robot: str, msg: Reference | Cancel | Exception, goal_id: str | None = None) -> None:
        """Queue a decoded reference message (or the error it raised) for the next tick.

        A :class:`Reference` is turned into a :class:`Goal` here (:class:`GoalFactory`), so that the
        tick only swaps it in.
        """
        if isinstance(msg, Reference):
            try:
                item: Any = self.goal_factory.make(robot, msg)
            except (ProtocolError, ValueError, TypeError, KeyError) as exc:
                item = Event(robot, msg.goal_id, GoalState.FAILED, Reason.INVALID_REFERENCE.value, str(exc))
        elif isinstance(msg, Cancel):
            item = msg
        else:
            item = Event(robot, goal_id, GoalState.FAILED, Reason.INVALID_REFERENCE.value, str(msg))
        self._inbox.put((robot, item))

    # ---------------------------------------------------------------------------------- tick
    def tick(self, now: float | None = None) -> tuple[np.ndarray, list[Event]]:
        """Compute one control step at UNIX time ``now``.

        The policy sees the tick first (:meth:`Ownership.before_tick`) and filters its output
        (:meth:`Ownership.after_tick`).

        Returns
        -------
        send : ndarray of int, shape (M,)
            Slots to which a command must be sent this tick (``slots.cmd_v``/``cmd_w`` hold it).
        events : list of Event
            Goal state changes, in order.
        """
        now = time.time() if now is None else now
        self.policy.before_tick(now)
        send, events = self._step(now)
        return self.policy.after_tick(send, events)

    def _step(self, now: float) -> tuple[np.ndarray, list[Event]]:
        """The control step of :meth:`tick` at ``now`` [s], for every slot."""
        p = self.p
        events: list[Event] = []
        s = self.slots
        gap = now - self._last_now  # NaN on the first tick
        self._last_now = now
        gapped = self.holds.tick_gap(now, gap, len(s.robots)) if gap > self.holds.gap_limit else None
        self._loaded.clear()
        self._continued.clear()
        self._gap_since = now - gap + 1.0 / p.rate if gapped is not None else math.inf  # the missed tick
        self._apply_inbox(now, events)
        self._merge_poses()
        if gapped is not None:
            self.holds.pause_received(now, self._gap_since, self._loaded)
            self.holds.restart_after_gap(now, gapped)
        n = len(s.robots)
        x, y, th = s.px[:n].copy(), s.py[:n].copy(), s.pth[:n].copy()
        pv, pw, pt = s.pv[:n].copy(), s.pw[:n].copy(), s.pt[:n].copy()
        phase = s.phase[:n]
        done_hold = (phase == Phase.HOLD) & (now >= s.hold_until[:n])  # HOLD ends -> IDLE
        phase[done_hold] = Phase.IDLE
        self.parked.check(now, n)  # a parked cart beyond its at-rest margin: held DRIFT, zero commands
        active = ACTIVE_LUT[phase]
        v_new = np.zeros(n)
        w_new = np.zeros(n)
        # stale or implausible poses (grace from acceptance for the first pose): zero, hold, or fail
        stale = self.holds.pose_holds(now, active, pt, events)
        active &= ~stale
        active &= np.isfinite(pt)  # no pose yet (within the grace): nothing to control, nothing sent
        for i in self._continued:  # continued far from its reference: re-timed from the cart, not parked
            self.holds.continued(i, now, bool(active[i]), events)
        if p.predict:  # pose predicted to now
            lag = np.clip(now - pt, 0.0, p.pose_timeout)
            ok = active & np.isfinite(pt)
            if np.any(ok):
                x[ok], y[ok], th[ok] = kin.integrate_exact(x[ok], y[ok], th[ok], pv[ok], pw[ok], lag[ok])
        self._control(now, active, phase, x, y, th, v_new, w_new, events)
        self._check_goals(now, active, phase, x, y, th, v_new, w_new, events)
        stopping = phase == Phase.STOPPING  # a smooth stop targets zero
        hold = phase == Phase.HOLD
        ctrl = active | stopping
        send = np.flatnonzero(ctrl | hold | stale)
        if np.any(ctrl):
            v, w = limit(v_new[ctrl], w_new[ctrl], s.cmd_v[:n][ctrl], s.cmd_w[:n][ctrl], 1.0 / p.rate,
                         self.limits)
            bad = ~(np.isfinite(v) & np.isfinite(w))
            if np.any(bad):
                for i in np.flatnonzero(ctrl)[bad]:
                    if s.phase[i] in ACTIVE_PHASES:
                        self._finish(i, now, events, GoalState.FAILED, Reason.NUMERIC_ERROR.value,
                                     "non-finite command computed (zeroed)")
                v[bad] = 0.0
                w[bad] = 0.0
            s.cmd_v[:n][ctrl] = v
            s.cmd_w[:n][ctrl] = w
        if np.any(stopping):
            s_idx = np.flatnonzero(stopping)
            rest = (np.abs(s.cmd_v[s_idx]) < STOP_V_EPS) & (np.abs(s.cmd_w[s_idx]) < STOP_OMEGA_EPS)
            for i in s_idx[rest]:
                s.phase[i] = Phase.HOLD
                s.hold_until[i] = now + p.stop_hold
                s.cmd_v[i] = 0.0
                s.cmd_w[i] = 0.0
        if np.any(hold):
            s.cmd_v[:n][hold] = 0.0
            s.cmd_w[:n][hold] = 0.0
        s.seq[send] += 1
        self.ticks += 1
        return send, events

    def _control(self, now, active, phase, x, y, th, v_new, w_new, events) -> None:
        """Errors and law outputs of the active carts (into ``v_new``, ``w_new``)."""
        s = self.slots
        idx = np.flatnonzero(active & ((phase == Phase.TRACK) | (phase == Phase.PARK)))
        if idx.size:
            t_ref = now - s.ref_t0[idx]
            self.bank.ensure(idx, t_ref, s.goals)
            xr, yr, thr, vr, wr, _, _ = self.bank.sample(idx, t_ref)
            self.holds.behind(now, idx, t_ref, x[idx], y[idx], xr, yr, thr, vr, wr, events)
            ex, ey, eth = kin.tracking_error(x[idx], y[idx], th[idx], xr, yr, thr, s.d[idx])
            s.ref_x[idx], s.ref_y[idx], s.ref_th[idx] = xr, yr, thr
            s.err_x[idx], s.err_y[idx], s.err_th[idx] = ex, ey, eth
            self.laws.evaluate(idx, ex, ey, eth, vr, wr, v_new, w_new, now, events)
        pidx = np.flatnonzero(active & (phase == Phase.POINT))
        if pidx.size:
            gx, gy = s.goal_x[pidx], s.goal_y[pidx]
            ex, ey = kin.point_error(x[pidx], y[pidx], th[pidx], gx, gy, s.d[pidx])
            s.ref_x[pidx], s.ref_y[pidx], s.ref_th[pidx] = gx, gy, np.nan
            s.err_x[pidx], s.err_y[pidx], s.err_th[pidx] = ex, ey, np.nan
            z = np.zeros(pidx.size)
            self.laws.evaluate(pidx, ex, ey, z, z, z, v_new, w_new, now, events)

    def _check_goals(self, now, active, phase, x, y, th, v_new, w_new, events) -> None:
        """Goal logic, vectorised (Python only for the carts that change state)."""
        p, s = self.p, self.slots
        aidx = np.flatnonzero(active & ACTIVE_LUT[phase])
        if aidx.size == 0:
            return
        ph = phase[aidx]
        gxa, gya, gtha = s.goal_x[aidx], s.goal_y[aidx], s.goal_th[aidx]
        xa, ya, tha = x[aidx], y[aidx], th[aidx]
        pos_err, head_err = self.goal_checker.errors(xa, ya, tha, gxa, gya, gtha, ph == Phase.POINT,
                                                     s.err_x[aidx], s.err_y[aidx])
        g = self.goal_checker.goal_error(pos_err, head_err)
        g0 = s.g0[aidx]
        s.g0[aidx] = np.where(np.isnan(g0), g, g0)
        track = ph == Phase.TRACK
        within = self.goal_checker.reached(pos_err, head_err, s.cmd_v[aidx], s.tol_xy[aidx], s.tol_th[aidx],
                                           track)
        t_ref = now - s.ref_t0[aidx]
        path_over = track & (t_ref >= s.dur[aidx])
        e_pos = np.hypot(s.err_x[aidx], s.err_y[aidx])
        caught_up = track & ~path_over & (s.held[aidx] != BEHIND)  # a BEHIND hold is no progress
        prog = self.progress_checker.check(now, g, s.best_g[aidx], s.progress_at[aidx], caught_up, e_pos)
        s.best_g[aidx], s.progress_at[aidx] = prog.best_g, prog.progress_at
        done = within & ~track
        for j in np.flatnonzero(path_over | done | prog.stuck).tolist():
            i = int(aidx[j])
            errs = f"{pos_err[j]:.4f} m, {head_err[j]:.4f} rad"
            if path_over[j]:
                if within[j]:
                    self._finish(i, now, events, GoalState.SUCCEEDED, None,
                                 f"end of path within tolerance ({errs})")
                    v_new[i] = w_new[i] = 0.0
                else:
                    self._start_parking(i, now, events, f"end of path: error {errs}")
            elif done[j]:
                # a smooth stop: the speed the success allows (|v| <= sqrt(a_max tol), the checker) takes a
                # tick or two at a_max and less than half the tolerance; at once it could exceed a_max
                self._finish(i, now, events, GoalState.SUCCEEDED, None, f"within tolerance ({errs})",
                             smooth=True)
                v_new[i] = w_new[i] = 0.0
            else:
                self._finish(i, now, events, GoalState.FAILED, Reason.NO_PROGRESS.value,
                             f"goal error {g[j]:.3f} m did not improve by {p.progress_eps:g} m "
                             f"in {p.no_progress_timeout:g} s (best {s.best_g[i]:.3f} m)", smooth=True)
        # parking amplitude: shrink on the part of the error the oscillation must remove (tracking
        # error, offset across the goal axis with the heading error); each cart every
        # PARK_UPDATE_PERIOD, staggered over the ticks
        k_upd = max(1, round(PARK_UPDATE_PERIOD * p.rate))
        upd = (ph == Phase.PARK) & ((aidx + self.ticks) % k_upd == 0) & (s.phase[aidx] == Phase.PARK)
        if np.any(upd):
            e_lat = np.abs(-np.sin(gtha) * (xa - gxa) + np.cos(gtha) * (ya - gya)) + p.half_axle * head_err
            e_trk = e_pos + p.half_axle * np.abs(s.err_th[aidx])
            err = np.maximum(e_trk, e_lat)
            for j in np.flatnonzero(upd).tolist():
                i = int(aidx[j])
                goal = s.goals[i]
                if not getattr(goal.ref, "shrink", False):
                    continue
                amp = goal.ref.update(float(t_ref[j]), float(err[j]))
                if goal.amplitude is not None and amp != goal.amplitude:
                    self.bank.clear(i)  # the future of the window changed
                goal.amplitude = amp

    # ---------------------------------------------------------------------------- goal state
    def _apply_inbox(self, now: float, events: list[Event]) -> None:
        while True:
            try:
                robot, item = self._inbox.get_nowait()
            except queue.Empty:
                return
            i = self.slot(robot)
            s = self.slots
            current = s.goals[i] if s.phase[i] in ACTIVE_PHASES else None
            if isinstance(item, Event):
                events.append(item)
            elif isinstance(item, Cancel):
                if current is not None and item.goal_id in (None, current.goal_id):
                    if item.preempted_by is not None:  # the service preempted it by a goal not sent yet
                        self._finish(i, now, events, GoalState.PREEMPTED, Reason.PREEMPTED.value,
                                     f"replaced by goal {item.preempted_by}", smooth=True)
                    elif item.failed is not None:  # the service failed it (its reason, as the log says)
                        self._finish(i, now, events, GoalState.FAILED, item.failed,
                                     "failed by the service", smooth=True)
                    else:
                        self._finish(i, now, events, GoalState.CANCELED, Reason.CANCELED.value,
                                     "cancel received", smooth=True)
                else:
                    log.info("%s: cancel of %s ignored (current goal %s)", robot, item.goal_id,
                             current.goal_id if current else None)
            elif isinstance(item, Goal):
                refused = self.policy.refuses(item)
                if refused is not None:
                    log.info("%s goal %s: not taken, %s", robot, item.goal_id, refused)
                    continue
                same = current is not None and current.goal_id == item.goal_id
                if same and item.rev <= current.rev:  # a replay (after a reconnection): idempotent
                    log.info("%s: duplicate reference %s (rev %d) ignored", robot, item.goal_id, item.rev)
                    continue
                continued = self.policy.continues(item)  # a goal taken over: its clock is its owner's
                why = None if continued else self._check_start(item, now)
                if same and why is not None:  # a revision that cannot start: the goal cannot go on
                    self._finish(i, now, events, GoalState.FAILED, Reason.INVALID_REFERENCE.value,
                                 f"revision {item.rev}: {why}", smooth=True)
                    continue
                if same:
                    self._replace(i, item, now, events)
                    (self._continued if continued else self._loaded).append(i)
                    continue
                if why is not None:  # the current goal (if any) goes on
                    events.append(Event(robot, item.goal_id, GoalState.FAILED, Reason.INVALID_REFERENCE.value,
                                        why))
                    continue
                if current is not None:  # the new goal starts from the last command (rate-limited)
                    self._finish(i, now, events, GoalState.PREEMPTED, Reason.PREEMPTED.value,
                                 f"replaced by goal {item.goal_id}", keep_cmd=True)
                self._accept(i, item, now, events)
                if continued:  # no grace for a first pose: the cart is known to stand somewhere
                    s.accepted_at[i] = -math.inf
                    self._continued.append(i)
                else:
                    self._loaded.append(i)

    def _check_start(self, goal: Goal, now: float) -> str | None:
        """Why ``goal``'s start time t0 [s] is refused at ``now`` [s], or None (the part of a tick gap
        after t0 does not count: that clock is paused, :meth:`tracker.hold.Holds.pause_received`)."""
        p = self.p
        past = now - goal.t0 - max(0.0, now - max(goal.t0, self._gap_since))  # [s]
        if past > p.ref_past_max:
            return (f"t0 = {goal.t0!r} is {past:.3f} s in the past (more than ref_past_max "
                    f"{p.ref_past_max:g} s)")
        if goal.t0 > now + p.ref_future_max:
            return (f"t0 = {goal.t0!r} is {goal.t0 - now:.3f} s in the future (more than ref_future_max "
                    f"{p.ref_future_max:g} s)")
        return None

    def _load(self, i: int, goal: Goal, now: float) -> GoalState:
        """Slot ``i`` takes ``goal`` (pose, tolerance, law, phase, reference clock; no hold, progress from
        ``now``); returns the state it runs in (executing or parking)."""
        s = self.slots
        s.goals[i] = goal
        s.goal_x[i], s.goal_y[i], s.goal_th[i] = goal.goal
        s.tol_xy[i], s.tol_th[i] = goal.tolerance
        s.dur[i] = goal.duration if goal.mode == Mode.PATH else math.inf
        s.law_id[i] = goal.law_id
        s.d[i] = goal.d
        s.best_g[i] = math.inf
        s.progress_at[i] = now
        self.parked.clear(i)
        s.held[i] = 0
        self.holds.forget(i)
        self.bank.clear(i)
        if goal.mode == Mode.POINT:
            s.phase[i] = Phase.POINT
            return GoalState.EXECUTING
        s.phase[i] = Phase.TRACK if goal.mode == Mode.PATH else Phase.PARK
        s.ref_t0[i] = goal.t0
        return GoalState.EXECUTING if goal.mode == Mode.PATH else GoalState.PARKING

    def _accept(self, i: int, goal: Goal, now: float, events: list[Event]) -> None:
        s = self.slots
        if s.phase[i] not in (Phase.STOPPING, Phase.HOLD):
            recent = math.isfinite(s.pt[i]) and now - s.pt[i] < START_FROM_POSE_AGE
            s.cmd_v[i] = s.pv[i] if recent else 0.0
            s.cmd_w[i] = s.pw[i] if recent else 0.0
        s.goal_json[i] = goal_id_json(goal.goal_id)
        s.g0[i] = math.nan
        s.accepted_at[i] = now
        s.held_total[i] = 0.0
        state = self._load(i, goal, now)
        events.append(Event(goal.robot, goal.goal_id, GoalState.ACCEPTED, None, f"mode {goal.mode.value}"))
        events.append(Event(goal.robot, goal.goal_id, state))

    def _replace(self, i: int, goal: Goal, now: float, events: list[Event]) -> None:
        """A higher revision of slot ``i``'s goal: its trajectory replaced in place (no preemption, no
        acceptance), the command going on rate-limited from the last one sent; any hold ends (the new
        reference is timed from where the cart stands).  The no-progress rule goes on across it (best goal
        error and time of the last progress kept): a revision is the same goal, so revisions cannot keep
        a goal that makes no progress alive."""
        s = self.slots
        old = s.goals[i]
        goal.retimed = old.retimed
        if goal.length > 0:
            goal.length0 = old.length0 or old.length
        if s.held[i] != 0:
            s.held_total[i] += now - s.held_since[i]
        best_g, progress_at = s.best_g[i], s.progress_at[i]
        state = self._load(i, goal, now)
        s.best_g[i], s.progress_at[i] = best_g, progress_at
        log.info("%s goal %s: re-timed in place (rev %d)", goal.robot, goal.goal_id, goal.rev)
        events.append(Event(goal.robot, goal.goal_id, state, None, RETIMED.format(rev=goal.rev)))

    def _start_parking(self, i: int, now: float, events: list[Event], detail: str) -> None:
        s = self.slots
        goal = s.goals[i]
        try:
            goal.ref = self.goal_factory.parking_reference(goal)
        except (ValueError, TypeError) as exc:
            self._finish(i, now, events, GoalState.FAILED, Reason.INVALID_REFERENCE.value,
                         f"cannot build the parking reference: {exc}")
            return
        goal.mode = Mode.PARK
        goal.amplitude = None
        s.dur[i] = math.inf
        s.phase[i] = Phase.PARK
        s.ref_t0[i] = now
        self.bank.clear(i)
        events.append(Event(goal.robot, goal.goal_id, GoalState.PARKING, None, detail))

    def _finish(self, i: int, now: float, events: list[Event], state: GoalState, reason: str | None,
                detail: str | None, smooth: bool = False, keep_cmd: bool = False) -> None:
        """End slot ``i``'s goal: a smooth stop (``smooth``), or zero commands at once, or (``keep_cmd``,
        a preemption) nothing, the next goal taking over from the last command."""
        s = self.slots
        goal = s.goals[i]
        if goal is None or s.phase[i] not in ACTIVE_PHASES:
            return
        events.append(Event(goal.robot, goal.goal_id, state, reason, detail))
        if state == GoalState.SUCCEEDED:  # within tolerance: parked there (tracker.rest)
            self.parked.park(i, goal, float(s.tol_xy[i]), now)
        else:
            self.parked.clear(i)
        s.goals[i] = None
        s.held[i] = 0
        self.bank.clear(i)
        if smooth:
            s.phase[i] = Phase.STOPPING
        else:
            s.phase[i] = Phase.HOLD
            s.hold_until[i] = now + self.p.stop_hold
            if not keep_cmd:
                s.cmd_v[i] = 0.0
                s.cmd_w[i] = 0.0

    def shutdown(self, now: float | None = None) -> tuple[np.ndarray, list[Event]]:
        """Stop as the policy says (:meth:`Ownership.shutdown`; by default :meth:`stop_all`).

        Returns
        -------
        send : ndarray of int, shape (M,)
            Slots that must get a zero command.
        events : list of Event
            The goals' ends.
        """
        return self.policy.shutdown(now, self.stop_all)

    def stop_all(self, now: float | None = None) -> tuple[np.ndarray, list[Event]]:
        """Fail every active goal with TRACKER_SHUTDOWN; return the slots that must get a zero command
        and the events."""
        now = time.time() if now is None else now
        events: list[Event] = []
        s = self.slots
        n = len(s.robots)
        for i in range(n):
            self._finish(i, now, events, GoalState.FAILED, Reason.TRACKER_SHUTDOWN.value, "tracker stopped")
        send = np.flatnonzero(s.phase[:n] != Phase.IDLE)
        s.cmd_v[send] = 0.0
        s.cmd_w[send] = 0.0
        s.seq[send] += 1
        return send, events
