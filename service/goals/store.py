"""The goal log in SQLite: what was accepted survives a restart, a SIGKILL and a power loss.

One connection guarded by a lock (Zenoh callbacks and the event loop both write), in autocommit mode:
every write below is one statement, hence one transaction, committed before the method returns.

Durability
----------
- ``journal_mode=WAL`` (:data:`JOURNAL_MODE`): readers never block the writer and a commit is one
  sequential append to the ``-wal`` file; the mode is persistent in the file.
- ``synchronous=FULL`` (:data:`SYNCHRONOUS`): every commit is fsynced to the WAL before it returns.
  The pipeline inserts a goal *before* the 202 is sent, so a goal whose 202 a client has seen is on
  disk, whatever happens next: a SIGKILL (which ``NORMAL`` would also survive, the WAL being in the OS
  page cache) and an OS crash or power loss (which ``NORMAL`` would not: it fsyncs only at
  checkpoints, so the last commits can roll back — a 202'd goal lost).  The cost is one fsync per goal
  write (0.1–2 ms on an SSD), negligible against a plan; the goal log's write rate is a few per second
  and goal, far below what a synchronous WAL sustains.
- ``busy_timeout`` (:data:`BUSY_TIMEOUT_MS`): a reader in another process (a backup, ``sqlite3`` on
  the file) makes a write wait instead of failing.

Bounds and permissions
----------------------
- The files (the database, ``-wal``, ``-shm``) are created ``0600`` and their directory ``0700``
  (:func:`secure_files`): the log holds every goal, for this user only.
- ``max_bytes`` caps the file (``PRAGMA max_page_count``); past it, and on a full disk, a write raises
  :class:`~service.errors.StorageFull` (SQLite's ``SQLITE_FULL``), never a bare ``sqlite3`` error.
- A reference text longer than ``reference_max_bytes`` is not kept: the goal keeps its summary, and
  ``reference_bytes`` says how long the reference was.
- :meth:`GoalStore.prune` deletes terminal goals by age and count (:mod:`service.goals.retention` runs
  it); an active goal, and each robot's newest goal, are never deleted.
- :meth:`GoalStore.probe` really writes (a heartbeat row, committed) and checks the room left: the
  readiness check.

Goals active when the service stopped are reconciled at start with what the trackers report
(:mod:`service.goals.reconcile`); :meth:`GoalStore.abort_ids` marks ``aborted`` / ``SERVICE_RESTART`` only
those no tracker knows.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import shutil
import sqlite3
import stat
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from service.errors import StorageFull
from service.goals.states import ACTIVE_STATES, YIELD, GoalState

_ACTIVE = tuple(s.value for s in ACTIVE_STATES)
_TERMINAL = tuple(s.value for s in GoalState if s not in ACTIVE_STATES)
JOURNAL_MODE = "wal"
SYNCHRONOUS = "FULL"  # every commit fsynced: see the module docstring
BUSY_TIMEOUT_MS = 5000  # [ms] a write waits this long for another process's lock
_JSON_COLS = ("pose", "tolerance", "limits", "law", "progress", "summary")
FILE_MODE = 0o600  # the database, -wal and -shm: read and written by this user only
DIR_MODE = 0o700  # the directory holding them
_SIDE_FILES = ("-wal", "-shm", "-journal")  # SQLite's files beside the database
PRUNE_BATCH = 100  # [-] goals deleted per statement: the lock is released between two batches
PROBE_BUSY_MS = 1000  # [ms] the readiness probe waits this long for another process's lock
GOAL_ROW_BYTES = 16 * 1024  # [bytes] room a goal's row takes besides its reference (generous)

log = logging.getLogger("refcart.service")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS goals (
    id TEXT PRIMARY KEY,
    robot TEXT NOT NULL,
    mode TEXT NOT NULL,
    state TEXT NOT NULL,
    reason TEXT,
    detail TEXT,
    pose TEXT NOT NULL,
    tolerance TEXT NOT NULL,
    limits TEXT,
    law TEXT,
    created_at REAL NOT NULL,
    updated_at REAL NOT NULL,
    started_at REAL,
    finished_at REAL,
    progress TEXT,
    summary TEXT,
    reference TEXT
);
CREATE INDEX IF NOT EXISTS goals_robot ON goals (robot, created_at);
CREATE INDEX IF NOT EXISTS goals_state ON goals (state);
CREATE INDEX IF NOT EXISTS goals_finished ON goals (finished_at);
CREATE TABLE IF NOT EXISTS heartbeat (id INTEGER PRIMARY KEY CHECK (id = 1), at REAL NOT NULL);
"""
#: columns added after the first release: (name, SQL type), added to an older file at open
_ADDED_COLUMNS = (
    ("reference_bytes", "INTEGER"),  # [bytes] the reference's length, kept or not
    ("yield_for", "TEXT"),  # a YIELD goal: the id of the goal it makes way for
)

