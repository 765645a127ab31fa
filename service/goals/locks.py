"""One lock per robot: what changes a robot's goals, and what goes out to its tracker, happens in order.

The goal pipeline holds a robot's lock from a goal's plan to its publication (a submission, a waiting
goal's retry), a cancel holds it while it sends the cancel (so the cancel always follows any reference of
the robot that was being published), and a re-published reference holds it (so it never overtakes a newer
goal of the robot).
"""

from __future__ import annotations

import asyncio


class RobotLocks:
    """An :class:`asyncio.Lock` per robot, made on first use (one per announced robot: bounded by the
    transport's robot cap)."""

    def __init__(self) -> None:
        self._locks: dict[str, asyncio.Lock] = {}

    def __call__(self, robot: str) -> asyncio.Lock:
        return self._locks.setdefault(robot, asyncio.Lock())
