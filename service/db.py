"""The goal log in SQLite: what was accepted survives a restart.

One connection guarded by a lock (Zenoh callbacks and the event loop both write); WAL journal.
Goals active when the service stopped are marked ``aborted`` / ``SERVICE_RESTART`` by
:meth:`GoalStore.abort_active` at start, never resumed.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any

from service.schemas import ACTIVE_STATES, GoalState

_ACTIVE = tuple(s.value for s in ACTIVE_STATES)
_TERMINAL = tuple(s.value for s in GoalState if s not in ACTIVE_STATES)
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
        self._conn.execute("PRAGMA journal_mode=WAL")
        self._conn.execute("PRAGMA synchronous=NORMAL")
        self._conn.executescript(_SCHEMA)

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
    ) -> dict[str, Any] | None:
        """Move an *active* goal to ``state``; a terminal goal never changes.  Returns the new row or None."""
        now = time.time()
        finished = now if state in _TERMINAL else None
        with self._lock:
            cur = self._conn.execute(
                f"UPDATE goals SET state=?, reason=?, detail=?, updated_at=?, finished_at=?, "
                f"progress=COALESCE(?, progress) WHERE id=? AND state IN ({','.join('?' * len(_ACTIVE))})",
                (state, reason, detail, now, finished, _dump(progress), goal_id, *_ACTIVE),
            )
            changed = cur.rowcount
        return self.get(goal_id) if changed else None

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
