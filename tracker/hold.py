"""Holds: a goal kept through a short outage or lag, with its cart stopped and its reference clock paused.

:class:`Holds` is a collaborator of :class:`tracker.core.TrackerCore`: it is given the slot table,
the reference bank, the parameters and the core's ``finish`` (end a goal), and decides which poses
are used and which goals are held, failed past their grace or resumed.  A cart's goal is *held*
(column ``held`` = 1 + index in :data:`wire.states.HOLD_REASONS`) for

- ``POSE_STALE``: its newest pose is older than ``pose_timeout``;
- ``POSE_JUMP``: a pose further from the last plausible one than the cart can move
  (``v_max * dt + pose_jump_margin``) or outside ``|x|, |y| <= pose_bound``; such poses are not
  used, and the hold lasts until ``pose_jump_resume`` consecutive plausible poses;
- ``BEHIND``: on a path, it lags its reference (along the reference's direction of travel) by more
  than ``reservation_margin``.

While held the reference clock is paused: ``ref_t0`` moves with ``now`` so that the reference time
stays at ``held_tref``.  A pose hold zeroes the command at once (the pose is unknown) and sends
zero commands; past ``hold_grace`` the goal fails with the hold's reason.  A ``BEHIND`` hold keeps
the law running against the paused reference point (its reference cart stands still, v_r =
omega_r = 0, the command rate-limited from the last one) until the cart is back within
``reservation_margin / 2`` of it; a cart that never gets there fails ``NO_PROGRESS`` by the
ordinary rule (the hold does not count as progress).

On resume a path goal is re-timed from the cart's actual pose and speed
(:func:`tracker.retime.retime_remaining`): the reference restarts at the path point nearest the cart,
so neither the command nor the reference jumps; other references keep the paused clock.

A path goal continued from elsewhere (:meth:`Holds.continued`: a fleet takeover, re-sync or resume, on its
first owner's clock) whose cart is further than ``reservation_margin`` from the reference point is
re-timed in the same way, the nearest path point searched over the path's whole past
(:data:`tracker.retime.WHOLE_PAST`): its reference time may be past the path's end.

A gap in the tracker's own ticks (the process stopped or starved longer than :meth:`Holds.gap_limit`,
:data:`TICK_GAP_PERIODS`) is a hold too (:meth:`Holds.tick_gap`): the carts ran on their last command and
then stopped while nothing was computed, so every goal's clock (reference, progress, hold) is paused for
the gap, and a path goal is held as for a stale pose (its poses are as old as the gap), then resumes,
re-timed from the cart's pose and measured speed (:meth:`Holds.restart_after_gap`) at the first fresh pose.
A goal received during the gap starts with its clock paused for the part of the gap after its t0
(:meth:`Holds.pause_received`).  The reference never jumps ahead by the gap.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

import numpy as np

from tracker.goals import Event, GoalFactory
from tracker.params import TrackerParams
from tracker.refbank import RefBank
from tracker.retime import PROJECTION_WINDOW, WHOLE_PAST, retime_remaining
from tracker.slots import ACTIVE_PHASES, Phase, SlotTable
from wire.states import HOLD_REASONS, GoalState, Reason

__all__ = ["BEHIND", "Finish", "Holds", "POSE_JUMP", "POSE_STALE", "TICK_GAP_PERIODS", "hold_code"]

log = logging.getLogger("refcart.tracker")


def hold_code(reason: Reason) -> int:
    """Value of the ``held`` column for ``reason``."""
    return 1 + HOLD_REASONS.index(reason)


POSE_STALE = hold_code(Reason.POSE_STALE)
POSE_JUMP = hold_code(Reason.POSE_JUMP)
BEHIND = hold_code(Reason.BEHIND)
_DRIFT = hold_code(Reason.DRIFT)  # a parked cart's hold (tracker.rest): no goal, no clock to pause
_OK_RUN_CAP = 1 << 30
#: [-] a gap between two ticks longer than this many control periods (and than ``pose_timeout``) is a
#: tick gap: the goals are held through it (:meth:`Holds.tick_gap`)
TICK_GAP_PERIODS = 5

#: ``finish(i, now, events, state, reason, detail, smooth=False, keep_cmd=False)``: end slot ``i``'s goal
#: (:meth:`tracker.core.TrackerCore._finish`)
Finish = Callable[..., None]


class Holds:
    """Pose plausibility, holds and resumes of the goals of a slot table.

    Parameters
    ----------
    slots : tracker.slots.SlotTable
        The carts' columns (read and written: poses, ``held``, reference clocks, commands).
    bank : tracker.refbank.RefBank
        Its window of a re-timed goal is cleared.
    params : TrackerParams
        ``pose_timeout``, ``hold_grace``, ``pose_jump_*``, ``pose_bound``, ``v_max``, ``a_max``,
        ``reservation_margin``.
    finish : Finish
        Ends a goal held past ``hold_grace``.
    """

    def __init__(self, slots: SlotTable, bank: RefBank, params: TrackerParams, finish: Finish):
        self.slots = slots
        self.bank = bank
        self.p = params
        self._finish = finish
        self.poses_implausible = 0  # [-] poses not used: a jump or out of bounds
        self.tick_gaps = 0  # [-] gaps between two ticks longer than gap_limit (goals held through them)
        self._continued: set[int] = set()  # slots of continued goals whose resume searches the whole past

    @property
    def gap_limit(self) -> float:
        """[s] a gap between two ticks longer than this is a tick gap: the larger of ``pose_timeout`` and
        :data:`TICK_GAP_PERIODS` control periods (within it the carts still run on fresh commands)."""
        return max(self.p.pose_timeout, TICK_GAP_PERIODS / self.p.rate)

    # --------------------------------------------------------------------------- tick gaps
    def tick_gap(self, now: float, gap: float, n: int) -> np.ndarray:
        """Hold the goals of slots ``[0, n)`` through a gap of ``gap`` [s] between the last tick and ``now``.

        Called before the tick applies its inbox (a goal received during the gap keeps its own clock).
        Every active goal's clocks move on by the time lost (``gap`` less one period): the reference time
        (``ref_t0``), the no-progress timer and a hold's start, so the gap counts neither as progress
        time nor against ``hold_grace``.  A path goal not held yet is held ``POSE_STALE`` at the reference
        time of the last tick; :meth:`pose_holds` resumes it at the first fresh pose, re-timed from where
        the cart is.

        Returns
        -------
        ndarray of int
            The path goals' slots held for the gap (for :meth:`restart_after_gap`).
        """
        s = self.slots
        lost = gap - 1.0 / self.p.rate  # [s] one period of the gap is the ordinary tick
        phase = s.phase[:n]
        active = np.isin(phase, ACTIVE_PHASES)
        clocked = active & ((phase == Phase.TRACK) | (phase == Phase.PARK))
        s.ref_t0[:n][clocked] += lost
        s.progress_at[:n][active] += lost
        held = active & (s.held[:n] > 0)
        s.held_since[:n][held] += lost
        self.tick_gaps += 1
        out = np.flatnonzero(active & (phase == Phase.TRACK) & (s.held[:n] == 0))
        for i in out.tolist():
            self._hold(i, now, POSE_STALE)
        log.warning("tick gap of %.3f s (> %.3f s): %d goals' clocks paused by %.3f s, %d paths held to "
                    "re-time from their carts", gap, self.gap_limit, int(np.count_nonzero(active)), lost,
                    out.size)
        return out

    def pause_received(self, now: float, since: float, idx: list[int]) -> None:
        """The goals (or revisions) of slots ``idx`` taken at ``now`` [s], the first tick after a gap that
        began at ``since`` [s] (the missed tick): their reference clocks pause for the part of the gap after
        their t0, so a reference that was sent during the gap starts where it did when it was sent, not
        seconds ahead of a cart that has not moved."""
        s = self.slots
        for i in idx:
            if s.phase[i] in (Phase.TRACK, Phase.PARK) and s.held[i] == 0:
                s.ref_t0[i] += max(0.0, now - max(float(s.ref_t0[i]), since))

    def restart_after_gap(self, now: float, idx: np.ndarray) -> None:
        """The last command of the slots ``idx`` held for a tick gap becomes the carts' measured speed
        (their newest pose's, if fresh; else zero): the re-timing and the rate limiter start from what the
        cart does now, not from a command it stopped obeying during the gap.  Call after the poses merged."""
        s = self.slots
        idx = idx[s.held[idx] == POSE_STALE]  # a goal replaced during the gap starts on its own
        if idx.size == 0:
            return
        fresh = (now - s.pt[idx]) <= self.p.pose_timeout
        s.cmd_v[idx] = np.where(fresh, s.pv[idx], 0.0)
        s.cmd_w[idx] = np.where(fresh, s.pw[idx], 0.0)

    # ------------------------------------------------------------------------------ poses
    def merge_poses(self, blocks: list[tuple[np.ndarray, np.ndarray]]) -> None:
        """Merge pose blocks into the slot table; implausible poses are counted, not used.

        Parameters
        ----------
        blocks : list of (ndarray of int, shape (M,), ndarray, shape (M, 6))
            Slots and their ``t [s], x [m], y [m], theta [rad], v [m/s], omega [rad/s]``, in arrival
            order (a slot may appear in several blocks: the newest stamp wins).
        """
        if not blocks:
            return
        s, p = self.slots, self.p
        idx, vals = blocks[0] if len(blocks) == 1 else (np.concatenate([b[0] for b in blocks]),
                                                         np.concatenate([b[1] for b in blocks]))
        if len(blocks) > 1:  # one pose per slot: the newest stamp (equal stamps: the later arrival)
            order = np.lexsort((vals[:, 0], idx))
            idx, vals = idx[order], vals[order]
            last = np.append(idx[1:] != idx[:-1], True)
            idx, vals = idx[last], vals[last]
        newer = vals[:, 0] >= s.pt[idx]
        idx, vals = idx[newer], vals[newer]
        t, x, y = vals[:, 0], vals[:, 1], vals[:, 2]
        with np.errstate(invalid="ignore", over="ignore"):
            reach = p.v_max * (t - s.pt[idx]) + p.pose_jump_margin  # inf for a first pose
            near = np.hypot(x - s.px[idx], y - s.py[idx]) <= reach
        inside = (np.abs(x) <= p.pose_bound) & (np.abs(y) <= p.pose_bound)
        idle = ~np.isin(s.phase[idx], ACTIVE_PHASES)  # no goal to protect: a relocalisation is taken
        ok = inside & (near | idle | ~np.isfinite(s.pt[idx]))
        bad = idx[~ok]
        if bad.size:
            s.pose_ok_run[bad] = 0
            self.poses_implausible += int(bad.size)
        idx, vals = idx[ok], vals[ok]
        s.pose_ok_run[idx] = np.minimum(s.pose_ok_run[idx] + 1, _OK_RUN_CAP)
        s.pt[idx], s.px[idx], s.py[idx] = vals[:, 0], vals[:, 1], vals[:, 2]
        s.pth[idx], s.pv[idx], s.pw[idx] = vals[:, 3], vals[:, 4], vals[:, 5]

    # ------------------------------------------------------------------------------ holds
    def pose_holds(self, now: float, active: np.ndarray, pt: np.ndarray, events: list[Event]) -> np.ndarray:
        """Start, continue, fail or end the pose holds; pause the held goals' reference clocks.

        Parameters
        ----------
        now : float
            [s] UNIX time of the tick.
        active : ndarray of bool, shape (n,)
            Carts with an active goal.
        pt : ndarray, shape (n,)
            [s] stamp of each cart's newest pose (NaN: none yet).
        events : list of Event
            Goal failures are appended.

        Returns
        -------
        ndarray of bool, shape (n,)
            The pose-held carts (their command zeroed).
        """
        p, s = self.p, self.slots
        n = active.size
        age = now - np.maximum(pt, s.accepted_at[:n])
        stale = active & ~(age <= p.pose_timeout)
        jumped = active & (s.pose_ok_run[:n] < p.pose_jump_resume)
        cause = np.where(jumped, POSE_JUMP, np.where(stale, POSE_STALE, 0)).astype(np.int8)
        held = s.held[:n]
        pose_held = (held == POSE_STALE) | (held == POSE_JUMP)
        for i in np.flatnonzero(active & (cause > 0)).tolist():
            if not pose_held[i]:
                self._hold(i, now, int(cause[i]))
            s.held[i] = cause[i]
            if now - s.held_since[i] > p.hold_grace:
                reason = HOLD_REASONS[int(cause[i]) - 1]
                what = ("no pose received" if not math.isfinite(pt[i]) else
                        f"no pose newer than {p.pose_timeout:g} s (newest {now - pt[i]:.3f} s old)"
                        if reason == Reason.POSE_STALE else "implausible poses (jump or out of bounds)")
                self._finish(i, now, events, GoalState.FAILED, reason.value,
                             f"{what}; held {now - s.held_since[i]:.3f} s > hold_grace {p.hold_grace:g} s")
        for i in np.flatnonzero(active & (cause == 0) & pose_held).tolist():
            self.resume(i, now, events)
        out = active & (cause > 0)
        s.cmd_v[:n][out] = 0.0  # immediate zero, not rate-limited: the pose is unknown
        s.cmd_w[:n][out] = 0.0
        self._pause_clocks(now, n)
        return out

    def _hold(self, i: int, now: float, code: int) -> None:
        s = self.slots
        if s.held[i] == 0:  # a BEHIND hold turning into a pose hold keeps its paused time
            s.held_tref[i] = now - s.ref_t0[i]
        s.held[i] = code
        s.held_since[i] = now
        log.info("%s goal %s: held %s", s.robots[i], getattr(s.goals[i], "goal_id", None),
                 HOLD_REASONS[code - 1].value)

    def _pause_clocks(self, now: float, n: int) -> None:
        s = self.slots
        h = np.flatnonzero(s.held[:n] > 0)
        if h.size and (s.held[h] == _DRIFT).any():
            h = h[s.held[h] != _DRIFT]
        if h.size:
            s.ref_t0[h] = now - s.held_tref[h]
            pose = s.held[h] != BEHIND
            s.progress_at[h[pose]] = now  # a pose hold is bounded by hold_grace, not NO_PROGRESS

    def behind(self, now: float, idx: np.ndarray, t_ref: np.ndarray, x: np.ndarray, y: np.ndarray,
               xr: np.ndarray, yr: np.ndarray, thr: np.ndarray, vr: np.ndarray, wr: np.ndarray,
               events: list[Event]) -> None:
        """Start and end the BEHIND holds of the carts ``idx``.

        Parameters
        ----------
        now : float
            [s] UNIX time of the tick.
        idx : ndarray of int, shape (M,)
            Slots tracking a reference.
        t_ref : ndarray, shape (M,)
            [s] reference time of each.
        x, y : ndarray, shape (M,)
            [m] their (predicted) positions.
        xr, yr, thr, vr, wr : ndarray, shape (M,)
            Their reference samples [m, m, rad, m/s, rad/s]; ``vr``, ``wr`` are zeroed in place for
            the held carts (their reference cart stands still).
        events : list of Event
            Passed on to :meth:`resume`.
        """
        s, p = self.slots, self.p
        on_path = (s.phase[idx] == Phase.TRACK) & (t_ref < s.dur[idx])
        held = s.held[idx] == BEHIND
        sign = np.where(held, s.lag_sign[idx], np.where(vr < 0.0, -1.0, 1.0))
        lag = ((xr - x) * np.cos(thr) + (yr - y) * np.sin(thr)) * sign  # [m] > 0: the reference is ahead
        for j in np.flatnonzero(on_path & ~held & (s.held[idx] == 0) & (lag > p.reservation_margin)).tolist():
            i = int(idx[j])
            s.held_tref[i] = t_ref[j]
            s.lag_sign[i] = sign[j]
            self._hold(i, now, BEHIND)
            held[j] = True
        vr[held] = 0.0
        wr[held] = 0.0
        for j in np.flatnonzero(held & (lag <= 0.5 * p.reservation_margin)).tolist():
            self.resume(int(idx[j]), now, events)

    def resume(self, i: int, now: float, events: list[Event]) -> None:
        """End slot ``i``'s hold at ``now`` [s]: re-time a path from the cart's pose and last command.

        A parking goal's paused clock resumes as it is; a path whose re-timing fails keeps the paused
        clock (logged).  ``events`` is not appended to: a resume publishes no state change.  The hold of
        a goal continued from elsewhere (:meth:`continued`) searches the path's whole past for the cart.
        """
        s = self.slots
        goal = s.goals[i]
        reason = HOLD_REASONS[int(s.held[i]) - 1].value
        s.held_total[i] += now - s.held_since[i]
        s.held[i] = 0
        window = WHOLE_PAST if i in self._continued else PROJECTION_WINDOW
        self._continued.discard(i)
        if goal is None or s.phase[i] != Phase.TRACK:
            return  # parking: the paused clock resumes; point goals have none
        if self._retime(i, now, float(s.held_tref[i]), window, reason):
            log.info("%s goal %s: resumed after %s hold of %.3f s, re-timed: %.3f m in %.3f s", goal.robot,
                     goal.goal_id, reason, now - s.held_since[i], goal.length, goal.duration)

    def _retime(self, i: int, now: float, t_from: float, window: tuple[float, float], why: str) -> bool:
        """Re-time slot ``i``'s path from the cart's pose and last command, the nearest path point searched
        within ``window`` [s] of reference time ``t_from`` [s]; False (logged) if it cannot be."""
        s = self.slots
        goal = s.goals[i]
        try:
            ref = retime_remaining(goal.ref, t_from, float(s.px[i]), float(s.py[i]), float(s.cmd_v[i]),
                                   self.p.a_max, window)
        except (ValueError, RuntimeError) as exc:  # TimingError: keep the paused clock
            log.warning("%s goal %s: no re-timing after %s (%s)", goal.robot, goal.goal_id, why, exc)
            return False
        if ref is None:
            return False
        goal.length0 = goal.length0 or goal.length
        goal.ref = ref
        goal.window = None
        GoalFactory._arc_table(goal)  # noqa: SLF001 - duration, length and s(t) of the new reference
        goal.retimed += 1
        s.dur[i] = goal.duration
        s.ref_t0[i] = now
        self.bank.clear(i)
        return True

    # ------------------------------------------------------------------------- continued goals
    def continued(self, i: int, now: float, live: bool, events: list[Event]) -> None:
        """Slot ``i`` just took a path goal continued from elsewhere (a fleet takeover, re-sync or resume):
        its clock is its first owner's, and its reference time ``now - t0`` may be far ahead of the cart
        (even past the path's end, which would start parking straight to the goal from wherever it stands).

        With a fresh pose (``live``) a cart further than ``reservation_margin`` (the ``BEHIND`` threshold)
        from the reference point at that time has the path re-timed from where it stands, the nearest path
        point searched over the path's whole past; a cart within it goes on with the clock as it is.  Without
        one the goal is pose-held (:meth:`pose_holds`) and its resume searches the whole past likewise.  A
        path that cannot be re-timed fails ``INVALID_REFERENCE`` (appended to ``events``), smoothly stopped.
        """
        s, p = self.slots, self.p
        goal = s.goals[i]
        if goal is None or s.phase[i] != Phase.TRACK:
            return
        if not live:
            self._continued.add(i)
            return
        t_ref = min(max(now - float(s.ref_t0[i]), 0.0), float(s.dur[i]))  # [s]
        smp = goal.ref.sample(t_ref)
        off = math.hypot(float(smp.x) - float(s.px[i]), float(smp.y) - float(s.py[i]))  # [m]
        if off <= p.reservation_margin:
            return
        dur0 = float(s.dur[i])  # [s]
        if self._retime(i, now, t_ref, WHOLE_PAST, "its continuation"):
            log.info("%s goal %s: continued %.3f m from its reference at %.3f s of %.3f s, re-timed: %.3f m "
                     "in %.3f s", goal.robot, goal.goal_id, off, t_ref, dur0, goal.length, goal.duration)
        else:  # never driven straight at a reference point that far: the goal ends, the cart stops
            self._finish(i, now, events, GoalState.FAILED, Reason.INVALID_REFERENCE.value,
                         f"continued {off:.3f} m from its reference at {t_ref:.3f} s and not re-timed",
                         smooth=True)

    def forget(self, i: int) -> None:
        """Slot ``i`` takes a new goal: no continued-goal search is pending for it."""
        self._continued.discard(i)

    def hold_info(self, i: int, now: float) -> dict | None:
        """``{"reason", "since" [s], "duration" [s], "total" [s]}`` of slot ``i``'s hold, or None."""
        s = self.slots
        code = int(s.held[i])
        if code == 0 or s.phase[i] not in ACTIVE_PHASES:
            return None
        d = float(max(now - s.held_since[i], 0.0))
        return {"reason": HOLD_REASONS[code - 1].value, "since": float(s.held_since[i]), "duration": d,
                "total": float(s.held_total[i] + d)}
