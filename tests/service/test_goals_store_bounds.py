"""The goal log's bounds on its own (a real SQLite file): retention by age and count, the file's cap and
SQLite's "database or disk is full", the readiness probe that writes, the cap on stored references, and
the files' modes.

A full disk is made for real with the file's cap (``max_bytes``, SQLite's ``PRAGMA max_page_count``):
past it SQLite itself fails a write with ``SQLITE_FULL``, the error a full disk gives.
"""

from __future__ import annotations

import asyncio
import os
import sqlite3
import stat
import threading
import time
from pathlib import Path

import pytest
from goal_rows import goal_row

from service.errors import StorageFull
from service.goals.retention import Retention
from service.goals.store import GoalStore

pytestmark = pytest.mark.unit

CAP = 256 * 1024  # [bytes] a small file cap: filled by a few hundred goals
DAY = 86_400.0  # [s]


def goal(i: int, robot: str = "r1", state: str = "accepted") -> dict:
    return goal_row(i, robot, state, mode="park")


def gid(i: int) -> str:
    return f"{i:032x}"


REF = "x" * 200  # the reference text of every goal here


def ended(i: int, robot: str) -> dict:
    """Goal ``i`` of ``robot``, succeeded (the log's history)."""
    g = goal(i, robot=robot, state="succeeded")
    g["finished_at"] = g["created_at"]
    return g


def fill(db: GoalStore, start: int = 0, limit: int = 100_000) -> int:
    """Insert ended goals of one robot until the log is full; returns the first refused."""
    for i in range(start, start + limit):
        try:
            db.insert(ended(i, "hist"), REF)
        except StorageFull:
            return i
    raise AssertionError(f"the log took {limit} goals under a {CAP}-byte cap")


# --------------------------------------------------------------------------------------------- retention


def test_prune_by_age_deletes_only_old_terminal_goals(tmp_path: Path):
    db = GoalStore(tmp_path / "g.sqlite3")
    for i in range(6):
        db.insert(goal(i, robot="a"), None)
    db.insert(goal(9, robot="b"), None)
    for i in (0, 1, 2):
        db.transition(gid(i), "succeeded")
    db.transition(gid(3), "canceled", "CANCELED")
    # within the age limit: nothing goes, and the final states stay
    assert db.prune(max_age=DAY, max_goals=1000).by_age == 0
    assert db.get(gid(3))["state"] == "canceled" and db.get(gid(0))["state"] == "succeeded"
    # a day later the terminal goals go; the active ones (4, 5 and b's 9) stay, whatever their age
    done = db.prune(max_age=DAY, max_goals=1000, now=time.time() + DAY + 1.0)
    assert done.by_age == 4 and done.by_count == 0
    assert {r["id"] for r in db.list(limit=100)[0]} == {gid(4), gid(5), gid(9)}


def test_prune_by_count_keeps_the_newest_terminal_goals_and_every_active_one(tmp_path: Path):
    db = GoalStore(tmp_path / "g.sqlite3")
    for i in range(30):
        db.insert(goal(i, robot="a"), None)
        if i < 25:
            db.transition(gid(i), "succeeded")
    done = db.prune(max_age=DAY, max_goals=10, batch=4)  # several batches
    assert done == type(done)(by_age=0, by_count=15)
    left = {r["id"] for r in db.list(limit=100)[0]}
    assert left == {gid(i) for i in range(15, 30)}  # the 10 newest terminal, the 5 active
    assert db.prune(max_age=DAY, max_goals=10).by_count == 0  # idempotent


def test_prune_never_deletes_a_robots_newest_goal(tmp_path: Path):
    """Each robot's last word stays: a tracker still running it can still be told to stop."""
    db = GoalStore(tmp_path / "g.sqlite3")
    for i, robot in enumerate(["a", "b", "c", "a"]):
        db.insert(goal(i, robot=robot), None)
        db.transition(gid(i), "failed", "POSE_STALE")
    done = db.prune(max_age=1.0, max_goals=0, now=time.time() + DAY)
    assert done.by_age == 1  # a's older goal; b's, c's and a's newest stay
    assert {r["id"] for r in db.list()[0]} == {gid(1), gid(2), gid(3)}


