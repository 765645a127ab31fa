"""The goal log survives a SIGKILL of the service in the middle of 200 concurrent POSTs.

What "got a 202" and "did not" mean here, per request (each request's goal pose is unique, so a row of
the log names the request it came from):

- **accepted**: the client read a 202 and its goal id;
- **refused**: the client read a 4xx (422 ``LAW_INVALID``, 404 ``ROBOT_UNKNOWN``);
- **unanswered**: no response was read (the connection was reset or refused by the kill).

After the restart every accepted goal is in the log, under its id, in a coherent state; no refused
request left a row; an unanswered request may have left one (its insert may have committed before the
kill), and if it did, that row is coherent too.  No other row exists.
"""

from __future__ import annotations

import concurrent.futures as cf
import sqlite3
import threading
import time
from pathlib import Path

import httpx
import pytest

from harness import Procs, ZenohHub, wait_until
from harness.service import start_service, wait_robots
from harness.wait import WaitTimeout
from service.goals.states import ACTIVE_STATES, GoalState

pytestmark = pytest.mark.process

PREFIX = "durable"
ROBOTS = [f"d{i}" for i in range(1, 5)]
N_POSTS = 200  # [-] requests in all
KILL_AFTER = 80  # [-] 202s seen before the SIGKILL
THREADS = 12  # [-] concurrent clients
X_STEP = 0.01  # [m] goal x of request i = i * X_STEP (unique per request)
SETTLE_TIMEOUT = 60.0  # [s] every goal terminal after the restart
#: [s] the POSTs fail when no 202 comes for this long (how long each takes depends on the machine's load:
#: a park goal's admission simulates its closed loop; progress is what is waited for, not a pace)
STALL_TIMEOUT = 60.0
ROW_SPACING = 4.0  # [m] robot k starts at (0, k * ROW_SPACING) and gets goals on its own row
ACTIVE = {s.value for s in ACTIVE_STATES}
TERMINAL = {s.value for s in GoalState} - ACTIVE


def _body(i: int) -> tuple[str, dict, str]:
    """Request i: (robot, body, expected kind) — every 5th a law refused (422), every 7th an unknown robot."""
    k = i % 4
    pose = [round(i * X_STEP, 6), k * ROW_SPACING + 0.25, 0.0]
    if i % 5 == 3:
        return ROBOTS[k], {"pose": pose, "mode": "point", "law": {"name": "eq28"}}, "refused"
    if i % 7 == 5:
        return "ghost", {"pose": pose, "mode": "park"}, "refused"
    return ROBOTS[k], {"pose": pose, "mode": "park"}, "accepted"


def _index(row: dict) -> int:
    return round(row["pose"][0] / X_STEP)


def test_sigkill_during_200_posts_keeps_every_202(procs: Procs, zenoh_hub: ZenohHub, tmp_path: Path):
    db = tmp_path / "goals.sqlite3"
    ep = zenoh_hub.endpoint
    robots = [a for k, r in enumerate(ROBOTS) for a in ("--robot", r, "--pose", f"0,{k * ROW_SPACING},0")]
    procs.refcart("sim", "sim", *robots, "--prefix", PREFIX)
    svc = start_service("service-1", ep, db, procs=procs,
                        extra=["--prefix", PREFIX, "--plan-workers", "1"])
    wait_robots(svc, ROBOTS)

    outcomes: dict[int, tuple[str, object]] = {}
    lock = threading.Lock()
    accepted_count = [0]
    local = threading.local()

    def post(i: int) -> None:
        robot, body, _ = _body(i)
        if not hasattr(local, "client"):
            local.client = svc.client(timeout=STALL_TIMEOUT)
        try:
            r = local.client.post(f"/v1/robots/{robot}/goals", json=body)
        except httpx.HTTPError as exc:
            res: tuple[str, object] = ("unanswered", type(exc).__name__)
        else:
            if r.status_code == 202:
                res = ("accepted", r.json()["id"])
            elif 400 <= r.status_code < 500:
                res = ("refused", r.json()["code"])
            else:
                res = ("other", r.status_code)
        with lock:
            outcomes[i] = res
            accepted_count[0] += res[0] == "accepted"

    with cf.ThreadPoolExecutor(THREADS) as pool:
        futures = [pool.submit(post, i) for i in range(N_POSTS)]
        last = [0, time.monotonic()]  # [-, s monotonic] 202s seen, when the last one came

        def enough() -> bool:
            with lock:
                n = accepted_count[0]
            now = time.monotonic()
            if n > last[0]:
                last[:] = [n, now]
            if now - last[1] > STALL_TIMEOUT or all(f.done() for f in futures):
                raise WaitTimeout(f"{n} goals accepted, none for {now - last[1]:.1f} s "
                                  f"({len(outcomes)} of {N_POSTS} answered): {outcomes}")
            return n >= KILL_AFTER

        wait_until(enough, (KILL_AFTER + 1) * STALL_TIMEOUT, 0.005, f"{KILL_AFTER} goals accepted")
        assert svc.proc.kill() == -9
        cf.wait(futures)

    kinds = {k: [i for i, o in outcomes.items() if o[0] == k] for k in ("accepted", "refused", "unanswered")}
    assert len(outcomes) == N_POSTS and not [o for o in outcomes.values() if o[0] == "other"], outcomes
    # the kill came mid-stream: some of each kind, and every refusal was the one the request was built for
    assert len(kinds["accepted"]) >= KILL_AFTER and kinds["refused"] and kinds["unanswered"], kinds
    assert all(_body(i)[2] == "refused" for i in kinds["refused"]), {
        i: outcomes[i] for i in kinds["refused"] if _body(i)[2] != "refused"}
    assert {outcomes[i][1] for i in kinds["refused"]} == {"LAW_INVALID", "ROBOT_UNKNOWN"}

    # the file after the kill: WAL mode (persistent), the WAL not checkpointed away by a clean close
    with sqlite3.connect(db) as raw:
        assert raw.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert Path(f"{db}-wal").exists()

    svc = start_service("service-2", ep, db, procs=procs, extra=["--prefix", PREFIX, "--plan-workers", "1"])
    rows: dict[str, dict] = {}

    def settled() -> bool:
        with svc.client() as c:
            items = c.get("/v1/goals", params={"limit": 500}).json()["items"]
        rows.clear()
        rows.update({g["id"]: g for g in items})
        return not [g for g in items if g["state"] in ACTIVE]

    wait_until(settled, SETTLE_TIMEOUT, 0.5, lambda: f"no active goal in {sorted(rows)}")

    accepted_ids = {outcomes[i][1]: i for i in kinds["accepted"]}
    missing = set(accepted_ids) - set(rows)
    assert not missing, f"202'd goals lost: {missing}"
    for gid, row in rows.items():
        i = _index(row)
        kind, value = outcomes[i]
        assert kind in ("accepted", "unanswered"), f"row {gid} from a {kind} request {i}: {row}"
        if kind == "accepted":
            assert value == gid
        assert row["robot"] == _body(i)[0] and row["mode"] == "park"
        # coherent: terminal with a time, the reason its state calls for
        assert row["state"] in TERMINAL and row["finished_at"] is not None, row
        assert row["created_at"] <= row["updated_at"] and row["created_at"] <= row["finished_at"], row
        if row["state"] == "preempted":
            assert row["reason"] == "PREEMPTED" and row["detail"].split()[-1] in rows, row
        else:
            assert (row["state"], row["reason"]) == ("aborted", "SERVICE_RESTART"), row
    # per robot: only its newest goal (and the one before, were the kill between the newest's insert and
    # the preemption of the one before) can have been active at the kill; the others were preempted
    for robot in ROBOTS:
        mine = sorted((g for g in rows.values() if g["robot"] == robot), key=lambda g: g["created_at"])
        assert mine and all(g["state"] == "preempted" for g in mine[:-2]), [g["state"] for g in mine]
        assert mine[-1]["state"] == "aborted", mine[-1]
    with svc.client() as c:
        assert c.get("/v1/goals", params={"limit": 1}).json()["total"] == len(rows)


