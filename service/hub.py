"""Fan-out of live events (telemetry, status, pose) to SSE and WebSocket subscribers.

Events are published from the event-loop thread; each subscriber owns a bounded queue and the oldest
event is dropped when a slow subscriber falls behind (the count is kept), so no subscriber can stall
the bridge or the others.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Event:
    kind: str  # "telemetry" | "status" | "pose"
    robot: str
    data: dict[str, Any]


@dataclass(eq=False)
class Subscription:
    robots: frozenset[str] | None  # None = every robot
    kinds: frozenset[str]
    queue: asyncio.Queue = field(repr=False)
    dropped: int = 0

    def wants(self, ev: Event) -> bool:
        return ev.kind in self.kinds and (self.robots is None or ev.robot in self.robots)


class Hub:
    """Subscribers register a filter and read :class:`Event` objects from their queue."""

    KINDS = frozenset({"telemetry", "status", "pose"})

    def __init__(self, maxsize: int = 256) -> None:
        self._subs: set[Subscription] = set()
        self._maxsize = maxsize

    def subscribe(
        self, robots: frozenset[str] | None = None, kinds: frozenset[str] | None = None
    ) -> Subscription:
        sub = Subscription(robots, kinds or self.KINDS, asyncio.Queue(self._maxsize))
        self._subs.add(sub)
        return sub

    def unsubscribe(self, sub: Subscription) -> None:
        self._subs.discard(sub)

    @property
    def subscribers(self) -> int:
        return len(self._subs)

    def publish(self, ev: Event) -> None:
        """Deliver ``ev`` to every interested subscriber (call from the loop thread)."""
        for sub in self._subs:
            if not sub.wants(ev):
                continue
            if sub.queue.full():
                try:
                    sub.queue.get_nowait()
                except asyncio.QueueEmpty:  # pragma: no cover - single consumer
                    pass
                sub.dropped += 1
            sub.queue.put_nowait(ev)
