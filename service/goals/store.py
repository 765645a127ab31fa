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

Goals active when the service stopped are reconciled at start with what the trackers report
(:mod:`service.goals.reconcile`); :meth:`GoalStore.abort_ids` marks ``aborted`` / ``SERVICE_RESTART`` only
those no tracker knows.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any

from service.goals.states import ACTIVE_STATES, GoalState

_ACTIVE = tuple(s.value for s in ACTIVE_STATES)
_TERMINAL = tuple(s.value for s in GoalState if s not in ACTIVE_STATES)
JOURNAL_MODE = "wal"
SYNCHRONOUS = "FULL"  # every commit fsynced: see the module docstring
BUSY_TIMEOUT_MS = 5000  # [ms] a write waits this long for another process's lock
_JSON_COLS = ("pose", "tolerance", "limits", "law", "progress", "summary")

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
"""

_COLS = (
    "id, robot, mode, state, reason, detail, pose, tolerance, limits, law, created_at, updated_at, "
    "started_at, finished_at, progress, summary"
)


class GoalStore:
    """Goal records keyed by id; rows are returned as plain dicts (JSON columns decoded)."""

    def __init__(self, path: Path | str) -> None:
        path = Path(path)
        if str(path) != ":memory:":
            path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._conn = sqlite3.connect(str(path), check_same_thread=False, isolation_level=None)
        self._conn.execute(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")
        self.journal_mode = self._conn.execute(f"PRAGMA journal_mode={JOURNAL_MODE}").fetchone()[0]
        self._conn.execute(f"PRAGMA synchronous={SYNCHRONOUS}")
        self._conn.executescript(_SCHEMA)

    def pragma(self, name: str) -> Any:
        """The value of ``PRAGMA <name>`` on this connection (``journal_mode``, ``synchronous``...)."""
        if not name.isidentifier():
            raise ValueError(f"not a pragma name: {name!r}")
        with self._lock:
            return self._conn.execute(f"PRAGMA {name}").fetchone()[0]

    def close(self) -> None:
        with self._lock:
            self._conn.close()

    def ping(self) -> bool:
        try:
            with self._lock:
                self._conn.execute("SELECT 1").fetchone()
            return True
        except sqlite3.Error:
            return False

    @staticmethod
    def _row(cur: sqlite3.Cursor, row: tuple) -> dict[str, Any]:
        d = {c[0]: v for c, v in zip(cur.description, row, strict=True)}
        for k in _JSON_COLS:
            if k in d and d[k] is not None:
                d[k] = json.loads(d[k])
        return d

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
            cur = self._conn.execute(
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
            cur = self._conn.execute(
                f"UPDATE goals SET state='aborted', reason=?, detail=?, updated_at=?, finished_at=? "
                f"WHERE id IN ({','.join('?' * len(ids))}) AND state IN ({','.join('?' * len(_ACTIVE))})",
                (reason, detail, now, now, *ids, *_ACTIVE),
            )
            return cur.rowcount

    def insert(self, goal: dict[str, Any], reference: str | None) -> None:
        """Record a new goal (``goal`` has the GoalOut fields); ``reference`` is the reference JSON text."""
        with self._lock:
            self._conn.execute(
                f"INSERT INTO goals ({_COLS}, reference) VALUES ({','.join('?' * 17)})",
                (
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
                    reference,
                ),
            )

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

        ``at`` [s] UNIX time of the change (the tracker's status time), default now; it is clamped to
        [created_at, now] (a skewed or forged clock cannot end a goal before it began, nor in the future).
        """
        now = time.time() if at is None else min(float(at), time.time())
        finished = now if state in _TERMINAL else None
        with self._lock:
            cur = self._conn.execute(
                f"UPDATE goals SET state=?, reason=?, detail=?, updated_at=MAX(?, created_at), "
                f"finished_at=CASE WHEN ? IS NULL THEN NULL ELSE MAX(?, created_at) END, "
                f"progress=COALESCE(?, progress) WHERE id=? AND state IN ({','.join('?' * len(_ACTIVE))}) "
                "AND (state <> 'waiting' OR ? NOT IN ('accepted', 'executing', 'parking'))",
                (state, reason, detail, now, finished, finished, _dump(progress), goal_id, *_ACTIVE, state),
            )
            changed = cur.rowcount
        return self.get(goal_id) if changed else None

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
            cur = self._conn.execute(
                f"UPDATE goals SET state=?, reason=?, detail=?, updated_at=MAX(?, created_at), "
                f"finished_at=CASE WHEN ? IS NULL THEN NULL ELSE MAX(?, created_at) END "
                f"WHERE id=? AND state IN ({','.join('?' * len(_TERMINAL))})",
                (state, reason, detail, now, finished, finished, goal_id, *_TERMINAL),
            )
            changed = cur.rowcount
        return self.get(goal_id) if changed else None

    def start_waiting(self, goal_id: str, reference: str | None, summary: dict, started_at: float) -> bool:
        """A ``waiting`` goal was scheduled: state ``accepted``, its reference, summary and
        start time [s] recorded.  Returns False when the goal is no longer waiting (nothing changes)."""
        now = time.time()
        with self._lock:
            cur = self._conn.execute(
                "UPDATE goals SET state='accepted', reason=NULL, detail=NULL, updated_at=?, started_at=?, "
                "summary=?, reference=? WHERE id=? AND state='waiting'",
                (now, started_at, _dump(summary), reference, goal_id),
            )
            return cur.rowcount == 1

    def set_progress(self, goal_id: str, progress: dict) -> None:
        with self._lock:
            self._conn.execute(
                f"UPDATE goals SET progress=? WHERE id=? AND state IN ({','.join('?' * len(_ACTIVE))})",
                (json.dumps(progress), goal_id, *_ACTIVE),
            )

    # ---------------------------------------------------------------------------------------- reads

    def get(self, goal_id: str) -> dict[str, Any] | None:
        return self._one(f"SELECT {_COLS} FROM goals WHERE id=?", (goal_id,))

    def reference(self, goal_id: str) -> str | None:
        with self._lock:
            row = self._conn.execute("SELECT reference FROM goals WHERE id=?", (goal_id,)).fetchone()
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
