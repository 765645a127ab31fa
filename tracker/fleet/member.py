"""One tracker's membership in the fleet: the claims of :mod:`tracker.fleet.claims` on Zenoh liveliness.

:class:`FleetMember` is the Zenoh side of a :class:`~tracker.fleet.claims.ClaimArbiter`: it watches the
tracker tokens ``P/alive/tracker/*`` and the claim tokens ``P/claim/*/*``, declares and undeclares
this tracker's claims and their claim records (the epoch of each claim, ``P/fleet/epoch/*/*/*``),
remembers every robot's newest reference and status, and answers the catch-up query
``P/fleet/reference/<robot>`` of a tracker that starts while goals are running, or that re-syncs after a
stall or a lost link (:mod:`tracker.fleet.resync`).

**Re-sync.**  A member whose loop stalled beyond the stall limit, or whose link to the router was lost,
may have missed references and statuses while another tracker drove its robots.  It claims nothing
until it has re-synced: a worker thread (the control loop goes on, commanding nothing) re-reads the
liveliness view and asks every member for the references it holds running (``P/fleet/reference/*``) and
for its goal board (``P/tracker/*/goals``: the goals that ended); it tries again until the view holds this
member's own token and every other member answered both whole (an end marker closes each member's answer
to the first, with the number of replies it sent).  On the loop thread it then adopts the fleet's view
(:mod:`tracker.fleet.resync`: the newest reference per robot, the goals ended elsewhere) and hands it to
the ownership policy, which drops the goals that ended elsewhere from its core and continues each robot's
current goal; only then may it claim again.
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
from tracker.fleet.resync import (
    Reply,
    RobotView,
    end_marker,
    merge,
    newest,
    parse_board,
    parse_end_marker,
    parse_reply,
)
from wire.errors import ProtocolError
from wire.keys import Keys, validate_robot_id
from wire.payloads import Reference, Status, decode_reference_message
from wire.states import TERMINAL_STATES, GoalState

__all__ = ["FleetMember", "RESUME_WINDOW", "RESYNC_RETRY", "SYNC_TIMEOUT"]

log = logging.getLogger("refcart.fleet")

SYNC_TIMEOUT = 2.0  # [s] initial liveliness and catch-up queries
#: a robot taken over within this time of another tracker's claim going away was being driven: if
#: its goal had ended on this standby (which missed poses), the goal is resumed rather than ended
RESUME_WINDOW = 1.0  # [s]
#: query parameter of a re-sync's catch-up query: each member ends its answer with an end marker
RESYNC_PARAMETER = "resync=1"
#: a member known before a stall is waited for this long at most (it may have died while this one was cut
#: off, its token gone unseen): then only the members the view shows alive must answer
RESYNC_EXPECT_FOR = 5.0  # [s]
#: a re-sync that came back void (link down at either end, a query failed) is tried again after this
RESYNC_RETRY = 0.25  # [s]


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
        self._cut = False  # the link is down now
        self.resyncs = 0  # [-] re-syncs completed after a stall or a lost link
        self.resync_attempts = 0  # [-] re-sync workers that came back (complete or void)
        self._resync_wanted = False  # a stall or a lost link since the last re-sync started
        self._resync_running = False  # a re-sync worker is out (its answer comes as an event)
        self._resync_after = 0.0  # [s monotonic] no re-sync starts before (a void one is retried later)
        self._replay: list[tuple[str, tuple]] | None = None  # view events applied while it is out
        #: members known before the stall / link loss and not seen leaving since: they must answer
        self._resync_expect: set[str] | None = None
        self._resync_since = 0.0  # [s monotonic] first attempt of the re-sync under way
        self._resynced: dict[str, RobotView] | None = None  # the fleet's view, for the policy to apply

    def _query_view(self, sink: Any = None) -> None:
        """Current member and claim tokens, appended as events to ``sink`` (default: the event queue; the
        subscribers catch later changes)."""
        live = self.session.liveliness()
        for key, handler in ((self.keys.fleet_member(), self._on_tracker),
                             (self.keys.all_claims(), self._on_claim),
                             (self.keys.all_claim_epochs(), self._on_epoch)):
            for reply in live.get(key, timeout=SYNC_TIMEOUT):
                if reply.ok is not None:
                    handler(reply.ok, put=True, sink=sink)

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
    def _on_tracker(self, sample: Any, put: bool | None = None, sink: Any = None) -> None:
        up = put if put is not None else sample.kind == self._sample_put()
        tid = self.keys.last_segment(str(sample.key_expr))
        (self._events if sink is None else sink).append(("tracker_up" if up else "tracker_down", (tid,)))

    def _on_claim(self, sample: Any, put: bool | None = None, sink: Any = None) -> None:
        parsed = self.keys.parse_claim(str(sample.key_expr))
        if parsed is None:
            return
        up = put if put is not None else sample.kind == self._sample_put()
        (self._events if sink is None else sink).append(("claim_up" if up else "claim_down", parsed))

    def _on_epoch(self, sample: Any, put: bool | None = None, sink: Any = None) -> None:
        parsed = self.keys.parse_claim_epoch(str(sample.key_expr))
        up = put if put is not None else sample.kind == self._sample_put()
        if parsed is not None and up:  # a record going away changes nothing: the newest seen stays
            (self._events if sink is None else sink).append(("epoch_seen", (parsed[0], parsed[2])))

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
        """Reply with every reference whose goal has not ended (as far as the wire says), each naming this
        tracker; a re-sync's query (parameter ``resync=1``) gets an end marker last, with the number of
        replies sent (:func:`tracker.fleet.resync.end_marker`), so that the asker knows whether all of this
        member's answer reached it."""
        try:
            resync = query.parameters.get("resync") == "1"
        except Exception:  # noqa: BLE001 - no parameters
            resync = False
        with self._lock:
            items = list(self.references.items())
            status = dict(self.wire_status)
        pattern = self._zenoh.KeyExpr(str(query.key_expr))
        sent = 0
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
            reply = {"tracker": self.tracker_id, "received": received, "message": msg,
                     "status": list(st) if st else None}
            query.reply(key, json.dumps(reply).encode())
            sent += 1
        if resync:
            query.reply(self.keys.fleet_reference(self.tracker_id), end_marker(self.tracker_id, sent))

    # ------------------------------------------------------------------------------ loop side
    def catch_up(self, continue_goal: Callable[[str, Reference], None],
                 want: Callable[[str], bool] | None = None) -> int:
        """Ask the other trackers for the running references, keep the newest of each robot
        (:func:`tracker.fleet.resync.merge`) and hand to ``continue_goal(robot, msg)``
        (:meth:`tracker.fleet.standby.HotStandby.continue_goal`) those of the robots ``want`` selects
        (default: every one) that did not reach this tracker directly.  Blocking: at start only.

        Returns the number of references handed on.
        """
        self._drain()  # the initial view (members) decides ``want``
        views = self._apply_view(*self._fleet_view()[:3])
        n = 0
        for robot, view in views.items():
            if view.current is None or view.local or (want is not None and not want(robot)):
                continue
            continue_goal(robot, view.current)
            n += 1
        return n

    def _fleet_view(self, boards: bool = False) -> tuple[dict[str, RobotView], dict[str, bytes],
                                                         dict[str, tuple], frozenset[str]]:
        """Ask every member for its running references (``P/fleet/reference/*``) and, with ``boards``, for
        its goal board (``P/tracker/*/goals``: the goals that ended), and merge the answers with what this
        member holds (blocking, up to :data:`SYNC_TIMEOUT` per query; any thread).

        Returns the views, the snapshot of the retained references and statuses they were merged with,
        and the trackers whose answers both arrived whole (with ``boards``: as many references as its end
        marker says it sent, and its board).
        """
        zenoh = self._zenoh
        every = {"timeout": SYNC_TIMEOUT, "target": zenoh.QueryTarget.ALL,
                 "consolidation": zenoh.ConsolidationMode.NONE,
                 "congestion_control": zenoh.CongestionControl.BLOCK}  # replies wait, not dropped
        replies: list[Reply] = []
        got: dict[str, int] = {}  # tracker -> replies received from it
        ends: dict[str, int] = {}  # tracker -> replies it says it sent (its end marker)
        selector = self.keys.fleet_reference() + (f"?{RESYNC_PARAMETER}" if boards else "")
        for reply in self.session.get(selector, **every):
            if reply.ok is None:
                continue
            try:
                d = json.loads(reply.ok.payload.to_bytes())
            except (ValueError, RecursionError):
                continue
            end = parse_end_marker(d)
            if end is not None:
                ends[end[0]] = end[1]
                continue
            if isinstance(d, dict) and isinstance(d.get("tracker"), str):
                got[d["tracker"]] = got.get(d["tracker"], 0) + 1
            try:
                robot = validate_robot_id(str(reply.ok.key_expr).rsplit("/", 1)[-1])
            except ProtocolError:
                continue
            rep = parse_reply(robot, d)
            if rep is not None:
                replies.append(rep)
        answered = {t for t, n in ends.items() if got.get(t, 0) == n}  # whole answers
        statuses: list[Status] = []
        boarded: set[str] = set()
        if boards:
            for reply in self.session.get(self.keys.goals(), **every):
                if reply.ok is None:
                    continue
                board = parse_board(reply.ok.payload.to_bytes())
                if board is not None and str(reply.ok.key_expr) == self.keys.goals(board[0]):
                    boarded.add(board[0])
                    statuses += board[1]
        with self._lock:
            local = {r: raw for r, (_, raw) in self.references.items()}
            status = dict(self.wire_status)
        return merge(replies, statuses, local, status), local, status, frozenset(answered & boarded)

    def _apply_view(self, views: dict[str, RobotView], local: dict[str, bytes],
                    status: dict[str, tuple]) -> dict[str, RobotView]:
        """Adopt the fleet's ``views`` (merged with the snapshot ``local``, ``status``): the current
        references and their statuses; the terminal statuses learnt go to :attr:`status_listener` (the goal
        board).  What reached this member after the snapshot is newer than anything the snapshot saw and
        is kept.  Returns the views as adopted."""
        out: dict[str, RobotView] = {}
        learnt: list[Status] = []  # terminal statuses of other trackers: for the goal board
        with self._lock:
            for robot, v in views.items():
                learnt += [st for st in v.final.values() if st.tracker != self.tracker_id]
                now = self.references.get(robot)
                if now is not None and now[1] is not local.get(robot):  # arrived meanwhile: newer
                    try:
                        msg = decode_reference_message(now[1])
                    except (ProtocolError, ValueError):
                        msg = None
                    if isinstance(msg, Reference):
                        cur = newest([m for m in (v.current, msg) if m is not None])
                        v = RobotView(cur, now[1] if cur is msg else v.raw, v.status, v.ended, v.final,
                                      local=cur is msg)
                if v.current is not None and not v.local:
                    self.references[robot] = (time.time(), v.raw)
                if v.status is not None and self.wire_status.get(robot) == status.get(robot):
                    self.wire_status[robot] = v.status  # (a status seen meanwhile is newer: kept)
                out[robot] = v
        if self.status_listener is not None:
            for st in learnt:
                self.status_listener(st.encode())
        return out

    def update(self, robots: list[str], now: float | None = None, eligible: list[str] | None = None,
               unreachable: list[str] = ()) -> list[str]:
        """Apply the liveliness changes, decide, declare/undeclare claims.

        After a stall or a lost link nothing is claimed until a re-sync with the fleet has completed
        (see the module docstring); :meth:`take_resync` then gives the fleet's view once.

        Returns the robots that became owned (commanded) by this tracker at this update.
        """
        arb = self.arbiter
        self._drain()
        if self._check_link and not self._linked():
            # cut off: drop every claim now; after the link is back, re-sync (the view afresh, the
            # references and statuses missed) before claiming again: the others may have taken over
            if not self._cut:
                self._cut = True
                self.link_losses += 1
                log.warning("link to the Zenoh router lost: %d claim(s) dropped", len(arb.held))
                self._undeclare(arb.release_all())
            arb.synced = False
            self._resync_wanted = True
            return []
        if self._cut:
            self._cut = False
            log.info("link to the Zenoh router back: re-syncing with the fleet before claiming")
        if self._resync_wanted:
            self._start_resync()
        before = arb.active
        fenced, stalls = arb.fenced, arb.stalls
        arb.set_robots(robots, eligible, unreachable)
        acts = arb.update(time.monotonic() if now is None else now)
        if arb.stalls != stalls:
            log.warning("loop stalled for more than %.3f s: %d claim(s) dropped; re-syncing with the fleet "
                        "before claiming", arb.stall_limit, len(acts) if arb.fenced != fenced else 0)
            self._resync_wanted = True
            self._start_resync()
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

    # ------------------------------------------------------------------------------- re-sync
    @property
    def resyncing(self) -> bool:
        """Whether a re-sync is wanted or under way (nothing is claimed meanwhile)."""
        return self._resync_wanted or self._resync_running

    def take_resync(self) -> dict[str, RobotView] | None:
        """The fleet's view adopted by the re-sync completed at the last :meth:`update` (once), else None."""
        views, self._resynced = self._resynced, None
        return views

    def _start_resync(self) -> None:
        """Start the re-sync worker (loop thread) unless one is out, the member has not joined, or a void
        one is waiting to be tried again; claims stay off until its answer is applied."""
        self.arbiter.synced = False
        if self._resync_running or self._member_token is None or time.monotonic() < self._resync_after:
            return
        self._resync_wanted = False
        self._resync_running = True
        self._replay = []
        if self._resync_expect is None:  # the first attempt of this re-sync: the members known until now
            self._resync_expect = set(self.arbiter.live_trackers - {self.tracker_id})
            self._resync_since = time.monotonic()
        threading.Thread(target=self._resync_worker, name=f"fleet-resync-{self.tracker_id}",
                         daemon=True).start()

    def _resync_worker(self) -> None:
        """Worker thread: the liveliness view, the fleet's references and goal boards, handed to the loop as
        one event.  Void (tried again) unless the link was up at both ends, the fresh view holds this
        member's own token (the router has its session's declarations again) and every other member of that
        view answered both queries whole (right after a reconnection a query can reach only this session's
        own queryables)."""
        view: list[tuple[str, tuple]] = []
        result = None
        try:
            if self._linked() or not self._check_link:
                self._query_view(sink=view)
                members = {args[0] for kind, args in view if kind == "tracker_up"}
                result = self._fleet_view(boards=True)
                if self.tracker_id not in members or (self._check_link and not self._linked()):
                    log.info("re-sync incomplete (the fleet's view is not complete yet), trying again")
                    result = None
        except Exception as exc:  # noqa: BLE001 - a closing session; the loop tries again
            log.warning("re-sync with the fleet failed: %s", exc)
            result = None
        self._events.append(("resync_done", (view, result)))

    def _finish_resync(self, view: list[tuple[str, tuple]], result: Any) -> None:
        """Loop thread: the worker's answer.  The liveliness view is replaced by the fresh one, then the
        changes seen since the worker started are applied again in order (each is idempotent); the fleet's
        references and statuses are adopted and the arbiter may claim again."""
        self._resync_running = False
        self.resync_attempts += 1
        replay, self._replay = self._replay or [], None
        if result is None or self._resync_wanted:
            self._resync_wanted = True  # void, or overtaken by another stall / lost link: again
            if result is None:
                self._resync_after = time.monotonic() + RESYNC_RETRY
            return
        arb = self.arbiter
        arb.reset_view()
        self._released.clear()
        for kind, args in [*view, *replay]:
            self._apply_event(kind, args)
        # every member known alive, now or before the stall (unless seen leaving), must have answered whole:
        # right after a reconnection a query can reach only this session's own queryables
        before = self._resync_expect or set()
        if time.monotonic() - self._resync_since > RESYNC_EXPECT_FOR:
            before = set()
        missing = ((arb.live_trackers - {self.tracker_id}) | before) - result[3]
        if missing:
            log.info("re-sync incomplete (no whole answer from %s), trying again", ", ".join(sorted(missing)))
            self._resync_wanted = True
            self._resync_after = time.monotonic() + RESYNC_RETRY
            return
        self._resync_expect = None
        views = self._apply_view(*result[:3])
        self._resynced = views
        self.resyncs += 1
        arb.mark_synced()
        ended = sum(len(v.ended) for v in views.values())
        running = sum(v.current is not None for v in views.values())
        log.info("re-synced with the fleet: %d tracker(s), %d running goal(s), %d ended goal(s) known",
                 len(arb.live_trackers), running, ended)

    def _apply_event(self, kind: str, args: tuple) -> None:
        if kind == "claim_down" and args[1] != self.tracker_id:
            self._released[args[0]] = time.monotonic()
        if kind == "tracker_down" and self._resync_expect is not None:
            self._resync_expect.discard(args[0])  # it left: no answer expected from it
        getattr(self.arbiter, kind)(*args)

    def _drain(self) -> None:
        while self._events:
            kind, args = self._events.popleft()
            if kind == "resync_done":
                self._finish_resync(*args)
                continue
            self._apply_event(kind, args)
            if self._replay is not None:
                self._replay.append((kind, args))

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
