"""The tracker's outgoing payloads, built from the slot arrays: commands and telemetry.

:mod:`tracker.node` publishes them (and re-exports these names); these functions do no I/O.
"""

from __future__ import annotations

import math

import numpy as np

from control import kinematics as kin
from tracker.core import TrackerCore
from tracker.slots import ACTIVE_PHASES, Phase
from wire.codecs import CmdEncoder, encode_telemetry
from wire.errors import ProtocolError

__all__ = ["command_payloads", "telemetry_payload", "telemetry_payloads"]

_ACTIVE_CODES = np.array([int(p) for p in ACTIVE_PHASES], dtype=np.int8)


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
    active = np.isin(s.phase[send], _ACTIVE_CODES).tolist()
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


def telemetry_payloads(core: TrackerCore, idx: np.ndarray, now: float, tracker: str) -> list[bytes | None]:
    """The ``telemetry`` payloads of slots ``idx`` (shape (M,)) at UNIX time ``now`` [s], in that order.

    :func:`telemetry_payload` for many carts: the arrays are read once; a cart with a non-finite
    pose, command or progress gets None (nothing is encoded for it).
    """
    s = core.slots
    px, py, pth = s.px[idx].tolist(), s.py[idx].tolist(), s.pth[idx].tolist()
    cv, cw = s.cmd_v[idx].tolist(), s.cmd_w[idx].tolist()
    ref = np.stack([s.ref_x[idx], s.ref_y[idx], s.ref_th[idx]], axis=1)
    err = np.stack([s.err_x[idx], s.err_y[idx], s.err_th[idx]], axis=1)
    for k in np.flatnonzero(s.phase[idx] == Phase.POINT).tolist():  # the goal heading is shown
        goal = s.goals[idx[k]]
        ref[k, 2] = goal.goal[2] if goal is not None else math.nan
        err[k, 2] = 0.0
    ok = (np.isfinite(ref).all(axis=1) & np.isfinite(err).all(axis=1)).tolist()
    refs, errs = ref.tolist(), err.tolist()
    hold_info = getattr(core, "hold_info", None)
    robots, state_of, progress = core.robots, core.telemetry_state, core.progress
    out: list[bytes | None] = []
    for k, i in enumerate(idx.tolist()):
        state, goal_id = state_of(i)
        r = e = None
        if goal_id is not None and ok[k]:
            r, e = refs[k], errs[k]
        extra = (hold_info(i, now),) if hold_info is not None else ()
        try:
            out.append(encode_telemetry(now, robots[i], tracker, goal_id, state, [px[k], py[k], pth[k]], r, e,
                                        [cv[k], cw[k]], progress(i, now), *extra))
        except ProtocolError:
            out.append(None)
    return out
