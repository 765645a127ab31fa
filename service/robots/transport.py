"""What the service needs of the robots' side: the :class:`Transport` protocol, an in-process
implementation of it, and the :class:`Link` through which the service's collaborators reach it.

:class:`Transport` is the runtime's view of Zenoh: the robots seen (liveliness, latest pose), the
trackers alive, and the two messages the service sends (a goal's reference, a cancel).  The service
runs :class:`service.robots.bridge.ZenohBridge`; :class:`LocalTransport` keeps everything in this process
(robots are announced by the caller, sent messages are kept), for a service embedded without Zenoh
and for in-process tests of the HTTP layer.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Protocol

from service.errors import TransportUnavailable
from wire.keys import validate_robot_id
from wire.payloads import Cancel, Pose, Reference


@dataclass
class RobotInfo:
    id: str
    online: bool = False
    pose: Pose | None = None
    pose_rx: float | None = None  # [s] local UNIX time the newest pose arrived
    last_seen: float | None = None  # [s] UNIX time of the last pose or liveliness change


class Transport(Protocol):
    """The robots' side of the service (see the module docstring)."""

    messages: dict[str, int]  # [-] messages received, by kind
    decode_errors: int  # [-] payloads dropped as undecodable
    dropped: dict[str, int]  # [-] messages or entries dropped by a bound, by reason

    def open(self) -> None:
        """Connect (blocking); raises on failure."""

    def close(self) -> None: ...

    def connected(self) -> bool: ...

    def robot(self, robot: str) -> RobotInfo | None:
        """A copy of what is known of ``robot``, None if it was never seen."""

    def robots(self) -> list[RobotInfo]: ...

    def trackers(self) -> list[str]: ...

    def tracker_alive(self, tracker: str) -> bool:
        """Whether ``tracker`` announces itself (liveliness), or did a moment ago."""

    def holds_claim(self, robot: str, tracker: str) -> bool:
        """Whether ``tracker`` holds ``robot``'s fleet claim (or did a moment ago)."""

    def may_report(self, robot: str, tracker: str) -> bool:
        """Whether ``tracker`` may speak for ``robot``: it is alive and claims it, or no live tracker does."""

    def send_reference(self, robot: str, payload: bytes) -> None:
        """Send an encoded :class:`wire.payloads.Reference` to the robot's tracker (blocking)."""

    def send_cancel(self, robot: str, goal_id: str | None, preempted_by: str | None = None,
                    failed: str | None = None) -> None:
        """Send a :class:`wire.payloads.Cancel` of ``goal_id`` (``preempted_by``: the goal replacing it;
        ``failed``: the reason the service failed it with, ``wire.payloads.SERVICE_FAILURES``)."""


class LocalTransport:
    """A :class:`Transport` in this process: robots come from :meth:`announce`, trackers and their claims
    from :meth:`announce_tracker` and :meth:`claim`, messages go to :attr:`sent`.

    ``sent`` holds ``(robot, message)`` pairs, the message decoded (:class:`wire.payloads.Reference`
    or :class:`wire.payloads.Cancel`).  Sending before :meth:`open` or after :meth:`close` raises
    ``ConnectionError``, as a closed Zenoh session does.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._robots: dict[str, RobotInfo] = {}
        self._open = False
        self.sent: list[tuple[str, Reference | Cancel]] = []
        self.messages: dict[str, int] = {}
        self.decode_errors = 0
        self.dropped: dict[str, int] = {}
        self._trackers: set[str] = set()
        self._claims: dict[str, set[str]] = {}

    def open(self) -> None:
        self._open = True

    def close(self) -> None:
        self._open = False

    def connected(self) -> bool:
        return self._open

    def announce(self, robot: str, pose: Pose | None, *, online: bool = True) -> None:
        """Make ``robot`` seen: its liveliness (``online``) and, unless None, a pose received now."""
        validate_robot_id(robot)
        now = time.time()
        with self._lock:
            info = self._robots.setdefault(robot, RobotInfo(robot))
            info.online, info.last_seen = online, now
            if pose is not None:
                info.pose, info.pose_rx = pose, now

    def robot(self, robot: str) -> RobotInfo | None:
        with self._lock:
            r = self._robots.get(robot)
            return None if r is None else RobotInfo(**vars(r))

    def robots(self) -> list[RobotInfo]:
        with self._lock:
            return [RobotInfo(**vars(r)) for r in self._robots.values()]

    def announce_tracker(self, tracker: str, alive: bool = True) -> None:
        """Declare (or, ``alive=False``, undeclare) ``tracker``'s liveliness."""
        with self._lock:
            (self._trackers.add if alive else self._trackers.discard)(tracker)

    def claim(self, robot: str, tracker: str, held: bool = True) -> None:
        """Declare (or, ``held=False``, release) ``tracker``'s fleet claim on ``robot``."""
        with self._lock:
            claims = self._claims.setdefault(robot, set())
            (claims.add if held else claims.discard)(tracker)

    def trackers(self) -> list[str]:
        with self._lock:
            return sorted(self._trackers)

    def tracker_alive(self, tracker: str) -> bool:
        with self._lock:
            return tracker in self._trackers

    def holds_claim(self, robot: str, tracker: str) -> bool:
        with self._lock:
            return tracker in self._claims.get(robot, set())

    def may_report(self, robot: str, tracker: str) -> bool:
        with self._lock:
            claims = self._claims.get(robot, set()) & self._trackers
            return tracker in self._trackers and (tracker in claims or not claims)

    def _send(self, robot: str, message: Reference | Cancel) -> None:
        if not self._open:
            raise ConnectionError("the transport is closed")
        with self._lock:
            self.sent.append((robot, message))

    def send_reference(self, robot: str, payload: bytes) -> None:
        self._send(robot, Reference.decode(payload))

    def send_cancel(self, robot: str, goal_id: str | None, preempted_by: str | None = None,
                    failed: str | None = None) -> None:
        self._send(robot, Cancel(goal_id=goal_id, t=time.time(), preempted_by=preempted_by, failed=failed))


class Link:
    """The runtime's handle on its transport: None until the runtime opens one at start.

    Its collaborators (the goal pipeline, the traffic admission, the ownership rules, reconciliation)
    get the link, not the runtime: calling it gives the transport or None, :meth:`require` the
    transport or :class:`~service.errors.TransportUnavailable`.
    """

    def __init__(self, transport: Transport | None = None) -> None:
        self.transport = transport

    def __call__(self) -> Transport | None:
        return self.transport

    def require(self) -> Transport:
        """The open transport; raises TransportUnavailable before the runtime started."""
        if self.transport is None:
            raise TransportUnavailable("the service is not connected (not started)")
        return self.transport
