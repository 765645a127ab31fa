"""The goal log's bounds through the API, in process (the real app and runtime, an in-process planner and a
:class:`~service.robots.transport.LocalTransport`): a full log answers 507 ``STORAGE_FULL`` (never 500)
and ``/readyz`` says so, a cancel on a full log still reaches the tracker, retention runs and makes room,
a reference over the cap keeps its summary only.

The log is filled for real: ``db_max_bytes`` is SQLite's ``PRAGMA max_page_count``, past which SQLite
fails a write with ``SQLITE_FULL`` as on a full disk.
"""

from __future__ import annotations

import sqlite3
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.api.dependencies import get_runtime
from service.errors import StorageFull
from service.goals.store import GoalStore
from service.planning import InlinePlanner
from service.robots.transport import LocalTransport
from service.runtime import Runtime
from service.settings import Settings
from wire.payloads import Cancel, Pose

pytestmark = pytest.mark.unit

TOKEN = "test-token-storage"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
CAP = 64 * 1024  # [bytes] the goal log's cap (the least allowed): about a hundred point goals
REF_CAP = 4096  # [bytes] the longest reference kept under it (ready needs room for a goal with one)
ROBOTS = 400  # [-] more than a CAP-sized log holds goals for
SPACING = 2.0  # [m] between two robots' lanes
WAIT = 30.0  # [s] deadline of every poll


@dataclass
class App:
    client: TestClient
    runtime: Runtime
    transport: LocalTransport

    def post(self, k: int) -> object:
        """A point goal for robot k, seen now (the robots come one by one: the schedule's work grows with
        the carts it knows)."""
        self.transport.announce(f"r{k:03d}", Pose(t=time.time(), x=k * SPACING, y=0.0, theta=0.0))
        return self.client.post(f"/v1/robots/r{k:03d}/goals", headers=AUTH,
                                json={"pose": [k * SPACING, 1.0, 0.0], "mode": "point"})

    def ready(self) -> tuple[int, dict]:
        r = self.client.get("/readyz")
        return r.status_code, r.json()

    def wait_ready(self, status: int) -> dict:
        deadline = time.monotonic() + WAIT
        code, body = self.ready()
        while code != status and time.monotonic() < deadline:
            time.sleep(0.05)
            code, body = self.ready()
        assert code == status, body
        return body

    def cancels(self, gid: str) -> int:
        return sum(isinstance(m, Cancel) and m.goal_id == gid for _, m in self.transport.sent)


@contextmanager
def in_process(tmp: Path, **settings) -> Iterator[App]:
    s = Settings(token=TOKEN, db_path=tmp / "g.sqlite3", map_store=tmp / "map", pose_stale_after=3600.0,
                 **settings)
    transport = LocalTransport()
    runtime = Runtime(s, planner=InlinePlanner(), transport=transport)
    for k in range(3):
        transport.announce(f"r{k:03d}", Pose(t=time.time(), x=k * SPACING, y=0.0, theta=0.0))
    app = create_app(s)
    app.dependency_overrides[get_runtime] = lambda: runtime
    with TestClient(app, raise_server_exceptions=False) as client:  # a 500 is an answer, not a raise
        yield App(client, runtime, transport)


def fill(app: App) -> tuple[list[str], object]:
    """One point goal per robot until the log refuses one; returns the goals taken and the refusal."""
    taken = []
    for k in range(ROBOTS):
        r = app.post(k)
        if r.status_code != 202:
            return taken, r
        taken.append(r.json()["id"])
    raise AssertionError(f"the log took {ROBOTS} goals: it never filled")


def fill_one(app: App) -> tuple[list[str], object]:
    """Point goals of one robot, each preempting the one before, until the log refuses one."""
    taken = []
    for _ in range(ROBOTS * 2):
        r = app.client.post("/v1/robots/r000/goals", headers=AUTH,
                            json={"pose": [0.0, 1.0, 0.0], "mode": "point"})
        if r.status_code != 202:
            return taken, r
        taken.append(r.json()["id"])
    raise AssertionError(f"the log took {len(taken)} goals: it never filled")


