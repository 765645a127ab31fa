"""Several trackers sharing one fleet: the claims of :mod:`tracker.claims` on Zenoh liveliness.

:class:`FleetMember` is the Zenoh side of a :class:`~tracker.claims.ClaimArbiter`: it watches the
tracker tokens ``P/alive/tracker/*`` and the claim tokens ``P/claim/*/*``, declares and undeclares
this tracker's claims and their claim records (the epoch of each claim, ``P/fleet/epoch/*/*/*``),
remembers every robot's newest reference and status, and answers the catch-up query
``P/fleet/reference/<robot>`` of a tracker that starts while goals are running.

:class:`FleetTrackerNode` is a :class:`~tracker.node.TrackerNode` whose core runs the goals of the
robots it owns or stands by for (the top two of each robot's rendezvous ranking, :mod:`tracker.standby`;
the same references and poses reach both, so their goal states follow the same course) and publishes
commands (each with its claim's epoch), status and telemetry only for the robots it owns.  When it takes
a robot over it continues the same time-indexed reference from where it stands, and publishes the
goal's state if the previous owner had not.

Run with ``refcart tracker --fleet`` (see ``docs/deploy.md``).
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from tracker.claims import DEFAULT_SETTLE, DEFAULT_STALL_LIMIT, ClaimArbiter, ClaimOp
from tracker.core import TrackerCore
from tracker.goals import Event
from tracker.node import TrackerNode
from tracker.params import TrackerParams
from tracker.standby import HotSet, HotStandby
from wire.errors import ProtocolError
from wire.keys import Keys
from wire.payloads import Reference, Status, decode_reference_message
from wire.states import TERMINAL_STATES, GoalState

__all__ = ["FleetMember", "FleetCore", "FleetTrackerNode", "SYNC_TIMEOUT"]

log = logging.getLogger("refcart.fleet")

SYNC_TIMEOUT = 2.0  # [s] initial liveliness and catch-up queries
#: a robot taken over within this time of another tracker's claim going away was being driven: if
#: its goal had ended on this standby (which missed poses), the goal is resumed rather than ended
RESUME_WINDOW = 1.0  # [s]
#: a robot is claimed only when its newest pose is younger than this fraction of the pose timeout
CLAIM_POSE_AGE = 0.5
#: a claim is dropped when the newest pose is older than this many pose timeouts: the tracker may be
#: cut off from the robot while another one takes it over (it claims afresh, a new epoch, when poses return)
UNREACHABLE_POSE_AGE = 2.0


class FleetMember:
    """One tracker's membership in the fleet.

    Parameters
    ----------
    session : zenoh.Session
    keys : Keys
    tracker_id : str
    settle, stall_limit : float
        [s] see :class:`~tracker.claims.ClaimArbiter`.
    """

    def __init__(self, session: Any, keys: Keys, tracker_id: str, settle: float = DEFAULT_SETTLE,
                 stall_limit: float = DEFAULT_STALL_LIMIT):
        import zenoh

        self.session = session
        self.keys = keys
        self.tracker_id = tracker_id
        self.arbiter = ClaimArbiter(tracker_id, settle=settle, stall_limit=stall_limit)
        self._events: deque[tuple[str, tuple]] = deque()
        self._tokens: dict[str, Any] = {}  # robot -> claim token
        self._records: dict[str, Any] = {}  # robot -> claim record token (its epoch)
        self._lock = threading.Lock()
        self.references: dict[str, tuple[float, bytes]] = {}  # robot -> (received [s UNIX], raw message)
        self.wire_status: dict[str, tuple[str | None, str]] = {}  # robot -> (goal_id, state) last seen
        self.takeovers: list[tuple[float, str]] = []  # (UNIX time, robot) robots this tracker took over
        self._released: dict[str, float] = {}  # robot -> monotonic time another tracker's claim went away
        self.status_listener: Callable[[bytes], None] | None = None  # every status payload seen (board)
        live = session.liveliness()
        self._subs = [
            live.declare_subscriber(keys.fleet_member(), self._on_tracker),
            live.declare_subscriber(keys.all_claims(), self._on_claim),
            live.declare_subscriber(keys.all_claim_epochs(), self._on_epoch),
            session.declare_subscriber(keys.all("reference"), self._on_reference),
            session.declare_subscriber(keys.all("status"), self._on_status),
        ]
        self._queryable = session.declare_queryable(keys.fleet_reference(), self._on_query)
        # initial view: who is alive, who claims what (the subscribers above catch later changes)
        self._member_token: Any = None
        self._zenoh = zenoh
        self._query_view()
        # a process that is itself the hub (no router or peer at start) has no link to lose
        self._check_link = self._linked()
        self.link_losses = 0  # [-] times the link to the router was lost (every claim dropped)

    def _query_view(self) -> None:
        """Current member and claim tokens, queued as events (the subscribers catch later changes)."""
        live = self.session.liveliness()
        for key, handler in ((self.keys.fleet_member(), self._on_tracker),
                             (self.keys.all_claims(), self._on_claim),
                             (self.keys.all_claim_epochs(), self._on_epoch)):
            for reply in live.get(key, timeout=SYNC_TIMEOUT):
                if reply.ok is not None:
                    handler(reply.ok, put=True)

    def _linked(self) -> bool:
        info = self.session.info
        return bool(list(info.routers_zid())) or bool(list(info.peers_zid()))

    def announce(self) -> None:
        """Join the assignment: declare this tracker's member token (after :meth:`catch_up`)."""
        self.arbiter.mark_synced()
        if self._member_token is None:
            self._member_token = self.session.liveliness().declare_token(
                self.keys.fleet_member(self.tracker_id))

    # ---------------------------------------------------------------- Zenoh callbacks (any thread)
    def _on_tracker(self, sample: Any, put: bool | None = None) -> None:
        up = put if put is not None else sample.kind == self._sample_put()
        tid = self.keys.last_segment(str(sample.key_expr))
        self._events.append(("tracker_up" if up else "tracker_down", (tid,)))

    def _on_claim(self, sample: Any, put: bool | None = None) -> None:
        parsed = self.keys.parse_claim(str(sample.key_expr))
        if parsed is None:
            return
        up = put if put is not None else sample.kind == self._sample_put()
        self._events.append(("claim_up" if up else "claim_down", parsed))

    def _on_epoch(self, sample: Any, put: bool | None = None) -> None:
        parsed = self.keys.parse_claim_epoch(str(sample.key_expr))
        up = put if put is not None else sample.kind == self._sample_put()
        if parsed is not None and up:  # a record going away changes nothing: the newest seen stays
            self._events.append(("epoch_seen", (parsed[0], parsed[2])))

    def _sample_put(self) -> Any:
        import zenoh

        return zenoh.SampleKind.PUT

    def _on_reference(self, sample: Any) -> None:
        try:
            robot = self.keys.robot_of(str(sample.key_expr))
        except ProtocolError:
            return
        raw = sample.payload.to_bytes()
        with self._lock:
            self.references[robot] = (time.time(), raw)

    def _on_status(self, sample: Any) -> None:
        try:
            d = json.loads(sample.payload.to_bytes())
            robot = self.keys.robot_of(str(sample.key_expr))
            state = GoalState(d["state"]).value
        except (ValueError, KeyError, TypeError, ProtocolError):
            return
        with self._lock:
            self.wire_status[robot] = (d.get("goal_id"), state)
        if self.status_listener is not None:
            self.status_listener(sample.payload.to_bytes())

    def _on_query(self, query: Any) -> None:
        """Reply with every reference whose goal has not ended (as far as the wire says)."""
        with self._lock:
            items = list(self.references.items())
            status = dict(self.wire_status)
        pattern = self._zenoh.KeyExpr(str(query.key_expr))
        for robot, (received, raw) in items:
            key = self.keys.fleet_reference(robot)
            if not pattern.intersects(self._zenoh.KeyExpr(key)):
                continue
            try:
                msg = json.loads(raw)
            except ValueError:
                continue
            if msg.get("type") != "reference":
                continue  # a cancel: nothing to resume
            st = status.get(robot)
            if st is not None and st[0] == msg.get("goal_id") and st[1] in TERMINAL_STATES:
                continue
            reply = {"received": received, "message": msg, "status": list(st) if st else None}
            query.reply(key, json.dumps(reply).encode())

    # ------------------------------------------------------------------------------ loop side
    def catch_up(self, core: FleetCore, want: Callable[[str], bool] | None = None) -> int:
        """Ask the other trackers for the running references, keep them all and submit to ``core``
        those of the robots ``want`` selects (default: every one).

        Returns the number of references submitted.
        """
        self._drain()  # the initial view (members) decides ``want``
        best: dict[str, tuple[float, dict, Any]] = {}
        for reply in self.session.get(self.keys.fleet_reference(), timeout=SYNC_TIMEOUT,
                                      target=self._zenoh.QueryTarget.ALL,
                                      consolidation=self._zenoh.ConsolidationMode.NONE):
            if reply.ok is None:
                continue
            try:
                d = json.loads(reply.ok.payload.to_bytes())
                robot = str(reply.ok.key_expr).rsplit("/", 1)[-1]
                received, msg, st = float(d["received"]), d["message"], d.get("status")
            except (ValueError, KeyError, TypeError):
                continue
            if robot not in best or received > best[robot][0]:
                best[robot] = (received, msg, st)
        n = 0
        for robot, (received, msg, st) in best.items():
            with self._lock:
                if robot in self.references:  # a newer one arrived meanwhile
                    continue
                self.references[robot] = (received, json.dumps(msg).encode())
                if isinstance(st, list) and len(st) == 2 and robot not in self.wire_status:
                    self.wire_status[robot] = (st[0], str(st[1]))
            if want is not None and not want(robot):
                continue
            try:
                core.continue_goal(robot, decode_reference_message(msg))
                n += 1
            except (ProtocolError, ValueError) as exc:
                log.warning("%s: catch-up reference rejected: %s", robot, exc)
        return n

    def update(self, robots: list[str], now: float | None = None, eligible: list[str] | None = None,
               unreachable: list[str] = ()) -> list[str]:
        """Apply the liveliness changes, decide, declare/undeclare claims.

        Returns the robots that became owned (commanded) by this tracker at this update.
        """
        arb = self.arbiter
        self._drain()
        if self._check_link and not self._linked():
            # cut off: drop every claim now; after the link is back, query the view afresh before
            # claiming again (the others may have taken over meanwhile)
            if arb.synced:
                self.link_losses += 1
                log.warning("link to the Zenoh router lost: %d claim(s) dropped", len(arb.held))
                self._undeclare(arb.release_all())
                arb.synced = False
            return []
        if not arb.synced and self._member_token is not None:
            arb.reset_view()
            self._released.clear()
            self._query_view()
            self._drain()
            arb.mark_synced()
            log.info("link to the Zenoh router back: view of %d tracker(s) re-read", len(arb.live_trackers))
        before = arb.active
        fenced = arb.fenced
        arb.set_robots(robots, eligible, unreachable)
        acts = arb.update(time.monotonic() if now is None else now)
        if arb.fenced != fenced:
            log.warning("loop stalled for more than %.3f s: %d claim(s) dropped", arb.stall_limit, len(acts))
        self._undeclare([a for a in acts if a.op is ClaimOp.RELEASE])
        live = self.session.liveliness()
        for act in acts:
            if act.op is ClaimOp.RELEASE:
                continue
            if act.op is ClaimOp.DECLARE:
                self._tokens[act.robot] = live.declare_token(self.keys.claim(act.robot, self.tracker_id))
            else:
                log.info("%s: fresh claim epoch %d (a rival claim was seen)", act.robot, act.epoch)
            old = self._records.pop(act.robot, None)
            self._records[act.robot] = live.declare_token(
                self.keys.claim_epoch(act.robot, self.tracker_id, act.epoch))
            _undeclare_quietly(old)
        gained = sorted(arb.active - before)
        if gained:
            t = time.time()
            self.takeovers.extend((t, r) for r in gained)
            log.info("driving %s", ", ".join(gained))
        lost = sorted(before - arb.active)
        if lost:
            log.info("no longer driving %s", ", ".join(lost))
        return gained

    def _drain(self) -> None:
        while self._events:
            kind, args = self._events.popleft()
            if kind == "claim_down" and args[1] != self.tracker_id:
                self._released[args[0]] = time.monotonic()
            getattr(self.arbiter, kind)(*args)

    def retained_goal(self, robot: str) -> Reference | None:
        """The newest reference retained for ``robot`` if it is a goal the wire does not say ended."""
        with self._lock:
            ref = self.references.get(robot)
            st = self.wire_status.get(robot)
        if ref is None:
            return None
        try:
            msg = decode_reference_message(ref[1])
        except (ProtocolError, ValueError):
            return None
        if not isinstance(msg, Reference) or (st is not None and st[0] == msg.goal_id
                                              and st[1] in TERMINAL_STATES):
            return None
        return msg

    def recently_driven(self, robot: str, window: float = RESUME_WINDOW) -> bool:
        """Whether another tracker's claim on ``robot`` went away less than ``window`` s ago."""
        t = self._released.get(robot)
        return t is not None and time.monotonic() - t <= window

    def _undeclare(self, actions: list) -> None:
        for act in actions:
            _undeclare_quietly(self._tokens.pop(act.robot, None))
            _undeclare_quietly(self._records.pop(act.robot, None))

    def owns(self, robot: str) -> bool:
        return self.arbiter.owns(robot)

    def epoch(self, robot: str) -> int | None:
        """Epoch of this tracker's claim on ``robot`` (None when it holds none)."""
        return self.arbiter.epoch(robot)

    def others_alive(self) -> bool:
        return bool(self.arbiter.live_trackers - {self.tracker_id})

    def release_all(self) -> None:
        """Leave the fleet: undeclare the member token, stop commanding, undeclare every claim."""
        tokens = [self._member_token, *self._tokens.values(), *self._records.values()]
        self._member_token = None
        self.arbiter.release_all()
        self._tokens.clear()
        self._records.clear()
        for tok in tokens:
            if tok is None:
                continue
            try:
                tok.undeclare()
            except Exception:  # noqa: BLE001 - session may be closing
                pass

    def close(self) -> None:
        self.release_all()
        for obj in [*self._subs, self._queryable]:
            try:
                obj.undeclare()
            except Exception:  # noqa: BLE001
                pass


