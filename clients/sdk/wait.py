"""The bookkeeping of a client's ``wait()`` on a goal, shared by the sync and the async client."""

from __future__ import annotations

from collections.abc import Callable

from clients.sdk.errors import GoalTimeout
from clients.sdk.models import Goal


class WaitClock:
    """The bookkeeping of ``wait()``: report each state, stop at a terminal one, time out."""

    def __init__(self, goal_id: str, timeout: float | None, poll: float,
                 on_update: Callable[[Goal], None] | None, now: Callable[[], float]) -> None:
        self.goal_id = goal_id
        self.timeout = timeout
        self.poll = poll
        self.on_update = on_update
        self.now = now
        self.deadline = None if timeout is None else now() + timeout

    def pause_after(self, goal: Goal) -> float | None:
        """Seconds to sleep before the next poll, or None when ``goal`` is terminal."""
        if self.on_update is not None:
            self.on_update(goal)
        if goal.terminal:
            return None
        if self.deadline is None:
            return self.poll
        left = self.deadline - self.now()
        if left <= 0:
            raise GoalTimeout(f"goal {self.goal_id} still {goal.state} after {self.timeout:g} s", goal)
        return min(self.poll, left)