def test_retention_rounds_run_periodically_on_a_worker_thread(tmp_path: Path):
    class Watched(GoalStore):
        """The real store, noting the thread each prune runs on."""

        threads: list[int] = []

        def prune(self, *args, **kwargs):
            self.threads.append(threading.get_ident())
            return super().prune(*args, **kwargs)

    db = Watched(tmp_path / "g.sqlite3")
    for i in range(8):
        db.insert(goal(i), None)
        db.transition(gid(i), "succeeded")
    retention = Retention(db, max_age=DAY, max_goals=3, period=0.05)

    async def main() -> int:
        loop_thread = threading.get_ident()
        retention.start()
        try:
            deadline = time.monotonic() + 30.0
            while len(db.threads) < 3 and time.monotonic() < deadline:
                await asyncio.sleep(0.02)
            # a goal that ends later is pruned by a later round
            db.insert(goal(20), None)
            db.transition(gid(20), "canceled", "CANCELED")
            rounds = len(db.threads)
            while (len(db.threads) < rounds + 2 or db.list()[1] > 3) and time.monotonic() < deadline:
                await asyncio.sleep(0.02)
        finally:
            await retention.stop()
        return loop_thread

    loop_thread = asyncio.run(main())
    assert len(db.threads) >= 3, "retention did not run periodically"
    assert loop_thread not in db.threads, "a prune ran on the event loop"
    assert {r["id"] for r in db.list()[0]} == {gid(6), gid(7), gid(20)}
    assert retention.pruned == 6 and retention.failed_rounds == 0


# ------------------------------------------------------------------------------------------ a full log


def test_a_full_log_raises_storage_full_and_records_nothing_half(tmp_path: Path):
    db = GoalStore(tmp_path / "g.sqlite3", max_bytes=CAP)
    db.insert(goal(0, robot="a"), None)
    first_refused = fill(db, start=1)
    assert first_refused > 10  # positive control: the log took goals until it was full
    # the error is SQLite's own, kept as the cause
    with pytest.raises(StorageFull) as err:
        db.insert(goal(first_refused, robot="late"), REF)
    assert isinstance(err.value.__cause__, sqlite3.OperationalError)
    assert err.value.__cause__.sqlite_errorcode == sqlite3.SQLITE_FULL
    # a goal that preempts a's is refused whole: a's goal is not preempted either
    with pytest.raises(StorageFull):
        db.insert(goal(first_refused + 1, robot="a"), REF, preempt=(gid(0), "preempted"))
    assert db.get(gid(0))["state"] == "accepted" and db.get(gid(first_refused + 1)) is None
    # reads still work
    assert db.list(limit=1)[1] == first_refused
    # retention makes room: the oldest terminal goals go, then a goal is taken again
    assert db.prune(max_age=DAY, max_goals=first_refused - 100).by_count == 99  # hist's newest stays
    db.insert(goal(first_refused + 2, robot="a"), REF, preempt=(gid(0), "preempted"))
    assert db.get(gid(0))["state"] == "preempted"


