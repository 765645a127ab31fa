"""The service's Zenoh side: robots seen through liveliness and poses, tracker status/telemetry/stats in,
references and cancels out.

Zenoh callbacks run on Zenoh's threads: they decode with :mod:`wire.protocol` (a bad payload is
counted and dropped), update the thread-safe robot table, and hand events to the asyncio loop with
``call_soon_threadsafe``.  Everything published goes through :func:`wire.zconf.declare_publisher`
so the QoS per key is the protocol's (references and cancels: RELIABLE, BLOCK).
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from service.transport import RobotInfo
from wire import protocol, zconf

log = logging.getLogger("refcart.service.bridge")


class ZenohBridge:
    """One Zenoh session for the service (the :class:`service.transport.Transport` it runs).

    Parameters
    ----------
    setup : wire.zconf.ZenohSetup
        Endpoints, config file, mode and prefix.
    loop : asyncio.AbstractEventLoop
        Loop on which ``on_event(kind, robot, payload_dict)`` is called.
    on_event : callable
        Receives ``("status" | "telemetry" | "pose" | "stats", robot_or_tracker, dict)``.
    """

    def __init__(
        self,
        setup: zconf.ZenohSetup,
        loop: asyncio.AbstractEventLoop,
        on_event: Callable[[str, str, dict[str, Any]], None],
    ) -> None:
        self.setup = setup
        self.keys = protocol.Keys(setup.prefix)
        self._loop = loop
        self._on_event = on_event
        self._lock = threading.Lock()
        self._robots: dict[str, RobotInfo] = {}
        self._trackers: set[str] = set()
        self._publishers: dict[str, Any] = {}
        self._pub_lock = threading.Lock()
        self._subs: list[Any] = []
        self.session: Any = None
        self.decode_errors = 0
        self.messages: dict[str, int] = {"pose": 0, "telemetry": 0, "status": 0, "stats": 0}

    # ----------------------------------------------------------------------------------- life cycle

    def open(self) -> None:
        """Open the session and declare the subscribers (raises ``zconf.ZConfError``)."""
        self.session = zconf.open_session(self.setup)
        s, k = self.session, self.keys
        self._subs = [
            s.declare_subscriber(k.all("pose"), self._on_pose),
            s.declare_subscriber(k.all("telemetry"), self._on_telemetry),
            s.declare_subscriber(k.all("status"), self._on_status),
            s.declare_subscriber(k.all_stats(), self._on_stats),
            s.liveliness().declare_subscriber(k.all_alive_robots(), self._on_robot_alive, history=True),
            s.liveliness().declare_subscriber(k.all_alive_trackers(), self._on_tracker_alive, history=True),
        ]

    def close(self) -> None:
        if self.session is None:
            return
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        self._subs = []
        try:
            self.session.close()
        finally:
            self.session = None

    def connected(self) -> bool:
        """Session open and linked to a router or peer (or hosting the endpoint itself)."""
        s = self.session
        if s is None or s.is_closed():
            return False
        info = s.info
        return bool(list(info.routers_zid()) or list(info.peers_zid()) or self.setup.listen)

    # ------------------------------------------------------------------------------------- robots

    def robot(self, robot: str) -> RobotInfo | None:
        with self._lock:
            r = self._robots.get(robot)
            return None if r is None else RobotInfo(**vars(r))

    def robots(self) -> list[RobotInfo]:
        with self._lock:
            return [RobotInfo(**vars(r)) for r in self._robots.values()]

    def trackers(self) -> list[str]:
        with self._lock:
            return sorted(self._trackers)

    def _touch(self, robot: str) -> RobotInfo:
        r = self._robots.get(robot)
        if r is None:
            r = self._robots[robot] = RobotInfo(robot)
        r.last_seen = time.time()
        return r

    # ---------------------------------------------------------------------------------- publishing

    def _publisher(self, robot: str) -> Any:
        with self._pub_lock:
            pub = self._publishers.get(robot)
            if pub is None:
                pub = zconf.declare_publisher(self.session, self.keys.reference(robot), "reference")
                self._publishers[robot] = pub
            return pub

    def send_reference(self, robot: str, payload: bytes) -> None:
        """Publish an encoded reference message on the robot's reference key (RELIABLE, BLOCK)."""
        self._publisher(robot).put(payload)

    def send_cancel(self, robot: str, goal_id: str | None) -> None:
        """Publish a cancel for ``goal_id`` on the robot's reference key (RELIABLE, BLOCK)."""
        self._publisher(robot).put(protocol.Cancel(goal_id=goal_id, t=time.time()).encode())

    # ----------------------------------------------------------------------------------- callbacks

    def _emit(self, kind: str, who: str, data: dict[str, Any]) -> None:
        self.messages[kind] = self.messages.get(kind, 0) + 1
        try:
            self._loop.call_soon_threadsafe(self._on_event, kind, who, data)
        except RuntimeError:  # loop closed during shutdown
            pass

    def _decode(self, cls: Any, sample: Any) -> Any:
        try:
            return cls.decode(sample.payload.to_bytes())
        except protocol.ProtocolError as exc:
            self.decode_errors += 1
            log.debug("dropped bad %s on %s: %s", cls.__name__, sample.key_expr, exc)
            return None

    def _robot_from_key(self, sample: Any) -> str | None:
        try:
            return self.keys.robot_of(str(sample.key_expr))
        except protocol.ProtocolError:
            return None

    def _on_pose(self, sample: Any) -> None:
        robot = self._robot_from_key(sample)
        pose = self._decode(protocol.Pose, sample)
        if robot is None or pose is None:
            return
        with self._lock:
            r = self._touch(robot)
            r.pose, r.pose_rx = pose, time.time()
        self._emit("pose", robot, {"robot": robot, **pose.to_dict()})

    def _on_telemetry(self, sample: Any) -> None:
        tel = self._decode(protocol.Telemetry, sample)
        if tel is not None:
            self._emit("telemetry", tel.robot, tel.to_dict())

    def _on_status(self, sample: Any) -> None:
        st = self._decode(protocol.Status, sample)
        if st is not None:
            self._emit("status", st.robot, st.to_dict())

    def _on_stats(self, sample: Any) -> None:
        stats = self._decode(protocol.TrackerStats, sample)
        if stats is not None:
            self._emit("stats", stats.tracker, stats.to_dict())

    def _on_robot_alive(self, sample: Any) -> None:
        import zenoh

        robot = self.keys.last_segment(str(sample.key_expr))
        try:
            protocol.validate_robot_id(robot)
        except protocol.ProtocolError:
            return
        with self._lock:
            self._touch(robot).online = sample.kind == zenoh.SampleKind.PUT

    def _on_tracker_alive(self, sample: Any) -> None:
        import zenoh

        tid = self.keys.last_segment(str(sample.key_expr))
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._trackers.add(tid)
            else:
                self._trackers.discard(tid)
