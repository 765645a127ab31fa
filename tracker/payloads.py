"""The tracker's outgoing payloads, built from the slot arrays: commands and telemetry.

:mod:`tracker.node` publishes them (and re-exports these names); these functions do no I/O.
:func:`telemetry_frame` computes the telemetry of many carts at once (one row per cart, the records of
a :class:`wire.batch.TelemetryBatch`); :func:`telemetry_rows` writes per-robot JSON from those rows,
and :func:`telemetry_payload` is the one-cart reference implementation they are tested against.
"""

from __future__ import annotations

import math

import numpy as np

from control import kinematics as kin
from tracker.core import TrackerCore
from tracker.rest import DRIFT
from tracker.slots import ACTIVE_LUT, Phase
from wire.batch import TEL_PROGRESS, TEL_REFERENCE, TEL_TIME_LEFT, TELEMETRY_DTYPE, TELEMETRY_STATES
from wire.codecs import CmdEncoder, encode_telemetry, telemetry_json
from wire.states import HOLD_REASONS

__all__ = ["command_payloads", "telemetry_frame", "telemetry_payload", "telemetry_payloads", "telemetry_rows"]

_FLOAT_FIELDS = tuple(n for n in TELEMETRY_DTYPE.names if TELEMETRY_DTYPE[n].kind == "f")
_JSON_FIELDS = _FLOAT_FIELDS


def command_payloads(core: TrackerCore, send: np.ndarray, now: float, encoder: CmdEncoder,
                     epoch: list[int] | None = None) -> list[bytes]:
    """The ``cmd`` payloads of slots ``send`` (shape (M,)) at UNIX time ``now`` [s], in that order.

    Carts with a goal carry its id, the others (stopping, holding) null; a non-finite command
    (already zeroed by the core) is sent as zero.  ``epoch``: the claim epoch of each command
    (length M, -1 for null; None: null for all, a tracker outside a fleet).
    """
    s, p = core.slots, core.p
    v, w = s.cmd_v[send], s.cmd_w[send]
    finite = np.isfinite(v) & np.isfinite(w)
    v = np.where(finite, v, 0.0)
    w = np.where(finite, w, 0.0)
    q_r, q_l = kin.wheels_from_twist(v, w, p.wheel_radius, p.half_axle)
    active = ACTIVE_LUT[s.phase[send]].tolist()
    gids = [g if a else "null" for g, a in zip(s.goal_json[send].tolist(), active, strict=True)]
    return encoder.encode_many(now, s.seq[send], gids, v, w, q_r, q_l, epoch)


def telemetry_payload(core: TrackerCore, i: int, now: float, tracker: str) -> bytes:
    """The ``telemetry`` payload of slot ``i`` at UNIX time ``now`` [s].

    Raises
    ------
    ProtocolError
        A non-finite pose, command or progress (nothing is encoded).
    """
    s = core.slots
    pose = [float(s.px[i]), float(s.py[i]), float(s.pth[i])]
    state, goal_id = core.telemetry_state(i)
    ref = err = None
    if goal_id is not None:
        ref = [float(s.ref_x[i]), float(s.ref_y[i]), float(s.ref_th[i])]
        err = [float(s.err_x[i]), float(s.err_y[i]), float(s.err_th[i])]
        if int(s.phase[i]) == Phase.POINT:  # the goal heading is shown; it is not controlled
            ref[2] = s.goals[i].goal[2]
            err[2] = 0.0
        if not all(math.isfinite(a) for a in ref + err):
            ref = err = None
    return encode_telemetry(now, core.robots[i], tracker, goal_id, state, pose, ref, err,
                            [float(s.cmd_v[i]), float(s.cmd_w[i])], core.progress(i, now),
                            core.hold_info(i, now))


