"""Reconciliation of the goal log with what trackers report (service.goals.reconcile), over real processes.

The first test plays the tracker's side itself: a liveliness token ``P/alive/tracker/<id>`` and the
queryable ``P/tracker/<id>/goals`` declared on the test's Zenoh session answer what the test decides,
against a real ``refcart serve`` that is SIGKILLed and restarted.  The tests further down run the real
tracker (its queryable and periodic status repeat).
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest

from harness import Procs, ZenohHub, wait_until
from harness.service import Service, start_service, wait_robots

pytestmark = pytest.mark.process

PREFIX = "reconcile"
ROW_SPACING = 4.0  # [m] robot k sits at (0, k * ROW_SPACING)
WINDOW = 3.0  # [s] REFCART_RECONCILE_WINDOW
PERIOD = 1.0  # [s] REFCART_RECONCILE_PERIOD
SETTLE = 30.0  # [s] deadline of each convergence


class StandInTracker:
    """A tracker's recoverable-status side on a test session: its token and its goals queryable."""

    def __init__(self, session, prefix: str, tracker: str) -> None:
        from wire.keys import Keys

        keys = Keys(prefix)
        self.tracker = tracker
        self.goals: dict[str, dict] = {}  # goal id -> status dict answered
        self.queries = 0  # [-] queries answered
        self._lock = threading.Lock()
        key = keys.goals(tracker) if hasattr(keys, "goals") else f"{prefix}/tracker/{tracker}/goals"
        self._key = key
        self._q = session.declare_queryable(key, self._on_query)
        self._token = session.liveliness().declare_token(keys.alive_tracker(tracker))

    def report(self, goal_id: str, robot: str, state: str, t: float, reason: str | None = None) -> None:
        with self._lock:
            self.goals[goal_id] = {"t": t, "robot": robot, "goal_id": goal_id, "state": state,
                                   "reason": reason, "detail": "stand-in"}

    def _on_query(self, query) -> None:
        with self._lock:
            doc = {"tracker": self.tracker, "goals": list(self.goals.values())}
            self.queries += 1
        query.reply(self._key, json.dumps(doc).encode())

    def close(self) -> None:
        self._token.undeclare()
        self._q.undeclare()


def _goal(c, robot: str, pose: list[float]) -> dict:
    r = c.post(f"/v1/robots/{robot}/goals", json={"pose": pose, "mode": "park"})
    assert r.status_code == 202, r.text
    return r.json()


def _state(svc: Service, gid: str) -> dict:
    with svc.client() as c:
        return c.get(f"/v1/goals/{gid}").json()


def test_restart_settles_adopts_and_aborts_by_the_trackers_word(procs: Procs, zenoh_hub: ZenohHub,
                                                                 tmp_path: Path):
    db = tmp_path / "goals.sqlite3"
    robots = ["r1", "r2", "r3", "r4"]
    sim_args = [a for k, r in enumerate(robots) for a in ("--robot", r, "--pose", f"0,{k * ROW_SPACING},0")]
    procs.refcart("sim", "sim", *sim_args, "--prefix", PREFIX)
    env = {"REFCART_RECONCILE_WINDOW": str(WINDOW), "REFCART_RECONCILE_PERIOD": str(PERIOD)}
    extra = ["--prefix", PREFIX, "--plan-workers", "1"]
    svc = start_service("service-1", zenoh_hub.endpoint, db, procs=procs, extra=extra, env=env)
    wait_robots(svc, robots)
    with svc.client() as c:
        posted = [_goal(c, r, [0.5, k * ROW_SPACING, 0.0]) for k, r in enumerate(robots)]
    g = [p["id"] for p in posted]
    assert svc.proc.kill() == -9  # no tracker on this prefix: all four were active

    fake = StandInTracker(zenoh_hub.session, PREFIX, "standin")
    try:
        t_done = time.time()  # [s] when the stand-in says g[0] ended: after its creation, before the restart
        assert t_done > posted[0]["created_at"]
        fake.report(g[0], "r1", "succeeded", t_done)
        fake.report(g[1], "r2", "executing", time.time())
        t_start = time.monotonic()
        svc = start_service("service-2", zenoh_hub.endpoint, db, procs=procs, extra=extra, env=env)
        # /readyz waited for the start reconciliation: the outcome is there at once
        first = _state(svc, g[0])
        assert (first["state"], first["finished_at"]) == ("succeeded", t_done), first
        assert fake.queries >= 1
        # g[2], g[3]: no tracker knows them: aborted once the window has passed, not before
        for gid in g[2:]:
            aborted = _state(svc, gid)
            assert (aborted["state"], aborted["reason"]) == ("aborted", "SERVICE_RESTART"), aborted
        assert time.monotonic() - t_start >= WINDOW
        # ...a guess a tracker's later word overrides: it ended g[2] preempted (a newer goal came to it), and
        # it still runs g[3] (reopened: the robot's newest goal), which then succeeds
        t_pre = time.time()
        fake.report(g[2], "r3", "preempted", t_pre, reason="PREEMPTED")
        fake.report(g[3], "r4", "executing", t_pre)
        wait_until(lambda: _state(svc, g[2])["state"] == "preempted", SETTLE, 0.2, "g2 preempted")
        pre = _state(svc, g[2])
        assert (pre["reason"], pre["finished_at"]) == ("PREEMPTED", t_pre), pre
        wait_until(lambda: _state(svc, g[3])["state"] == "executing", SETTLE, 0.2, "g3 reopened")
        t_ok = time.time()
        fake.report(g[3], "r4", "succeeded", t_ok)
        wait_until(lambda: _state(svc, g[3])["state"] == "succeeded", SETTLE, 0.2, "g3 succeeded")
        assert _state(svc, g[3])["finished_at"] == t_ok
        # g[1] was adopted: still running after the window
        adopted = _state(svc, g[1])
        assert adopted["state"] == "executing" and adopted["finished_at"] is None, adopted
        with svc.client() as c:
            assert c.get("/v1/robots/r2").json()["current_goal"] == g[1]
        # then it ends and its status is lost: the periodic round learns it
        t_end = time.time()
        fake.report(g[1], "r2", "failed", t_end, reason="POSE_STALE")
        wait_until(lambda: _state(svc, g[1])["state"] == "failed", SETTLE, 0.2, "g1 failed")
        last = _state(svc, g[1])
        assert (last["reason"], last["finished_at"]) == ("POSE_STALE", t_end), last
        # a terminal goal never changes again, whatever a tracker says later (a new active goal keeps
        # the periodic rounds going; no tracker knows it, and after start that aborts nothing)
        with svc.client() as c:
            g4 = _goal(c, "r3", [0.8, 2 * ROW_SPACING, 0.0])["id"]
        fake.report(g[0], "r1", "executing", time.time())
        n = fake.queries
        wait_until(lambda: fake.queries >= n + 2, SETTLE, 0.2, "two more rounds")
        assert _state(svc, g[0])["state"] == "succeeded"
        assert _state(svc, g4)["state"] in ("accepted", "waiting")
    finally:
        fake.close()