_COLS = (
    "id, robot, mode, state, reason, detail, pose, tolerance, limits, law, created_at, updated_at, "
    "started_at, finished_at, progress, summary, yield_for"
)


@dataclass(frozen=True)
class Pruned:
    """What one :meth:`GoalStore.prune` deleted."""

    by_age: int  # [-] terminal goals older than the age limit
    by_count: int  # [-] terminal goals past the count limit (the oldest first)


@dataclass(frozen=True)
class Probe:
    """The goal log's readiness (:meth:`GoalStore.probe`): ``ok``, else ``problem`` says why not."""

    ok: bool
    problem: str | None = None
    room: float = math.inf  # [bytes] left under the file's cap (inf: no cap)
    disk_free: float = math.inf  # [bytes] free on the file's disk (inf: in memory)


def secure_files(path: Path) -> None:
    """Make ``path``'s directory ``0700`` and the database with its side files ``0600``.

    A missing directory is created ``0700``; an existing one this user owns is tightened to ``0700``,
    except a shared one (the sticky bit, as ``/tmp``), the home directory or the working directory, which
    only get a warning: keep the goal log in a directory of its own.  The database is created ``0600``
    before SQLite opens it; SQLite gives its ``-wal`` and ``-shm`` files the database's mode.  Existing
    files this user owns are tightened to ``0600`` (a link is resolved first, as SQLite does).
    """
    path = path.resolve()  # SQLite names its side files after the link's target
    parent = path.parent
    if not parent.exists():
        parent.mkdir(parents=True, mode=DIR_MODE, exist_ok=True)
    st = parent.stat()
    if st.st_mode & 0o077 and st.st_uid == os.geteuid():
        shared = bool(st.st_mode & stat.S_ISVTX) or parent in (Path.home().resolve(), Path.cwd().resolve())
        if shared:
            log.warning("the goal log's directory %s is shared (mode %o): keep it in a directory of its own",
                        parent, stat.S_IMODE(st.st_mode))
        else:
            os.chmod(parent, DIR_MODE)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, FILE_MODE)  # no-op on an existing file
    os.close(fd)
    for f in (path, *(path.with_name(path.name + s) for s in _SIDE_FILES)):
        try:
            st = f.lstat()
        except FileNotFoundError:
            continue
        if stat.S_ISREG(st.st_mode) and st.st_mode & 0o077 and st.st_uid == os.geteuid():
            os.chmod(f, FILE_MODE)


@contextlib.contextmanager
def _storage() -> Iterator[None]:
    """SQLite's "database or disk is full" as :class:`~service.errors.StorageFull`."""
    try:
        yield
    except sqlite3.OperationalError as exc:
        if getattr(exc, "sqlite_errorcode", None) == sqlite3.SQLITE_FULL:
            raise StorageFull(f"the goal log cannot grow: {exc}") from exc
        raise


