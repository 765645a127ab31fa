"""Zenoh subscribers that keep every sample with its arrival time.

- :class:`Recorder`: one key expression (``Keys.all("pose")``...), samples JSON-decoded;
- :class:`Observer`: a client session of its own recording the cmd, status, pose and telemetry of a
  whole prefix, with per-robot queries, and a publisher of references (what the fleet tests use).
"""

from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import dataclass
from typing import Any

from .wait import wait_until

MATCH_TIMEOUT = 20.0  # [s] a new publisher until a subscriber (a tracker) matches it


@dataclass(frozen=True)
class Sample:
    """One received sample."""

    t_rx: float  # [s] UNIX time of arrival in the test process
    key: str  # key expression it was published on
    data: dict  # JSON-decoded payload; {"_raw": bytes} when it is not JSON


class Recorder:
    """Keep every sample on ``key_expr`` with its arrival time (thread-safe; a context manager).

    Parameters
    ----------
    session : zenoh.Session
        Session to subscribe on (e.g. ``ZenohHub.session``).
    key_expr : str
        Key expression, wildcards allowed.
    """

    def __init__(self, session: Any, key_expr: str) -> None:
        self.session = session
        self.key_expr = key_expr
        self._lock = threading.Lock()
        self._samples: list[Sample] = []
        self._sub = session.declare_subscriber(key_expr, self._on)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _on(self, sample: Any) -> None:
        t = time.time()
        raw = sample.payload.to_bytes()
        try:
            data = json.loads(raw)
        except ValueError:
            data = {"_raw": raw}
        if not isinstance(data, dict):
            data = {"_raw": raw}
        with self._lock:
            self._samples.append(Sample(t, str(sample.key_expr), data))

    @property
    def samples(self) -> list[Sample]:
        """A copy of every sample so far, in arrival order."""
        with self._lock:
            return list(self._samples)

    def snapshot(self, key: str | None = None, since: float = -math.inf) -> list[Sample]:
        """Samples on exactly ``key`` (all if None) that arrived at or after ``since`` [s, UNIX time]."""
        return [s for s in self.samples if (key is None or s.key == key) and s.t_rx >= since]

    def where(self, **match: Any) -> list[Sample]:
        """Samples whose payload has all the given field values, e.g. ``where(goal_id=g, state="failed")``."""
        return [s for s in self.samples if all(s.data.get(k) == v for k, v in match.items())]

    def latest(self, key: str | None = None) -> Sample | None:
        """The last sample on ``key`` (any key if None), or None."""
        found = self.snapshot(key)
        return found[-1] if found else None

    def clear(self) -> None:
        with self._lock:
            self._samples.clear()

    def close(self) -> None:
        self._sub.undeclare()


LEAVES = ("cmd", "status", "pose", "telemetry")


class Observer:
    """A client session recording ``<prefix>/*/{cmd,status,pose,telemetry}``, and sending references.

    Parameters
    ----------
    endpoint : str
        Zenoh endpoint to connect to (a router process or a hub).
    prefix : str
        Key prefix of the fleet (``Keys(prefix)``).
    """

    def __init__(self, endpoint: str, prefix: str) -> None:
        import zenoh

        from session.zconf import build_config
        from wire.keys import Keys

        self.keys = Keys(prefix)
        self.session = zenoh.open(build_config(connect=[endpoint], env={}))
        self.recorders = {leaf: Recorder(self.session, self.keys.all(leaf)) for leaf in LEAVES}
        self._pubs: dict[str, Any] = {}

    def __enter__(self) -> Observer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _key(self, robot: str, leaf: str) -> str:
        return f"{self.keys.prefix}/{robot}/{leaf}"

    def get(self, leaf: str, robot: str | None = None, since: float = -math.inf) -> list[Sample]:
        """Samples of ``leaf`` (cmd, status, pose or telemetry) of ``robot`` (all if None) since ``since``."""
        return self.recorders[leaf].snapshot(None if robot is None else self._key(robot, leaf), since)

    def last_pose(self, robot: str) -> dict:
        """The latest pose payload of ``robot`` (AssertionError if none arrived)."""
        poses = self.get("pose", robot)
        assert poses, f"no pose of {robot}"
        return poses[-1].data

    def states(self, robot: str, goal_id: str) -> list[str]:
        """The goal states of ``goal_id`` in the order its status messages arrived."""
        return [s.data["state"] for s in self.get("status", robot) if s.data.get("goal_id") == goal_id]

    def send(self, robot: str, msg: dict) -> None:
        """Publish a reference to ``robot``; the first one waits until a tracker subscribes."""
        if robot not in self._pubs:
            from session.zconf import declare_publisher

            pub = declare_publisher(self.session, self.keys.reference(robot), "reference")
            wait_until(lambda: pub.matching_status.matching, MATCH_TIMEOUT,
                       message=f"a tracker subscribed to references of {robot}")
            self._pubs[robot] = pub
        self._pubs[robot].put(json.dumps(msg).encode())

    def close(self) -> None:
        for rec in self.recorders.values():
            rec.close()
        for pub in self._pubs.values():
            pub.undeclare()
        self.session.close()