def test_a_full_log_answers_507_storage_full_and_readyz_is_not_ready(tmp_path: Path):
    with in_process(tmp_path, db_max_bytes=CAP, db_reference_max_bytes=REF_CAP) as app:
        app.wait_ready(200)  # positive control
        taken, refused = fill_one(app)
        assert len(taken) > 20  # the log took goals until it was full
        assert refused.status_code == 507, refused.text
        assert refused.json()["code"] == "STORAGE_FULL" and "full" in refused.json()["detail"]
        again = app.client.post("/v1/robots/r000/goals", headers=AUTH,
                                json={"pose": [0.0, 1.0, 0.0], "mode": "point"})
        assert again.status_code == 507 and again.json()["code"] == "STORAGE_FULL"
        # reads keep working, and nothing was half recorded: the newest goal is still the active one
        page = app.client.get("/v1/goals", headers=AUTH, params={"limit": 1}).json()
        assert page["total"] == len(taken) and page["items"][0]["id"] == taken[-1]
        assert page["items"][0]["state"] == "accepted"
        body = app.wait_ready(503)
        assert body["db"] is False and body["db_problem"], body
        assert body["zenoh"] is True and body["planner"] is True  # only the goal log is the matter


def test_a_cancel_on_a_full_log_still_stops_the_cart_and_says_so(tmp_path: Path):
    """Canceling a goal changes its row; on a full log that write fails: the cancel was sent first."""
    with in_process(tmp_path, db_max_bytes=CAP, db_reference_max_bytes=REF_CAP) as app:
        taken, _ = fill(app)
        answers = []
        for gid in taken:  # oldest first, until one cancel cannot be recorded
            r = app.client.delete(f"/v1/goals/{gid}", headers=AUTH)
            answers.append(r.status_code)
            assert app.cancels(gid) >= 1, "the cancel did not reach the tracker"  # (sent again: unconfirmed)
            if r.status_code not in (200, 202):  # 202: recorded, no tracker in process to confirm the stop
                break
        assert answers[-1] == 507, answers  # the log was too full to record a cancel
        body = r.json()
        assert body["code"] == "STORAGE_FULL"
        assert "was sent to its tracker" in body["detail"] and "recording it failed" in body["detail"]
        # the log still has the goal as it was: only the recording failed
        assert app.client.get(f"/v1/goals/{gid}", headers=AUTH).json()["state"] == "accepted"


def test_retention_makes_room_and_the_service_is_ready_again(tmp_path: Path):
    with in_process(tmp_path, db_max_bytes=CAP, db_reference_max_bytes=REF_CAP,
                    retention_period=0.05) as app:
        _, r = fill_one(app)
        assert r.status_code == 507, r.text
        app.wait_ready(503)
        app.runtime.retention.max_goals = 10  # the next round prunes all but the 10 newest ended goals
        body = app.wait_ready(200)
        assert body == {"ready": True, "zenoh": True, "planner": True, "db": True}
        r = app.client.post("/v1/robots/r000/goals", headers=AUTH,
                            json={"pose": [0.0, 1.0, 0.0], "mode": "point"})
        assert r.status_code == 202, r.text
        assert app.client.get("/v1/goals", headers=AUTH).json()["total"] <= 12


def test_retention_runs_periodically_in_the_service(tmp_path: Path):
    with in_process(tmp_path, retention_max_goals=2, retention_period=0.05) as app:
        ids = []
        for _ in range(6):
            r = app.client.post("/v1/robots/r001/goals", headers=AUTH,
                                json={"pose": [SPACING, 1.0, 0.0], "mode": "point"})
            assert r.status_code == 202, r.text
            ids.append(r.json()["id"])
        deadline = time.monotonic() + WAIT
        while app.client.get("/v1/goals", headers=AUTH).json()["total"] > 3 and time.monotonic() < deadline:
            time.sleep(0.05)
        page = app.client.get("/v1/goals", headers=AUTH).json()
        # the active goal and the 2 newest ended ones: their final state kept until they are pruned
        assert [(g["id"], g["state"]) for g in page["items"]] == [
            (ids[5], "accepted"), (ids[4], "preempted"), (ids[3], "preempted")]
        assert app.client.get(f"/v1/goals/{ids[0]}", headers=AUTH).status_code == 404
        metrics = app.client.get("/metrics").text
        assert "refcart_goals_pruned_total 3.0" in metrics