def test_store_pragmas_and_reconciliation_writes(tmp_path: Path):
    from service.goals.store import GoalStore

    db = GoalStore(tmp_path / "g.sqlite3")
    assert db.journal_mode == "wal" and db.pragma("journal_mode") == "wal"
    assert db.pragma("synchronous") == 2  # FULL (NORMAL is 1)
    now = time.time()
    for i, robot in enumerate(("a", "b", "c")):
        db.insert({"id": f"g{i}", "robot": robot, "mode": "park", "state": "accepted", "pose": [0, 0, 0],
                   "tolerance": [0.01, 0.02], "created_at": now - 10 + i, "updated_at": now - 10 + i}, None)
    assert [g["id"] for g in db.active()] == ["g0", "g1", "g2"]
    row = db.transition("g0", "succeeded", None, "done", at=now - 5.0)  # the tracker's time, not ours
    assert row["finished_at"] == now - 5.0 and row["updated_at"] == now - 5.0
    assert db.abort_ids(["g0", "g1", "nope"]) == 1  # g0 is terminal already
    assert db.get("g1")["state"] == "aborted" and db.get("g1")["reason"] == "SERVICE_RESTART"
    assert [g["id"] for g in db.active()] == ["g2"] and db.abort_ids([]) == 0


def test_store_override_and_newest(tmp_path: Path):
    from service.goals.store import GoalStore

    db = GoalStore(tmp_path / "g.sqlite3")
    assert db.newest_id("a") is None and db.override("nope", "canceled", None, None) is None
    now = time.time()
    for i in range(2):
        db.insert({"id": f"g{i}", "robot": "a", "mode": "park", "state": "accepted", "pose": [0, 0, 0],
                   "tolerance": [0.01, 0.02], "created_at": now - 10 + i, "updated_at": now - 10 + i}, None)
    assert db.newest_id("a") == "g1"
    db.transition("g1", "failed", "POSE_STALE")
    row = db.override("g1", "executing", None, "reopened")  # a terminal goal moves back when told so
    assert row["state"] == "executing" and row["finished_at"] is None and row["reason"] is None
    assert db.override("g1", "canceled", "CANCELED", None) is None  # an active goal is not overridden
    row = db.transition("g1", "canceled", "CANCELED")
    assert db.override("g1", "failed", "X", None)["finished_at"] >= row["finished_at"]


def test_store_clamps_a_trackers_time_to_the_goals_life(tmp_path: Path):
    from service.goals.store import GoalStore

    db = GoalStore(tmp_path / "g.sqlite3")
    now = time.time()
    for gid in ("early", "late"):
        db.insert({"id": gid, "robot": gid, "mode": "park", "state": "accepted", "pose": [0, 0, 0],
                   "tolerance": [0.01, 0.02], "created_at": now, "updated_at": now}, None)
    assert db.transition("early", "failed", "POSE_STALE", at=now - 100.0)["finished_at"] == now
    row = db.transition("late", "succeeded", at=now + 1e6)
    assert now <= row["finished_at"] <= time.time()
