"""Goal rows as the service records them (:class:`service.goals.store.GoalStore` ``insert``), for the
store's tests: row ``i`` of a robot, its id ``i`` in 32 hex digits, its times ``i`` ms apart."""

from __future__ import annotations

import time

#: the summary the service records for a goal of each mode
SUMMARY = {"path": {"kind": "trajectory", "duration": 3.0}, "park": {"kind": "parking", "duration": None}}


def goal_row(i: int, robot: str = "r1", state: str = "accepted", mode: str = "path") -> dict:
    """Goal ``i`` of ``robot`` in ``state``, a ``mode`` goal to (1, 2, 0.5) created now + i ms."""
    now = time.time() + i * 1e-3
    return {
        "id": f"{i:032x}",
        "robot": robot,
        "mode": mode,
        "state": state,
        "pose": [1.0, 2.0, 0.5],
        "tolerance": [0.01, 0.02],
        "limits": {"v_max": 0.3},
        "law": None,
        "created_at": now,
        "updated_at": now,
        "started_at": now,
        "summary": SUMMARY[mode],
    }