# ---------------------------------------------------------------------------- with the real tracker

REAL_PREFIX = "reconcile-real"
POSE_TIMEOUT = 0.5  # [s] the tracker's (as the fleet tests: two shared cores)
GOAL_TIMEOUT = 90.0  # [s] a 3 m path goal ends, outage included


def _tracker_truth(session, prefix: str, tracker: str, goal_id: str) -> dict | None:
    """The status the tracker answers for ``goal_id`` on its goals queryable (None: it knows nothing)."""
    from wire.keys import Keys

    for reply in session.get(f"{Keys(prefix).goals(tracker)}?goal_id={goal_id}", timeout=2.0):
        if reply.ok is not None:
            for st in json.loads(reply.ok.payload.to_bytes())["goals"]:
                if st["goal_id"] == goal_id:
                    return st
    return None


def _topology(procs: Procs, endpoint: str, db: Path, name: str = "service") -> Service:
    """``refcart tracker --id trk`` and ``refcart sim`` (cart1 at the origin) on ``endpoint``, then the
    service (one planning worker)."""
    procs.refcart("tracker", "tracker", "--id", "trk", "--connect", endpoint, "--prefix", REAL_PREFIX,
                  "--pose-timeout", str(POSE_TIMEOUT), connect=False).wait_ready("tracker trk at")
    procs.refcart("sim", "sim", "--robot", "cart1", "--pose", "0,0,0", "--rate", "50", "--connect", endpoint,
                  "--prefix", REAL_PREFIX, connect=False).wait_ready("simulating")
    svc = start_service(name, endpoint, db, procs=procs,
                        extra=["--prefix", REAL_PREFIX, "--plan-workers", "1"])
    wait_robots(svc, ["cart1"])
    return svc


def _wait_terminal(svc: Service, gid: str, timeout: float = GOAL_TIMEOUT) -> dict:
    box: dict = {}

    def done() -> bool:
        box.update(_state(svc, gid))
        return box["finished_at"] is not None

    wait_until(done, timeout, 0.3, lambda: f"goal {gid} terminal (now {box.get('state')})")
    return box


def _assert_log_is_truth(row: dict, truth: dict | None) -> None:
    assert truth is not None, "the tracker knows the goal"
    assert truth["state"] not in ("accepted", "executing", "parking"), truth
    assert (row["state"], row["reason"]) == (truth["state"], truth["reason"]), (row, truth)
    assert row["finished_at"] == truth["t"], (row, truth)