def _undeclare_quietly(tok: Any) -> None:
    if tok is not None:
        try:
            tok.undeclare()
        except Exception:  # noqa: BLE001 - session closing
            pass


class FleetCore(HotStandby, TrackerCore):
    """A :class:`TrackerCore` that runs the goals of the robots it owns or stands by for
    (:mod:`tracker.standby`) and reports only the robots it owns."""

    member: FleetMember | None = None

    def __init__(self, params: TrackerParams | None = None, **kw: Any):
        super().__init__(params, **kw)
        self._standby: dict[str, list[Event]] = {}  # robot -> state changes of its goal not published
        self.hot = HotSet(self.p.tracker_id)
        self._continuing = set()
        self.final_epochs: dict[str, int | None] = {}  # epochs of the claims given up at shutdown
        #: state changes of owned robots' goals not published because the wire already says them (a goal
        #: taken over): the node records them on its goal board, so that it answers for those goals
        self.quiet: list[Event] = []

    def _owned_mask(self) -> np.ndarray:
        m = self.member
        return np.array([m is not None and m.owns(r) for r in self.robots], dtype=bool)

    def tick(self, now: float | None = None) -> tuple[np.ndarray, list[Event]]:
        m = self.member
        if m is None:
            return super().tick(now)
        t = time.time() if now is None else now
        n = len(self.robots)
        with self._lock:
            age = t - self.slots.pt[:n]
        robots = list(self.robots)
        eligible = [r for r, ok in zip(robots, (age <= CLAIM_POSE_AGE * self.p.pose_timeout).tolist(),
                                       strict=True) if ok]
        lost = [robots[i] for i in np.flatnonzero(age > UNREACHABLE_POSE_AGE * self.p.pose_timeout).tolist()]
        gained = m.update(robots, eligible=eligible, unreachable=lost)
        self._update_hot(m, m.arbiter.live_trackers, m.arbiter.held)
        resumed = {r for r in gained if self._resume_takeover(r)}
        send, events = super().tick(t)
        owned = self._owned_mask()
        out: list[Event] = []
        for r in gained:  # taken over: the goal's state changes the wire has not seen
            pend = self._standby.pop(r, [])
            news = [ev for ev in pend if self._news(ev, resumed=r in resumed)]
            out += news
            if pend and not news:
                self._quiet(pend[-1])
        for ev in events:
            i = self.index.get(ev.robot)
            if i is not None and i < owned.size and owned[i]:
                if self._news(ev):
                    out.append(ev)
                else:
                    self._quiet(ev)
            else:
                kept = [e for e in self._standby.get(ev.robot, []) if e.goal_id == ev.goal_id]
                self._standby[ev.robot] = [*kept, ev]
        return send[owned[send]] if send.size else send, out

    def shutdown(self, now: float | None = None) -> tuple[np.ndarray, list[Event]]:
        m = self.member
        if m is not None:
            self.final_epochs = {r: m.epoch(r) for r in self.robots}
        if m is not None and m.others_alive():  # hand over: the others continue the goals
            m.release_all()
            return np.zeros(0, dtype=int), []
        owned = self._owned_mask()
        send, events = super().shutdown(now)
        if m is not None:
            m.release_all()
        keep = [ev for ev in events if (i := self.index.get(ev.robot)) is not None and owned[i]]
        return send[owned[send]] if send.size else send, keep