class GoalStore:
    """Goal records keyed by id; rows are returned as plain dicts (JSON columns decoded).

    Parameters
    ----------
    path : Path or str
        The SQLite file (``":memory:"`` for a log in memory).
    max_bytes : int, optional
        [bytes] the file's cap (None: the disk is the cap); a write past it raises StorageFull.
    reference_max_bytes : int, optional
        [bytes] the longest reference text kept (None: any); a longer one is not kept.
    """

    def __init__(self, path: Path | str, *, max_bytes: int | None = None,
                 reference_max_bytes: int | None = None) -> None:
        path = Path(path)
        self._path = None if str(path) == ":memory:" else path
        if self._path is not None:
            secure_files(self._path)
        self.reference_max_bytes = reference_max_bytes
        self._lock = threading.Lock()
        self._conn = sqlite3.connect(str(path), check_same_thread=False, isolation_level=None)
        self._conn.execute(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")
        with _storage():
            self.journal_mode = self._conn.execute(f"PRAGMA journal_mode={JOURNAL_MODE}").fetchone()[0]
            self._conn.execute(f"PRAGMA synchronous={SYNCHRONOUS}")
            self._conn.executescript(_SCHEMA)
            have = {r[1] for r in self._conn.execute("PRAGMA table_info(goals)")}
            for name, kind in _ADDED_COLUMNS:
                if name not in have:
                    self._conn.execute(f"ALTER TABLE goals ADD COLUMN {name} {kind}")
        self.page_size = int(self._conn.execute("PRAGMA page_size").fetchone()[0])  # [bytes]
        if max_bytes is not None:  # never below the file's size: SQLite keeps the larger
            self._conn.execute(f"PRAGMA max_page_count={max(1, max_bytes // self.page_size)}")
        self.max_pages = int(self._conn.execute("PRAGMA max_page_count").fetchone()[0]) if max_bytes else None

    def pragma(self, name: str) -> Any:
        """The value of ``PRAGMA <name>`` on this connection (``journal_mode``, ``synchronous``...)."""
        if not name.isidentifier():
            raise ValueError(f"not a pragma name: {name!r}")
        with self._lock:
            return self._conn.execute(f"PRAGMA {name}").fetchone()[0]

    def close(self) -> None:
        with self._lock:
            self._conn.close()

    def probe(self, min_free_bytes: int = 0) -> Probe:
        """Whether the log can take a goal now: a real write, and room for one more goal.

        The write is a heartbeat row, committed (hence fsynced: a read-only file, a lock another process
        holds for more than :data:`PROBE_BUSY_MS`, an I/O error or a WAL that cannot grow all fail it).
        The room: under ``max_bytes`` (free pages and pages left), at least one goal's row and its
        largest kept reference; on the file's disk, at least ``min_free_bytes`` [bytes].
        """
        need = GOAL_ROW_BYTES + (self.reference_max_bytes or 0)  # [bytes]
        try:
            with self._lock, _storage():
                self._conn.execute(f"PRAGMA busy_timeout={PROBE_BUSY_MS}")
                try:
                    self._conn.execute("INSERT OR REPLACE INTO heartbeat (id, at) VALUES (1, ?)",
                                       (time.time(),))
                finally:
                    self._conn.execute(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")
                pages = self._conn.execute("PRAGMA page_count").fetchone()[0]
                free = self._conn.execute("PRAGMA freelist_count").fetchone()[0]
        except (sqlite3.Error, StorageFull) as exc:
            return Probe(False, f"cannot write the goal log: {exc}")
        room = math.inf if self.max_pages is None else float((self.max_pages - pages + free) * self.page_size)
        disk = math.inf if self._path is None else float(shutil.disk_usage(self._path.parent).free)
        if room < need:
            return Probe(False, f"the goal log is at its cap: {room:.0f} bytes left, a goal needs {need}",
                         room, disk)
        if disk < min_free_bytes:
            return Probe(False, f"the goal log's disk has {disk:.0f} bytes free (under {min_free_bytes})",
                         room, disk)
        return Probe(True, None, room, disk)

    @staticmethod
    def _row(cur: sqlite3.Cursor, row: tuple) -> dict[str, Any]:
        d = {c[0]: v for c, v in zip(cur.description, row, strict=True)}
        for k in _JSON_COLS:
            if k in d and d[k] is not None:
                d[k] = json.loads(d[k])
        return d

    def _write(self, sql: str, args: tuple | list = ()) -> sqlite3.Cursor:
        """Run one write statement (call under the lock); a full log raises StorageFull."""
        with _storage():
            return self._conn.execute(sql, args)

    @contextlib.contextmanager
    def _transaction(self) -> Iterator[None]:
        """Statements committed together, or none of them (call under the lock)."""
        with _storage():
            self._conn.execute("BEGIN IMMEDIATE")
            try:
                yield
                self._conn.execute("COMMIT")
            except BaseException:
                if self._conn.in_transaction:  # SQLite may have rolled back already (a full disk)
                    self._conn.execute("ROLLBACK")
                raise

    def _kept(self, reference: str | None) -> tuple[str | None, int | None]:
        """The reference text as kept (None past the cap) and its length [bytes]."""
        if reference is None:
            return None, None
        size = len(reference.encode())
        cap = self.reference_max_bytes
        return (reference if cap is None or size <= cap else None), size

    def _one(self, sql: str, args: tuple) -> dict[str, Any] | None:
        with self._lock:
            cur = self._conn.execute(sql, args)
            row = cur.fetchone()
            return None if row is None else self._row(cur, row)

    # --------------------------------------------------------------------------------------- writes

    def abort_active(self, reason: str = "SERVICE_RESTART", detail: str | None = None) -> int:
        """Mark every active goal aborted; returns how many."""
        now = time.time()
        with self._lock:
            cur = self._write(
                f"UPDATE goals SET state='aborted', reason=?, detail=?, updated_at=?, finished_at=? "
                f"WHERE state IN ({','.join('?' * len(_ACTIVE))})",
                (reason, detail, now, now, *_ACTIVE),
            )
            return cur.rowcount

    def abort_ids(self, ids: list[str], reason: str = "SERVICE_RESTART", detail: str | None = None) -> int:
        """Mark the goals of ``ids`` that are still active aborted; returns how many."""
        if not ids:
            return 0
        now = time.time()
        with self._lock:
            cur = self._write(
                f"UPDATE goals SET state='aborted', reason=?, detail=?, updated_at=?, finished_at=? "
                f"WHERE id IN ({','.join('?' * len(ids))}) AND state IN ({','.join('?' * len(_ACTIVE))})",
                (reason, detail, now, now, *ids, *_ACTIVE),
            )
            return cur.rowcount

    def insert(self, goal: dict[str, Any], reference: str | None,
               preempt: tuple[str, str] | None = None) -> None:
        """Record a new goal (``goal`` has the GoalOut fields); ``reference`` is the reference JSON text.

        ``preempt`` ``(goal_id, detail)``: that goal, if still active, is marked ``preempted`` (reason
        PREEMPTED) in the same transaction: a full log records neither the new goal nor the preemption.
        A reference longer than ``reference_max_bytes`` is not kept (its length is).
        """
        text, size = self._kept(reference)
        row = (
            goal["id"],
            goal["robot"],
            goal["mode"],
            goal["state"],
            goal.get("reason"),
            goal.get("detail"),
            json.dumps(goal["pose"]),
            json.dumps(goal["tolerance"]),
            _dump(goal.get("limits")),
            _dump(goal.get("law")),
            goal["created_at"],
            goal["updated_at"],
            goal.get("started_at"),
            goal.get("finished_at"),
            _dump(goal.get("progress")),
            _dump(goal.get("summary")),
            goal.get("yield_for"),
            text,
            size,
        )
        with self._lock, self._transaction():
            self._write(f"INSERT INTO goals ({_COLS}, reference, reference_bytes) "
                        f"VALUES ({','.join('?' * len(row))})", row)
            if preempt is not None:
                self._transition(preempt[0], GoalState.PREEMPTED.value, "PREEMPTED", preempt[1], None, None)

    def transition(
        self,
        goal_id: str,
        state: str,
        reason: str | None = None,
        detail: str | None = None,
        progress: dict | None = None,
        at: float | None = None,
    ) -> dict[str, Any] | None:
        """Move an *active* goal to ``state``; a terminal goal never changes.  Returns the new row or None.

        A ``waiting`` goal leaves for a tracker's active state (accepted, executing, parking) only by
        :meth:`start_waiting` (the pipeline published it): a goal re-timed in place keeps
        running on its tracker, whose statuses of the standing reference must not end the wait.
        A YIELD goal (``yield_for`` set) keeps its reason ``YIELD`` through a state that brings none.

        ``at`` [s] UNIX time of the change (the tracker's status time), default now; it is clamped to
        [created_at, now] (a skewed or forged clock cannot end a goal before it began, nor in the future).
        """
        with self._lock:
            changed = self._transition(goal_id, state, reason, detail, progress, at)
        return self.get(goal_id) if changed else None

    def _transition(self, goal_id: str, state: str, reason: str | None, detail: str | None,
                    progress: dict | None, at: float | None) -> int:
        """:meth:`transition`'s statement (call under the lock); returns the rows changed (0 or 1)."""
        now = time.time() if at is None else min(float(at), time.time())
        finished = now if state in _TERMINAL else None
        cur = self._write(
            "UPDATE goals SET state=?, "
            "reason=COALESCE(?, CASE WHEN yield_for IS NULL THEN NULL ELSE ? END), "
            f"detail=?, updated_at=MAX(?, created_at), "
            f"finished_at=CASE WHEN ? IS NULL THEN NULL ELSE MAX(?, created_at) END, "
            f"progress=COALESCE(?, progress) WHERE id=? AND state IN ({','.join('?' * len(_ACTIVE))}) "
            "AND (state <> 'waiting' OR ? NOT IN ('accepted', 'executing', 'parking'))",
            (state, reason, YIELD, detail, now, finished, finished, _dump(progress), goal_id, *_ACTIVE,
             state),
        )
        return cur.rowcount

    def override(
        self, goal_id: str, state: str, reason: str | None, detail: str | None, at: float | None = None
    ) -> dict[str, Any] | None:
        """Move a *terminal* goal to ``state`` (active or terminal); returns the new row or None.

        Only for the owner's word against a forged terminal status (:mod:`service.goals.owners`): a goal its
        owner still runs is reopened, or canceled by ``DELETE``; and for a tracker's word against a
        ``SERVICE_RESTART`` abort (:mod:`service.goals.reconcile`).  ``at`` [s] as in :meth:`transition`.
        """
        now = time.time() if at is None else min(float(at), time.time())
        finished = now if state in _TERMINAL else None
        with self._lock:
            cur = self._write(
                f"UPDATE goals SET state=?, reason=?, detail=?, updated_at=MAX(?, created_at), "
                f"finished_at=CASE WHEN ? IS NULL THEN NULL ELSE MAX(?, created_at) END "
                f"WHERE id=? AND state IN ({','.join('?' * len(_TERMINAL))})",
                (state, reason, detail, now, finished, finished, goal_id, *_TERMINAL),
            )
            changed = cur.rowcount
        return self.get(goal_id) if changed else None

    def start_waiting(self, goal_id: str, reference: str | None, summary: dict, started_at: float) -> bool:
        """A ``waiting`` goal was scheduled: state ``accepted``, its reference (kept as :meth:`insert`
        keeps it), summary and start time [s] recorded.  Returns False when the goal is no longer waiting
        (nothing changes)."""
        text, size = self._kept(reference)
        now = time.time()
        with self._lock:
            cur = self._write(
                "UPDATE goals SET state='accepted', reason=CASE WHEN yield_for IS NULL THEN NULL ELSE ? END, "
                "detail=NULL, updated_at=?, started_at=?, "
                "summary=?, reference=?, reference_bytes=? WHERE id=? AND state='waiting'",
                (YIELD, now, started_at, _dump(summary), text, size, goal_id),
            )
            return cur.rowcount == 1

    def set_progress(self, goal_id: str, progress: dict) -> None:
        with self._lock:
            self._write(
                f"UPDATE goals SET progress=? WHERE id=? AND state IN ({','.join('?' * len(_ACTIVE))})",
                (json.dumps(progress), goal_id, *_ACTIVE),
            )

    def prune(self, max_age: float, max_goals: int, now: float | None = None,
              batch: int = PRUNE_BATCH) -> Pruned:
        """Delete the terminal goals that finished more than ``max_age`` [s] before ``now`` [s UNIX], then
        the oldest terminal goals past the newest ``max_goals`` [-].

        An active goal is never deleted, nor a robot's newest goal whatever its state (its last word
        stays, and a tracker still running it can still be told to stop).  ``batch`` goals go per
        statement, the lock released between two: the event loop waits for one batch at most.
        """
        now = time.time() if now is None else now
        terminal = f"state IN ({','.join('?' * len(_TERMINAL))})"
        older = ("EXISTS (SELECT 1 FROM goals n WHERE n.robot = goals.robot "
                 "AND n.created_at > goals.created_at)")  # not the robot's newest
        by_age = 0
        while True:
            with self._lock:
                n = self._write(
                    f"DELETE FROM goals WHERE id IN (SELECT id FROM goals WHERE {terminal} AND {older} "
                    "AND COALESCE(finished_at, updated_at) < ? LIMIT ?)", (*_TERMINAL, now - max_age, batch),
                ).rowcount
            by_age += n
            if n < batch:
                break
        by_count = 0
        while True:
            with self._lock:
                count = self._conn.execute(f"SELECT COUNT(*) FROM goals WHERE {terminal}",
                                           _TERMINAL).fetchone()[0]
                excess = min(count - max_goals, batch)
                n = 0 if excess <= 0 else self._write(
                    f"DELETE FROM goals WHERE id IN (SELECT id FROM goals WHERE {terminal} AND {older} "
                    "ORDER BY COALESCE(finished_at, updated_at), id LIMIT ?)", (*_TERMINAL, excess),
                ).rowcount
            by_count += n
            if n < batch:
                break
        return Pruned(by_age, by_count)

    # ---------------------------------------------------------------------------------------- reads

    def get(self, goal_id: str) -> dict[str, Any] | None:
        return self._one(f"SELECT {_COLS} FROM goals WHERE id=?", (goal_id,))

    def reference(self, goal_id: str) -> str | None:
        """The goal's reference JSON text; None when it has none or it was too long to keep."""
        with self._lock:
            row = self._conn.execute("SELECT reference FROM goals WHERE id=?", (goal_id,)).fetchone()
        return None if row is None else row[0]

    def reference_bytes(self, goal_id: str) -> int | None:
        """[bytes] the length of the goal's reference text, kept or not (None: it has none)."""
        with self._lock:
            row = self._conn.execute("SELECT reference_bytes FROM goals WHERE id=?", (goal_id,)).fetchone()
        return None if row is None else row[0]

    def newest_id(self, robot: str) -> str | None:
        """Id of ``robot``'s most recent goal, whatever its state."""
        with self._lock:
            row = self._conn.execute(
                "SELECT id FROM goals WHERE robot=? ORDER BY created_at DESC LIMIT 1", (robot,)
            ).fetchone()
        return None if row is None else row[0]

    def active(self) -> list[dict[str, Any]]:
        """Every active goal, oldest first."""
        with self._lock:
            cur = self._conn.execute(
                f"SELECT {_COLS} FROM goals WHERE state IN ({','.join('?' * len(_ACTIVE))}) "
                "ORDER BY created_at, id",
                _ACTIVE,
            )
            return [self._row(cur, r) for r in cur.fetchall()]

    def active_for(self, robot: str) -> dict[str, Any] | None:
        return self._one(
            f"SELECT {_COLS} FROM goals WHERE robot=? AND state IN ({','.join('?' * len(_ACTIVE))}) "
            "ORDER BY created_at DESC LIMIT 1",
            (robot, *_ACTIVE),
        )

    def list(
        self, robot: str | None = None, state: str | None = None, limit: int = 50, offset: int = 0
    ) -> tuple[list[dict[str, Any]], int]:
        """Goals newest first, filtered; returns (page, total matching)."""
        where, args = [], []
        if robot is not None:
            where.append("robot=?")
            args.append(robot)
        if state is not None:
            where.append("state=?")
            args.append(state)
        clause = f" WHERE {' AND '.join(where)}" if where else ""
        with self._lock:
            total = self._conn.execute(f"SELECT COUNT(*) FROM goals{clause}", args).fetchone()[0]
            cur = self._conn.execute(
                f"SELECT {_COLS} FROM goals{clause} ORDER BY created_at DESC, id LIMIT ? OFFSET ?",
                (*args, limit, offset),
            )
            rows = [self._row(cur, r) for r in cur.fetchall()]
        return rows, total

    def counts_by_state(self) -> dict[str, int]:
        with self._lock:
            rows = self._conn.execute("SELECT state, COUNT(*) FROM goals GROUP BY state").fetchall()
        return {s: n for s, n in rows}

    def robots(self) -> list[str]:
        with self._lock:
            return [r[0] for r in self._conn.execute("SELECT DISTINCT robot FROM goals").fetchall()]


def _dump(v: Any) -> str | None:
    return None if v is None else json.dumps(v)
