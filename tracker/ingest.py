"""What the tracker takes in: which robots get a slot, pose batches into the slots, the counted drops.

:class:`PoseIntake` is the tracker node's receive path, apart from Zenoh itself:

- **Admission.**  A robot exists for the tracker only while its liveliness token
  ``P/alive/robot/<robot>`` is announced (:meth:`PoseIntake.on_alive`).  A pose for a robot that is
  not announced, that the tracker's patterns do not cover, or that would take the tracker past
  ``max_robots`` slots gets no slot: it is dropped and counted (:attr:`PoseIntake.dropped`).  A robot
  whose token went away gets no more poses, so its goal ends ``POSE_STALE``; the node then gives its
  slot back (:meth:`tracker.node.TrackerNode.depart`, :meth:`PoseIntake.release`), as it does for an
  idle robot silent for ``departure_time``; a robot that comes back gets a slot again.
- **Batches.**  A :class:`wire.batch.PoseBatch` (``P/batch/<sim>/pose``) is decoded with one
  ``np.frombuffer``; its id table is mapped to slot indices once per (sender, id table, liveliness
  generation) and cached, so a steady fleet costs one dictionary lookup per batch; the poses are
  handed to the core in one step (:func:`store_poses`).  Each slot remembers the sim whose batch
  carried it last (:meth:`PoseIntake.route`): its commands go back to that sim as one
  :class:`wire.batch.CmdBatch` while its poses keep coming in batches.
- **Isolation.**  :meth:`PoseIntake.bad` counts a message that could not be used, by key kind, and
  logs its key and reason at most once a second per kind.
- **Stamps.**  A pose stamped more than :data:`MAX_POSE_AHEAD` ahead of the tracker's clock is
  dropped: the newest stamp wins in the core, so one forged future stamp would freeze a cart's pose.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any

import numpy as np

from wire.batch import decode_pose_batch
from wire.errors import ProtocolError
from wire.keys import Keys, validate_robot_id

__all__ = ["BATCH_ROUTE_TIMEOUT", "MAX_POSE_AHEAD", "PoseIntake", "store_poses"]

log = logging.getLogger("refcart.tracker")

#: [s] a slot not seen in a pose batch for this long gets its commands on its own ``cmd`` key again
BATCH_ROUTE_TIMEOUT = 1.0
#: [-] id tables (sender, ids) kept mapped to slots
_MAP_CACHE = 64
#: [-] distinct keys remembered by the per-key robot cache before it is cleared (strangers' keys)
_KEY_CACHE = 16384
#: [s] a kind of dropped message is logged at most this often
LOG_PERIOD = 1.0
#: [s] a pose stamped further than this ahead of the tracker's clock is dropped (counted ``future``):
#: kept, it would outrank every real pose after it (the newest stamp wins) and freeze the cart's pose
MAX_POSE_AHEAD = 2.0


def store_poses(core: Any, idx: np.ndarray, vals: np.ndarray) -> None:
    """Hand poses to ``core`` as :meth:`tracker.core.TrackerCore.set_pose` does, for many slots at once.

    Parameters
    ----------
    core : tracker.core.TrackerCore
    idx : ndarray of int, shape (M,)
        Slots (distinct).
    vals : ndarray, shape (M, 6)
        ``t [s], x [m], y [m], theta [rad], v [m/s], omega [rad/s]`` per slot (finite).

    The arrays are queued as one block (no per-pose Python); the core merges them with the per-robot
    poses at its next tick, the newest stamp of each slot winning.
    """
    core.put_poses(np.asarray(idx, dtype=np.intp), np.asarray(vals, dtype=float))


class PoseIntake:
    """Admission of robots, pose batches into the core, command routing and drop counters.

    Parameters
    ----------
    core : tracker.core.TrackerCore
    keys : Keys
    max_robots : int
        [-] most slots this tracker gives (a pose past it is dropped, counted ``over_cap``).
    """

    def __init__(self, core: Any, keys: Keys, max_robots: int):
        self.core = core
        self.keys = keys
        self.max_robots = int(max_robots)
        self.alive: set[str] = set()
        self.generation = 0  # [-] +1 at every liveliness change (invalidates the batch maps)
        self.dropped: dict[str, int] = {"unannounced": 0, "over_cap": 0, "not_handled": 0, "pose": 0,
                                        "future": 0, "batch": 0, "reference": 0, "liveliness": 0}
        self.batches = 0  # [-] pose batches taken in
        self._last_log: dict[str, float] = {}
        self._maps: dict[tuple[str, tuple[str, ...]], tuple[int, np.ndarray]] = {}
        self._robot_of_key: dict[str, str | None] = {}
        self.sims: list[str] = []  # senders of pose batches, by index
        self._sim_index: dict[str, int] = {}
        self.sim_of = np.full(16, -1, dtype=np.int32)  # [-] per slot: index of its sim, -1 none
        self.batch_seen = np.full(16, -math.inf)  # [s] monotonic time a batch last carried the slot

    # ------------------------------------------------------------------------------ counting
    def bad(self, kind: str, key: str, exc: BaseException | str) -> None:
        """Count one unusable message of ``kind`` on ``key``; log it at most once per :data:`LOG_PERIOD`."""
        self.dropped[kind] = self.dropped.get(kind, 0) + 1
        now = time.monotonic()
        if now - self._last_log.get(kind, -math.inf) >= LOG_PERIOD:
            self._last_log[kind] = now
            log.warning("dropped %s on %s (%d so far): %s", kind, key, self.dropped[kind], str(exc)[:200])

    # ----------------------------------------------------------------------------- admission
    def on_alive(self, key: str, put: bool) -> None:
        """A liveliness token ``P/alive/robot/<robot>`` appeared (``put``) or went away."""
        robot = self.keys.last_segment(key)
        try:
            validate_robot_id(robot)
        except ProtocolError as exc:
            self.bad("liveliness", key, exc)
            return
        if put:
            self.alive.add(robot)
        else:
            self.alive.discard(robot)
        self.generation += 1

    def robot_of_key(self, key: str) -> str | None:
        """The valid robot id of a per-robot key (cached per key, the cache bounded), or None."""
        cache = self._robot_of_key
        robot = cache.get(key, "")
        if robot == "":
            if len(cache) >= _KEY_CACHE:
                cache.clear()
            try:
                robot = validate_robot_id(self.keys.robot_of(key))
            except ProtocolError:
                robot = None
            cache[key] = robot
        return robot

    def slot(self, robot: str, key: str = "") -> int:
        """Slot of ``robot`` if it may have one (created on first use), else -1 (the drop counted)."""
        core = self.core
        if robot not in self.alive:
            self.bad("unannounced", key or robot, "no liveliness token")
            return -1
        i = core.index.get(robot)
        if i is not None:
            return i
        if not core.handles(robot):
            self.dropped["not_handled"] += 1  # another tracker's robot: expected, not logged
            return -1
        if core.slots.live >= self.max_robots:
            self.bad("over_cap", key or robot, f"{core.slots.live} robots already (max_robots)")
            return -1
        i = core.slot(robot)
        self._grow(i + 1)
        return i

    def gone(self, robots: list[str]) -> np.ndarray:
        """Per robot of ``robots`` (the core's slots): its liveliness token is not announced."""
        alive = self.alive
        return np.fromiter((r not in alive for r in robots), dtype=bool, count=len(robots))

    def release(self, i: int) -> None:
        """Slot ``i`` was given back: it has no sim, and every id table is mapped to slots again."""
        if i < self.sim_of.size:
            self.sim_of[i] = -1
            self.batch_seen[i] = -math.inf
        self.generation += 1

    def _grow(self, n: int) -> None:
        if n > self.sim_of.size:
            size = max(n, 2 * self.sim_of.size)
            self.sim_of = np.concatenate([self.sim_of, np.full(size - self.sim_of.size, -1, np.int32)])
            self.batch_seen = np.concatenate([self.batch_seen,
                                              np.full(size - self.batch_seen.size, -math.inf)])

    # ------------------------------------------------------------------------------- batches
    def _slots_of(self, sender: str, robots: tuple[str, ...], key: str) -> np.ndarray:
        """Slot of each robot of an id table (-1: no slot), cached per liveliness generation."""
        hit = self._maps.get((sender, robots))
        if hit is not None and hit[0] == self.generation:
            return hit[1]
        slots = np.fromiter((self.slot(r, key) for r in robots), dtype=np.intp, count=len(robots))
        if len(self._maps) >= _MAP_CACHE:
            self._maps.clear()
        self._maps[(sender, robots)] = (self.generation, slots)
        return slots

    def ingest_batch(self, key: str, payload: bytes, now_mono: float) -> int:
        """Decode one pose batch and hand its poses to the core.  Returns the poses taken.

        Raises
        ------
        ProtocolError
            The batch does not decode (:func:`wire.batch.decode_pose_batch`), or its sender is not
            the key's.
        """
        b = decode_pose_batch(payload)
        if self.keys.batch(b.sender, "pose") != key:
            raise ProtocolError("sender", f"{b.sender!r} is not the sender of {key}")
        if b.dropped:
            self.bad("pose", key, f"{b.dropped} non-finite records in a batch")
        slots = self._slots_of(b.sender, b.robots, key)
        ok = slots >= 0
        ahead = b.records["t"] > time.time() + MAX_POSE_AHEAD
        if ahead.any():
            self.bad("future", key, f"{int(ahead.sum())} poses stamped more than {MAX_POSE_AHEAD:g} s ahead")
            ok &= ~ahead
        idx = slots[ok] if not ok.all() else slots
        if idx.size == 0:
            return 0
        rec = b.records if idx is slots else b.records[ok]
        vals = np.column_stack([rec["t"], rec["x"], rec["y"], rec["theta"], rec["v"], rec["omega"]])
        store_poses(self.core, idx, vals)
        j = self._sim_index.get(b.sender)
        if j is None:
            j = self._sim_index[b.sender] = len(self.sims)
            self.sims.append(b.sender)
        self._grow(len(self.core.robots))
        self.sim_of[idx] = j
        self.batch_seen[idx] = now_mono
        self.batches += 1
        return int(idx.size)

    def route(self, send: np.ndarray, now_mono: float) -> np.ndarray:
        """Per slot of ``send`` (shape (M,)): index in :attr:`sims` of the sim to batch its command
        to, or -1 for its own ``cmd`` key (never seen in a batch, or not for :data:`BATCH_ROUTE_TIMEOUT`)."""
        self._grow(len(self.core.robots))
        sim = self.sim_of[send]
        return np.where(now_mono - self.batch_seen[send] <= BATCH_ROUTE_TIMEOUT, sim, -1)