class FleetTrackerNode(TrackerNode):
    """A tracker that shares the fleet with the other ``--fleet`` trackers under the same prefix."""

    def __init__(self, session: Any, params: TrackerParams | None = None, keys: Keys | None = None,
                 settle: float = DEFAULT_SETTLE, stall_limit: float = DEFAULT_STALL_LIMIT, **kw: Any):
        params = params or TrackerParams()
        keys = keys or Keys()
        core = FleetCore(params)
        super().__init__(session, params, keys, core=core, **kw)
        self.member = FleetMember(session, keys, self.tid, settle=settle, stall_limit=stall_limit)
        n = self.member.catch_up(core, want=core.wants)
        if n:
            log.info("caught up with %d running reference(s)", n)
        core.member = self.member
        self.member.status_listener = self._observe_status
        self.member.announce()

    def _observe_status(self, payload: bytes) -> None:
        """Another tracker's status (Zenoh thread): the goal board keeps it for robots it has recorded."""
        try:
            st = Status.from_dict(json.loads(payload))
        except (ValueError, TypeError, RecursionError):  # ProtocolError is a ValueError
            return
        self.goals.observe(st, payload)

    def tick(self, k: int = 0, deadline: float = 0.0) -> None:
        """One control tick; then the goals taken over without a status to publish are recorded on the
        goal board (answered at once, published by its repeats)."""
        super().tick(k, deadline)
        quiet, self.core.quiet = self.core.quiet, []
        for ev in quiet:
            self.goals.record_state(ev.robot, ev.goal_id, ev.state.value, ev.reason, ev.detail)
            log.info("%s goal %s: answered by this tracker now (%s, taken over)", ev.robot, ev.goal_id,
                     ev.state.value)

    def _tel_speaks(self, slots: np.ndarray) -> np.ndarray:
        """Telemetry only of the robots this tracker owns (tracker.telemetry)."""
        robots, owns = self.core.robots, self.member.owns
        return np.fromiter((owns(robots[i]) for i in slots.tolist()), bool, count=slots.size)

    def _may_report(self, robot: str) -> bool:
        m = getattr(self, "member", None)
        return m is not None and m.owns(robot)

    def _on_reference(self, sample: Any) -> None:
        """References of robots neither owned nor stood by for are only retained (by the member)."""
        robot = self._robot(str(sample.key_expr))
        if robot is not None and self.core.wants(robot):
            super()._on_reference(sample)

    def _cmd_epochs(self, send: np.ndarray) -> list[int]:
        """Claim epoch of each command of slots ``send`` (-1: none, written as null)."""
        robots, m, final = self.core.robots, self.member, self.core.final_epochs
        out = []
        for i in send.tolist():
            e = m.epoch(robots[i])
            if e is None:
                e = final.get(robots[i])
            out.append(-1 if e is None else e)
        return out

    def close(self) -> None:
        self.member.close()
        super().close()
