"""One tracker's membership in the fleet: the claims of :mod:`tracker.fleet.claims` on Zenoh liveliness.

:class:`FleetMember` is the Zenoh side of a :class:`~tracker.fleet.claims.ClaimArbiter`: it watches the
tracker tokens ``P/alive/tracker/*`` and the claim tokens ``P/claim/*/*``, declares and undeclares
this tracker's claims and their claim records (the epoch of each claim, ``P/fleet/epoch/*/*/*``),
remembers every robot's newest reference and status, and answers the catch-up query
``P/fleet/reference/<robot>`` of a tracker that starts while goals are running.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from tracker.fleet.claims import DEFAULT_SETTLE, DEFAULT_STALL_LIMIT, ClaimArbiter, ClaimOp
from wire.errors import ProtocolError
from wire.keys import Keys
from wire.payloads import Reference, decode_reference_message
from wire.states import TERMINAL_STATES, GoalState

__all__ = ["FleetMember", "RESUME_WINDOW", "SYNC_TIMEOUT"]

log = logging.getLogger("refcart.fleet")

SYNC_TIMEOUT = 2.0  # [s] initial liveliness and catch-up queries
#: a robot taken over within this time of another tracker's claim going away was being driven: if
#: its goal had ended on this standby (which missed poses), the goal is resumed rather than ended
RESUME_WINDOW = 1.0  # [s]


class FleetMember:
    """One tracker's membership in the fleet.

    Parameters
    ----------
    session : zenoh.Session
    keys : Keys
    tracker_id : str
    settle, stall_limit : float
        [s] see :class:`~tracker.fleet.claims.ClaimArbiter`.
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
    def catch_up(self, continue_goal: Callable[[str, Reference], None],
                 want: Callable[[str], bool] | None = None) -> int:
        """Ask the other trackers for the running references, keep them all and hand to
        ``continue_goal(robot, msg)`` (:meth:`tracker.fleet.standby.HotStandby.continue_goal`) those of the
        robots ``want`` selects (default: every one).

        Returns the number of references handed on.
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
                continue_goal(robot, decode_reference_message(msg))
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

    def reference(self, robot: str) -> tuple[float, bytes] | None:
        """The newest reference message retained for ``robot``: (received [s UNIX], raw), or None."""
        with self._lock:
            return self.references.get(robot)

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