def test_router_outage_mid_goal_converges_to_the_trackers_truth(procs: Procs, tmp_path: Path):
    """A router on its own; 3 s into a 3 m goal it is killed for 1.5 s and restarted on the same port.
    Whatever the status published during the outage, the goal log ends equal to the tracker's word."""
    from harness import free_endpoint
    from tracker.params import TrackerParams

    ep = free_endpoint()
    router = procs.python("router", "-m", "session.router", "--listen", ep)
    router.wait_ready("ready ")
    svc = _topology(procs, ep, tmp_path / "goals.sqlite3")
    with svc.client() as c:
        r = c.post("/v1/robots/cart1/goals", json={"pose": [3.0, 0.0, 0.0]})
        assert r.status_code == 202, r.text
    gid, t_post = r.json()["id"], time.monotonic()
    wait_until(lambda: _state(svc, gid)["state"] == "executing", 30, 0.1, "executing")
    wait_until(lambda: time.monotonic() - t_post >= 3.0, 10, 0.05, "3 s into the goal")
    assert _state(svc, gid)["finished_at"] is None  # the outage starts mid-goal
    assert router.kill() == -9
    t_down = time.monotonic()
    wait_until(lambda: time.monotonic() - t_down >= 1.5, 5, 0.05, "a 1.5 s outage")
    router = procs.python("router-2", "-m", "session.router", "--listen", ep)
    router.wait_ready("ready ")
    row = _wait_terminal(svc, gid)
    from session import zconf

    session = zconf.open_session(zconf.ZenohSetup(connect=[ep], mode="client"))
    try:
        truth = _tracker_truth(session, REAL_PREFIX, "trk", gid)
    finally:
        session.close()
    _assert_log_is_truth(row, truth)
    if "hold_grace" in TrackerParams.__dataclass_fields__:  # the tracker holds a goal through an outage
        assert row["state"] == "succeeded", row


def test_service_killed_mid_goal_and_restarted_after_its_end(procs: Procs, zenoh_hub: ZenohHub,
                                                              tmp_path: Path):
    """SIGKILL of the service while a goal runs; restarted once the tracker has ended it: the log says
    the tracker's outcome at the tracker's time, not aborted."""
    db = tmp_path / "goals.sqlite3"
    svc = _topology(procs, zenoh_hub.endpoint, db, "service-1")
    with svc.client() as c:
        r = c.post("/v1/robots/cart1/goals", json={"pose": [1.5, 0.0, 0.0]})
        assert r.status_code == 202, r.text
    gid = r.json()["id"]
    wait_until(lambda: _state(svc, gid)["state"] == "executing", 30, 0.1, "executing")
    assert svc.proc.kill() == -9
    truth: dict = {}

    def ended() -> bool:
        truth.update(_tracker_truth(zenoh_hub.session, REAL_PREFIX, "trk", gid) or {})
        return truth.get("state") not in (None, "accepted", "executing", "parking")

    wait_until(ended, GOAL_TIMEOUT, 0.3, lambda: f"the tracker ends {gid} ({truth})")
    assert truth["state"] == "succeeded", truth
    svc = start_service("service-2", zenoh_hub.endpoint, db, procs=procs,
                        extra=["--prefix", REAL_PREFIX, "--plan-workers", "1"])
    row = _state(svc, gid)  # /readyz waited for the start reconciliation
    _assert_log_is_truth(row, truth)


def test_a_status_lost_in_a_router_outage_is_learnt_on_reconnection(procs: Procs, tmp_path: Path):
    """The goal ends while the router is down (the stand-in publishes nothing: the status is lost by
    construction); the periodic round is 10 min away, so only the reconnection can teach the service."""
    from harness import free_endpoint
    from session import zconf

    ep = free_endpoint()
    procs.python("router", "-m", "session.router", "--listen", ep).wait_ready("ready ")
    procs.refcart("sim", "sim", "--robot", "r1", "--pose", "0,0,0", "--connect", ep, "--prefix", PREFIX,
                  connect=False).wait_ready("simulating")
    svc = start_service("service", ep, tmp_path / "goals.sqlite3", procs=procs,
                        extra=["--prefix", PREFIX, "--plan-workers", "1"],
                        env={"REFCART_RECONCILE_PERIOD": "600"})
    wait_robots(svc, ["r1"])
    session = zconf.open_session(zconf.ZenohSetup(connect=[ep], mode="client"))
    fake = StandInTracker(session, PREFIX, "standin")
    try:
        with svc.client() as c:
            gid = _goal(c, "r1", [0.5, 0.0, 0.0])["id"]
        fake.report(gid, "r1", "executing", time.time())
        assert procs.get("router").kill() == -9
        t_end = time.time()
        fake.report(gid, "r1", "succeeded", t_end)
        t_down = time.monotonic()
        wait_until(lambda: time.monotonic() - t_down >= 1.5, 5, 0.05, "a 1.5 s outage")
        assert _state(svc, gid)["state"] == "accepted"  # nothing learnt while the router is down
        procs.python("router", "-m", "session.router", "--listen", ep).wait_ready("ready ")
        wait_until(lambda: _state(svc, gid)["state"] == "succeeded", 20, 0.2, "succeeded after the outage")
        assert _state(svc, gid)["finished_at"] == t_end
    finally:
        fake.close()
        session.close()