def test_readyz_writes_so_a_locked_log_is_not_ready(tmp_path: Path):
    """A plain read answered ``db: true`` while no goal could be written; the probe writes."""
    with in_process(tmp_path) as app:
        app.wait_ready(200)
        other = sqlite3.connect(tmp_path / "g.sqlite3", isolation_level=None)
        other.execute("BEGIN IMMEDIATE")  # another process holds the write lock
        try:
            body = app.wait_ready(503)
            assert body["db"] is False and "locked" in body["db_problem"]
        finally:
            other.execute("ROLLBACK")
            other.close()
        app.wait_ready(200)


def test_a_reference_over_the_cap_keeps_its_summary_only(tmp_path: Path):
    with in_process(tmp_path, db_reference_max_bytes=1024) as app:
        r = app.client.post("/v1/robots/r002/goals", headers=AUTH,
                            json={"pose": [2 * SPACING + 3.0, 2.0, 0.5], "mode": "path"})
        assert r.status_code == 202, r.text
        g = r.json()
        assert g["trajectory"]["kind"] and g["trajectory"]["duration"] > 0  # the summary is kept
        t = app.client.get(f"/v1/goals/{g['id']}/trajectory", headers=AUTH)
        assert t.status_code == 404 and t.json()["code"] == "NO_TRAJECTORY"
        assert "longer than the goal log keeps (1024 bytes)" in t.json()["detail"]
        sent = [m for _, m in app.transport.sent if getattr(m, "goal_id", None) == g["id"]]
        assert sent and len(sent[0].trajectory) > 0  # the tracker got the whole reference


def test_a_reference_under_the_cap_is_kept(tmp_path: Path):
    """The positive control of the test above: the same goal under the default cap."""
    with in_process(tmp_path) as app:
        r = app.client.post("/v1/robots/r002/goals", headers=AUTH,
                            json={"pose": [2 * SPACING + 3.0, 2.0, 0.5], "mode": "path"})
        assert r.status_code == 202, r.text
        t = app.client.get(f"/v1/goals/{r.json()['id']}/trajectory", headers=AUTH)
        assert t.status_code == 200 and len(t.json()["t"]) > 2


def test_the_service_starts_on_a_full_log_not_ready_and_still_cancels(tmp_path: Path):
    """Goals active at the last stop that no tracker knows are aborted at start: a write. On a full log
    the service still starts (not ready), and a DELETE still sends its cancel."""
    store = GoalStore(tmp_path / "g.sqlite3", max_bytes=CAP)
    now = time.time()
    ids = []
    while True:  # goals of the last run, all active, until the log is full
        k = len(ids)
        row = {"id": f"{k:032x}", "robot": f"r{k:03d}", "mode": "point", "state": "accepted",
               "pose": [k * SPACING, 1.0, 0.0], "tolerance": [0.01, 0.02], "created_at": now + k * 1e-3,
               "updated_at": now + k * 1e-3, "started_at": now}
        try:
            store.insert(row, None)
        except StorageFull:
            break
        ids.append(row["id"])
    store.close()
    assert len(ids) > 20
    with in_process(tmp_path, db_max_bytes=CAP, db_reference_max_bytes=REF_CAP) as app:
        body = app.wait_ready(503)
        assert body["db"] is False
        r = app.client.delete(f"/v1/goals/{ids[0]}", headers=AUTH)
        assert app.cancels(ids[0]) >= 1, "the cancel did not reach the tracker"
        assert r.status_code in (200, 202, 507), r.text
        if r.status_code == 507:
            assert "was sent to its tracker" in r.json()["detail"]
