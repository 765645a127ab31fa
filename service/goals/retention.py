"""Retention of the goal log: terminal goals are deleted by age and by count, periodically.

Without it the log grows by every goal for ever (a park goal is a few kB with the WAL, a long path
goal's reference far more) until the disk is full.  Every ``retention_period`` [s],
:meth:`GoalStore.prune <service.goals.store.GoalStore.prune>` deletes, on a worker thread (never on the
event loop), the terminal goals that finished more than ``retention_max_age`` [s] ago, then the oldest
terminal goals past the newest ``retention_max_goals``.  A goal keeps its final state until it is
pruned; an active goal is never deleted, nor a robot's newest goal.  A round that fails (the disk
full, the file locked) is logged, and the next round tries again.

SQLite reuses the pages of deleted goals: the file stops growing, it does not shrink.
"""

from __future__ import annotations

import asyncio
import logging

from process.ratelog import RateLimitedLog
from process.tasks import cancel_and_wait
from service.goals.store import GoalStore, Pruned

log = logging.getLogger("refcart.service")


class Retention:
    """Runs :meth:`prune_once` every ``period`` [s] once started.

    Parameters
    ----------
    store : GoalStore
        The goal log.
    max_age : float
        [s] a terminal goal is deleted this long after it finished.
    max_goals : int
        [-] terminal goals kept (the newest).
    period : float
        [s] between two rounds.
    """

    def __init__(self, store: GoalStore, max_age: float, max_goals: int, period: float) -> None:
        self._store = store
        self.max_age = max_age
        self.max_goals = max_goals
        self.period = period
        self.pruned = 0  # [-] goals deleted since start
        self.failed_rounds = 0  # [-] rounds that raised
        self._warn = RateLimitedLog(log)
        self._task: asyncio.Task | None = None

    async def prune_once(self) -> Pruned:
        """One round, on a worker thread; returns what it deleted."""
        done = await asyncio.to_thread(self._store.prune, self.max_age, self.max_goals)
        self.pruned += done.by_age + done.by_count
        if done.by_age or done.by_count:
            log.info("goal log retention: %d goals older than %.0f s and %d past the newest %d deleted",
                     done.by_age, self.max_age, done.by_count, self.max_goals)
        return done

    async def run(self) -> None:
        """A round at start, then every ``period`` s; a failed round is logged, the next one retries."""
        while True:
            try:
                await self.prune_once()
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # noqa: BLE001 - a full disk or a locked file: the next round retries
                self.failed_rounds += 1
                self._warn.warning("retention", "goal log retention round failed: %s", exc)
            await asyncio.sleep(self.period)

    def start(self) -> None:
        """Run :meth:`run` on the running loop."""
        self._task = asyncio.get_running_loop().create_task(self.run(), name="retention")

    async def stop(self) -> None:
        task, self._task = self._task, None
        await cancel_and_wait(task)