def telemetry_frame(core: TrackerCore, idx: np.ndarray, now: float) -> tuple[np.ndarray, list[str | None],
                                                                          np.ndarray]:
    """The telemetry of slots ``idx`` (shape (M,)) at UNIX time ``now`` [s], computed for all at once.

    The same numbers as :func:`telemetry_payload` (state, pose, reference and error, command, progress,
    hold), from the slot arrays in a few numpy operations; only path goals read their goal object
    (:meth:`tracker.reports.Reports.progress`, the distance along the path).

    Returns
    -------
    records : ndarray, shape (M,), dtype :data:`wire.batch.TELEMETRY_DTYPE`
        Absent parts (``flags``) are 0; a row that is not ``ok`` may hold non-finite numbers.
    goal_ids : list of (str or None), length M
    ok : ndarray of bool, shape (M,)
        Every number of the row is finite (a row that is not is never published).
    """
    s = core.slots
    idx = np.asarray(idx, dtype=np.intp)
    m = idx.size
    rec = np.zeros(m, TELEMETRY_DTYPE)
    rec["t"] = now
    rec["x"], rec["y"], rec["theta"] = s.px[idx], s.py[idx], s.pth[idx]
    rec["v"], rec["omega"] = s.cmd_v[idx], s.cmd_w[idx]
    ph = s.phase[idx]
    goals = s.goals[idx].tolist()
    has_goal = ACTIVE_LUT[ph] & np.fromiter((g is not None for g in goals), bool, count=m)
    goal_ids = [g.goal_id if h else None for g, h in zip(goals, has_goal.tolist(), strict=True)]
    rec["state"] = np.where(has_goal, np.where(ph == Phase.PARK, 2, 1), 0)
    point = ph == Phase.POINT  # the goal heading is shown; it is not controlled
    ref = np.stack([s.ref_x[idx], s.ref_y[idx], np.where(point, s.goal_th[idx], s.ref_th[idx])], axis=1)
    err = np.stack([s.err_x[idx], s.err_y[idx], np.where(point, 0.0, s.err_th[idx])], axis=1)
    with_ref = has_goal & np.isfinite(ref).all(axis=1) & np.isfinite(err).all(axis=1)
    ref[~with_ref] = 0.0
    err[~with_ref] = 0.0
    rec["ref_x"], rec["ref_y"], rec["ref_theta"] = ref.T
    rec["err_x"], rec["err_y"], rec["err_theta"] = err.T
    flags = np.where(with_ref, TEL_REFERENCE, 0)
    ok = np.ones(m, dtype=bool)
    # progress: park and point goals from the arrays, path goals from their goal (distance along the path)
    with np.errstate(invalid="ignore", divide="ignore"):
        dist = np.where(point, np.hypot(s.err_x[idx], s.err_y[idx]),
                        np.hypot(s.goal_x[idx] - s.px[idx], s.goal_y[idx] - s.py[idx]))
        g0 = s.g0[idx]
        g0 = np.where(np.isfinite(g0), g0, 0.0)
        frac = np.where(g0 > 0, 1.0 - dist / np.where(g0 > 0, g0, 1.0), 0.0)
    near = has_goal & (ph != Phase.TRACK) & np.isfinite(dist)
    rec["fraction"] = np.where(near, np.clip(frac, 0.0, 1.0), 0.0)
    rec["distance_left"] = np.where(near, dist, 0.0)
    flags |= np.where(near, TEL_PROGRESS, 0)
    for k in np.flatnonzero(has_goal & (ph == Phase.TRACK)).tolist():
        prog = core.progress(int(idx[k]), now)
        if prog is not None:
            rec["fraction"][k], rec["distance_left"][k] = prog["fraction"], prog["distance_left"]
            rec["time_left"][k] = prog["time_left"]
            flags[k] |= TEL_PROGRESS | TEL_TIME_LEFT
    rec["flags"] = flags
    # hold
    code = s.held[idx]
    held = (code > 0) & ACTIVE_LUT[ph] | (code == DRIFT) & (ph == Phase.HOLD)  # a goal's hold, or a drift
    if held.any():
        ok &= code <= len(HOLD_REASONS)
        since = s.held_since[idx]
        d = np.maximum(now - since, 0.0)
        rec["held"] = np.where(held, code, 0)
        rec["held_since"] = np.where(held, since, 0.0)
        rec["held_duration"] = np.where(held, d, 0.0)
        rec["held_total"] = np.where(held, s.held_total[idx] + d, 0.0)
    for name in _FLOAT_FIELDS:
        ok &= np.isfinite(rec[name])
    return rec, goal_ids, ok


def telemetry_payloads(core: TrackerCore, idx: np.ndarray, now: float, tracker: str) -> list[bytes | None]:
    """The ``telemetry`` payloads of slots ``idx`` (shape (M,)) at UNIX time ``now`` [s], in that order.

    :func:`telemetry_payload` for many carts, from :func:`telemetry_frame`; a cart with a non-finite
    pose, command or progress gets None (nothing is encoded for it).
    """
    rec, goal_ids, ok = telemetry_frame(core, idx, now)
    return telemetry_rows(core, idx, rec, goal_ids, ok, tracker)


def telemetry_rows(core: TrackerCore, idx: np.ndarray, rec: np.ndarray, goal_ids: list[str | None],
                   ok: np.ndarray, tracker: str) -> list[bytes | None]:
    """The ``telemetry`` payloads of the rows of a :func:`telemetry_frame` (None where not ``ok``)."""
    robots = core.robots
    cols = {name: rec[name].tolist() for name in _JSON_FIELDS}
    t, x, y, th = cols["t"], cols["x"], cols["y"], cols["theta"]
    rx, ry, rth = cols["ref_x"], cols["ref_y"], cols["ref_theta"]
    ex, ey, eth = cols["err_x"], cols["err_y"], cols["err_theta"]
    v, w, fr, dl, tl = cols["v"], cols["omega"], cols["fraction"], cols["distance_left"], cols["time_left"]
    hs, hd, ht = cols["held_since"], cols["held_duration"], cols["held_total"]
    flags, state, held = rec["flags"].tolist(), rec["state"].tolist(), rec["held"].tolist()
    out: list[bytes | None] = []
    for k, i in enumerate(np.asarray(idx).tolist()):
        if not ok[k]:
            out.append(None)
            continue
        f = flags[k]
        ref_on = f & TEL_REFERENCE
        progress = None
        if f & TEL_PROGRESS:
            progress = {"fraction": fr[k], "distance_left": dl[k],
                        "time_left": tl[k] if f & TEL_TIME_LEFT else None}
        h = held[k]
        out.append(telemetry_json({
            "t": t[k], "robot": robots[i], "tracker": tracker, "goal_id": goal_ids[k],
            "state": TELEMETRY_STATES[state[k]], "pose": [x[k], y[k], th[k]],
            "reference": [rx[k], ry[k], rth[k]] if ref_on else None,
            "error": [ex[k], ey[k], eth[k]] if ref_on else None, "cmd": [v[k], w[k]], "progress": progress,
            "held": None if not h else {"reason": HOLD_REASONS[h - 1].value, "since": hs[k],
                                        "duration": hd[k], "total": ht[k]}}))
    return out
