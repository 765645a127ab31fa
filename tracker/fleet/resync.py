"""What a fleet member adopts when it re-syncs with the fleet: each robot's current goal and the goals
that ended elsewhere.

A member whose loop stalled (it fenced itself) or whose link to the router was lost may have missed
references and statuses meanwhile: another tracker may have taken its robots over, finished their goals
and accepted new ones.  Before it claims any robot again it asks every member for the references it holds
running (the catch-up query ``P/fleet/reference/*``, :func:`parse_reply`) and for the goals it holds or
finished recently (its goal board ``P/tracker/<id>/goals``, :func:`parse_board`), and merges the answers
with what it holds itself (:func:`merge`; :class:`tracker.fleet.member.FleetMember` asks).  Pure logic: no
Zenoh, no clock.

**Newer.**  Receive times of different processes do not order two references; the references' own stamps
do.  Of two references of one goal the higher ``rev`` is newer (the service's revision counter).  Of two
goals of one robot the one of later ``t0`` is newer: the service stamps ``t0`` when it admits a goal
(``time.time()`` of the one service, under the robot's lock), so a goal that replaces another on the same
robot always starts later (ties, which the service never makes, are broken by goal id so that every member
chooses alike).  A goal that any member has seen end (a terminal status on ``P/<robot>/status``) is never
current, whatever its stamps: a terminal state is final.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from wire.errors import ProtocolError
from wire.payloads import Reference, Status, decode_reference_message
from wire.states import TERMINAL_STATES, GoalState

__all__ = ["MAX_BOARD_GOALS", "Reply", "RobotView", "end_marker", "merge", "newest", "parse_board",
           "parse_end_marker", "parse_reply", "state_rank"]

#: statuses read from one goal board answer at most (a board holds its active goals and 1024 finished)
MAX_BOARD_GOALS = 8192  # [-]

#: order of goal states, to pick the most advanced status of a goal among several members' answers
_STATE_RANK = {GoalState.ACCEPTED.value: 0, GoalState.EXECUTING.value: 1, GoalState.PARKING.value: 2}


def state_rank(state: str) -> int:
    """Rank of a goal state: accepted < executing < parking < any terminal state."""
    return 3 if state in TERMINAL_STATES else _STATE_RANK.get(state, 0)


@dataclass(frozen=True)
class Reply:
    """One member's answer about one robot.

    ``message`` is a reference of a goal the member holds running, ``status`` the last status it saw on
    the wire for the robot (goal id, state).
    """

    robot: str
    message: Reference
    status: tuple[str | None, str] | None = None


@dataclass(frozen=True)
class RobotView:
    """What the fleet says of one robot after a re-sync.

    ``current`` is its newest reference whose goal has not ended (None: no goal runs), ``raw`` that
    reference's encoded bytes (to retain), ``status`` the status to adopt as the wire's last word for
    the robot (None: keep what is known), ``ended`` every goal of the robot known to have ended (goal id
    -> terminal state), ``final`` the terminal status messages known of them (for the goal board);
    ``local`` tells that ``current`` is the reference this member holds itself.
    """

    current: Reference | None
    raw: bytes | None
    status: tuple[str | None, str] | None
    ended: Mapping[str, str]
    final: Mapping[str, Status] = field(default_factory=dict)
    local: bool = False


def _status(v: Any) -> tuple[str | None, str] | None:
    if not (isinstance(v, list) and len(v) == 2 and (v[0] is None or isinstance(v[0], str))):
        return None
    try:
        return v[0], GoalState(v[1]).value
    except ValueError:
        return None


def parse_reply(robot: str, d: Any) -> Reply | None:
    """A catch-up reply (decoded JSON) for ``robot`` (the last chunk of its key), or None if malformed.

    The reply is ``{"tracker": id, "received": s, "message": reference, "status": [goal_id, state] or
    null}``; a message of another robot than the key's, a cancel, or one the protocol refuses makes the reply
    void.
    """
    if not isinstance(d, dict):
        return None
    try:
        msg = decode_reference_message(d.get("message"))
    except (ValueError, TypeError, RecursionError):  # ProtocolError is a ValueError
        return None
    if not isinstance(msg, Reference) or msg.robot != robot:
        return None
    return Reply(robot, msg, _status(d.get("status")))


def end_marker(tracker: str, sent: int) -> bytes:
    """The last reply of a member to a re-sync's catch-up query, after ``sent`` replies:
    ``{"tracker": id, "end": true, "sent": n}``.  The asker counts the replies it got from that member
    (their ``tracker`` field): a reply lost on the way (a reconnection, a congested link) shows."""
    return json.dumps({"tracker": tracker, "end": True, "sent": int(sent)}).encode()


def parse_end_marker(d: Any) -> tuple[str, int] | None:
    """``(tracker, sent)`` of an :func:`end_marker` (decoded JSON), or None if ``d`` is not one."""
    if not (isinstance(d, dict) and d.get("end") is True and isinstance(d.get("tracker"), str)):
        return None
    sent = d.get("sent")
    if isinstance(sent, bool) or not isinstance(sent, int) or sent < 0:
        return None
    return d["tracker"], sent


def parse_board(payload: bytes) -> tuple[str, list[Status]] | None:
    """A goal board's answer ``{"t", "tracker", "goals": [status, ...]}`` (:mod:`tracker.goalboard`): the
    answering tracker and the statuses it holds (at most :data:`MAX_BOARD_GOALS`; malformed ones skipped),
    or None if the document is malformed."""
    try:
        d = json.loads(payload)
    except (ValueError, TypeError, RecursionError):
        return None
    if not (isinstance(d, dict) and isinstance(d.get("tracker"), str) and isinstance(d.get("goals"), list)):
        return None
    out = []
    for item in d["goals"][:MAX_BOARD_GOALS]:
        try:
            out.append(Status.from_dict(item))
        except (ValueError, TypeError):
            continue
    return d["tracker"], out


def newest(refs: Iterable[Reference]) -> Reference | None:
    """The newest of ``refs`` (see the module docstring): per goal the highest ``rev``, then the goal of
    latest ``t0`` (ties broken by goal id)."""
    per_goal: dict[str, Reference] = {}
    for r in refs:
        cur = per_goal.get(r.goal_id)
        if cur is None or r.rev > cur.rev:
            per_goal[r.goal_id] = r
    if not per_goal:
        return None
    return max(per_goal.values(), key=lambda r: (r.t0, r.goal_id))


def merge(replies: Iterable[Reply], boards: Iterable[Status], local: Mapping[str, bytes],
          local_status: Mapping[str, tuple[str | None, str]]) -> dict[str, RobotView]:
    """The fleet's word on every robot named by ``replies``, ``boards`` or ``local``.

    Parameters
    ----------
    replies : iterable of Reply
        The members' answers to the catch-up query.
    boards : iterable of Status
        The statuses of the members' goal boards (of every robot).
    local : mapping
        Robot -> this member's newest retained reference message (raw bytes; cancels are not candidates).
    local_status : mapping
        Robot -> the last status this member saw on the wire (goal id, state).

    Returns
    -------
    dict
        Robot -> :class:`RobotView`.
    """
    by_robot: dict[str, list[Reply]] = {}
    for rep in replies:
        by_robot.setdefault(rep.robot, []).append(rep)
    finals: dict[str, dict[str, Status]] = {}  # robot -> goal id -> terminal status (the first stamped)
    for st in boards:
        if st.goal_id is None or st.state not in TERMINAL_STATES:
            continue
        seen = finals.setdefault(st.robot, {})
        if st.goal_id not in seen or st.t < seen[st.goal_id].t:
            seen[st.goal_id] = st
    out: dict[str, RobotView] = {}
    for robot in sorted(set(by_robot) | set(local) | set(finals)):
        reps = by_robot.get(robot, [])
        final = finals.get(robot, {})
        ended = {g: st.state for g, st in final.items()}
        for rep in reps:
            if rep.status is not None and rep.status[0] is not None and rep.status[1] in TERMINAL_STATES:
                ended.setdefault(rep.status[0], rep.status[1])
        cands = [rep.message for rep in reps]
        own = local.get(robot)
        own_msg: Reference | None = None
        if own is not None:
            try:
                m = decode_reference_message(own)
            except (ProtocolError, ValueError):
                m = None
            if isinstance(m, Reference) and m.robot == robot:
                own_msg = m
                cands.append(m)
        cur = newest(c for c in cands if c.goal_id not in ended)
        raw = None
        if cur is not None:
            raw = own if cur is own_msg else cur.encode()
        status: tuple[str | None, str] | None = None
        mine = local_status.get(robot)
        if cur is not None:
            seen = [rep.status for rep in reps if rep.status is not None and rep.status[0] == cur.goal_id]
            if mine is not None and mine[0] == cur.goal_id:
                seen.append(mine)
            if seen:
                status = max(seen, key=lambda s: state_rank(s[1]))
        if status is None and mine is not None and mine[0] in ended:
            status = (mine[0], ended[mine[0]])
        out[robot] = RobotView(cur, raw, status, ended, final, local=cur is not None and cur is own_msg)
    return out
