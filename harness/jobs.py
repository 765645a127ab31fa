"""Worker jobs for pool tests: module-level functions a process pool can send to its workers by name."""

from __future__ import annotations

import time
from typing import Any

HANG = 600.0  # [s] far past every limit a test sets: the job never returns on its own


def hanging_map_build(map_ref: tuple[str, int], limits: Any) -> dict[str, Any]:
    """A map build that never finishes (a worker stuck in code that cannot be interrupted)."""
    time.sleep(HANG)
    raise AssertionError("a hanging build returned")


def hanging_plan(req: Any) -> dict[str, Any]:
    """A plan that never finishes (a search or a smoothing stuck past every budget)."""
    time.sleep(HANG)
    raise AssertionError("a hanging plan returned")
