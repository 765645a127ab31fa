"""Worker jobs for pool tests: module-level functions a process pool can send to its workers by name."""

from __future__ import annotations

import time
from typing import Any

HANG = 600.0  # [s] far past every limit a test sets: the job never returns on its own
SPIN_CPU = 0.3  # [s] CPU time :func:`spinning_plan` spends before it plans


def hanging_map_build(map_ref: tuple[str, int], limits: Any) -> dict[str, Any]:
    """A map build that never finishes (a worker stuck in code that cannot be interrupted)."""
    time.sleep(HANG)
    raise AssertionError("a hanging build returned")


def hanging_plan(req: Any) -> dict[str, Any]:
    """A plan that never finishes (a search or a smoothing stuck past every budget)."""
    time.sleep(HANG)
    raise AssertionError("a hanging plan returned")


def spinning_plan(req: Any) -> dict[str, Any]:
    """The real plan after :data:`SPIN_CPU` s of CPU time spent spinning (a plan that needs that much CPU:
    starved of it, it takes as long as the machine makes it wait)."""
    from service.planning import plan_job

    t0 = time.process_time()
    while time.process_time() - t0 < SPIN_CPU:
        pass
    return plan_job(req)