def test_the_probe_fails_at_the_cap_and_passes_once_retention_made_room(tmp_path: Path):
    db = GoalStore(tmp_path / "g.sqlite3", max_bytes=CAP, reference_max_bytes=1024)
    assert db.probe().ok  # positive control
    n = fill(db)
    probe = db.probe()
    assert not probe.ok and ("cap" in probe.problem or "full" in probe.problem)
    db.prune(max_age=DAY, max_goals=n // 2)
    assert db.probe().ok


def test_the_probe_writes_so_a_log_another_process_locks_is_not_ready(tmp_path: Path):
    """A plain read (what /readyz did) passes while the log cannot take a write; the probe does not."""
    path = tmp_path / "g.sqlite3"
    db = GoalStore(path)
    assert db.probe().ok
    other = sqlite3.connect(path, isolation_level=None)
    other.execute("BEGIN IMMEDIATE")  # another process holds the write lock
    try:
        assert db.get("0" * 32) is None  # reads still work
        probe = db.probe()
        assert not probe.ok and "locked" in probe.problem
    finally:
        other.execute("ROLLBACK")
        other.close()
    assert db.probe().ok


def test_the_probe_needs_free_space_on_the_disk(tmp_path: Path):
    db = GoalStore(tmp_path / "g.sqlite3")
    probe = db.probe(min_free_bytes=1)
    assert probe.ok and probe.disk_free > 1
    probe = db.probe(min_free_bytes=int(probe.disk_free) * 1000)  # more than this disk has
    assert not probe.ok and "free" in probe.problem


def test_a_reference_over_the_cap_is_not_kept_but_its_length_is(tmp_path: Path):
    db = GoalStore(tmp_path / "g.sqlite3", reference_max_bytes=1000)
    db.insert(goal(1), "a" * 1000)
    db.insert(goal(2), "b" * 1001)
    db.insert(goal(3, state="waiting"), None)
    assert db.reference(gid(1)) == "a" * 1000 and db.reference_bytes(gid(1)) == 1000
    assert db.reference(gid(2)) is None and db.reference_bytes(gid(2)) == 1001
    assert db.get(gid(2))["summary"] == {"kind": "parking", "duration": None}  # the summary stays
    assert db.start_waiting(gid(3), "c" * 5000, {"kind": "trajectory"}, time.time())
    assert db.reference(gid(3)) is None and db.reference_bytes(gid(3)) == 5000


def test_an_older_file_gains_the_new_column(tmp_path: Path):
    path = tmp_path / "g.sqlite3"
    old = sqlite3.connect(path)
    old.execute("CREATE TABLE goals (id TEXT PRIMARY KEY, robot TEXT NOT NULL, mode TEXT NOT NULL, "
                "state TEXT NOT NULL, reason TEXT, detail TEXT, pose TEXT NOT NULL, tolerance TEXT NOT NULL, "
                "limits TEXT, law TEXT, created_at REAL NOT NULL, updated_at REAL NOT NULL, started_at REAL, "
                "finished_at REAL, progress TEXT, summary TEXT, reference TEXT)")
    old.commit()
    old.close()
    db = GoalStore(path, reference_max_bytes=1024)
    db.insert(goal(1), "x" * 2000)
    assert db.reference_bytes(gid(1)) == 2000


# ----------------------------------------------------------------------------------------------- modes


def _mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


def test_the_files_are_0600_in_a_0700_directory(tmp_path: Path):
    old = os.umask(0o022)  # the usual umask, which made them 0644 in 0755
    try:
        path = tmp_path / "var" / "g.sqlite3"
        db = GoalStore(path)
        db.insert(goal(1), None)  # the -wal and -shm exist once written
        files = [path, path.with_name("g.sqlite3-wal"), path.with_name("g.sqlite3-shm")]
        assert all(f.exists() for f in files)
        assert {f.name: _mode(f) for f in files} == {f.name: 0o600 for f in files}
        assert _mode(path.parent) == 0o700
        db.close()
    finally:
        os.umask(old)


def test_existing_files_and_directory_are_tightened(tmp_path: Path):
    d = tmp_path / "old"
    d.mkdir(mode=0o755)
    os.chmod(d, 0o755)
    path = d / "g.sqlite3"
    db = GoalStore(path)
    db.insert(goal(1), None)
    db.close()
    os.chmod(d, 0o755)
    for f in (path, path.with_name("g.sqlite3-wal"), path.with_name("g.sqlite3-shm")):
        if f.exists():
            os.chmod(f, 0o644)
    assert _mode(path) == 0o644 and _mode(d) == 0o755  # positive control: as an older service left them
    db = GoalStore(path)
    assert _mode(path) == 0o600 and _mode(d) == 0o700
    assert db.get(gid(1))["state"] == "accepted"
    db.insert(goal(2), None)
    assert _mode(path.with_name("g.sqlite3-wal")) == 0o600
    db.close()


def test_a_shared_directory_is_left_as_it_is(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """The working directory (a log at a bare file name) keeps its mode, only the files are 0600."""
    os.chmod(tmp_path, 0o755)
    monkeypatch.chdir(tmp_path)
    db = GoalStore(Path("g.sqlite3"))
    db.insert(goal(1), None)
    assert _mode(tmp_path) == 0o755
    assert _mode(tmp_path / "g.sqlite3") == 0o600 and _mode(tmp_path / "g.sqlite3-wal") == 0o600
    db.close()
