"""The tracker's telemetry output: one batch per tick, and per-robot JSON on demand.

:class:`TelemetryOut` publishes, at each tick, from one :func:`tracker.payloads.telemetry_frame` of the
carts due (numpy over the slot arrays, no per-cart Python but the path goals' progress):

- **One** :class:`wire.batch.TelemetryBatch` on ``P/batch/<tracker>/telemetry``: every cart with a pose
  at ``telemetry_rate`` (10 Hz), spread over the ticks (slot i when (i + tick) % k == 0 with
  k = rate / telemetry_rate: a fifth of the fleet per tick at 50 Hz), published while the key has a
  subscriber (zenoh matching status).
- **Per-robot JSON** on ``P/<robot>/telemetry`` (the payload every existing consumer reads): carts with
  a goal, or stopping, at ``telemetry_rate``, idle carts at ``idle_telemetry_rate`` (1 Hz), the same
  spread, for each robot whose telemetry key has a subscriber (each publisher's matching listener; the
  publishers are declared by the node's worker as robots appear, a few milliseconds).  With nobody
  listening nothing is encoded: a fleet of 1000 carts
  seen by a batch consumer costs the tick one frame and one put, not 200 JSON encodes and puts.

A row with a non-finite number is never published (logged); a fleet tracker publishes only the
telemetry of the robots it owns (:meth:`tracker.ownership.Ownership.speaks`).
"""

from __future__ import annotations

import logging
import threading
from typing import Any

import numpy as np

from tracker.payloads import telemetry_frame, telemetry_rows
from tracker.slots import Phase
from wire.batch import MAX_GOAL_ID_BYTES, TelemetryBatchEncoder
from wire.errors import ProtocolError

__all__ = ["TelemetryOut"]

log = logging.getLogger("refcart.tracker")

_ENCODER_CACHE = 64  # [-] batch encoders kept (one per residue class and set of carts)


class TelemetryOut:
    """Telemetry publishing of a :class:`tracker.node.TrackerNode` (called from its loop thread).

    Parameters
    ----------
    node : tracker.node.TrackerNode
        Its session, keys, params, core, id, ``_declare`` and ``policy`` are used.
    """

    def __init__(self, node: Any):
        self.node = node
        self.pubs: dict[int, Any] = {}  # slot -> its per-robot telemetry publisher (worker thread)
        self._match: dict[int, bool] = {}  # slot -> its telemetry key has a subscriber
        self._version = 0  # [-] +1 at every matching change (the mask is rebuilt)
        self._mask = np.ones(0, dtype=bool)
        self._mask_version = -1
        self._listeners: dict[int, Any] = {}  # slot -> the matching listener of its publisher
        self._lock = threading.Lock()
        self._batch_pub: Any = None  # P/batch/<tracker>/telemetry, declared on first use
        self._encoders: dict[bytes, TelemetryBatchEncoder] = {}
        self._encoders_version = 0  # [-] the slot table's version the encoders' id tables are of
        self._put_opts: dict[str, Any] | None = None
        self.batches = 0  # [-] telemetry batches published
        self.messages = 0  # [-] per-robot telemetry messages published

    # ------------------------------------------------------------------------ subscribers seen
    def declared(self, i: int, pub: Any) -> None:
        """Slot ``i``'s telemetry publisher exists (worker thread): follow its matching status."""
        self.pubs[i] = pub
        listener = pub.declare_matching_listener(
            lambda st, i=i, pub=pub: self._on_matching(i, pub, st.matching))
        with self._lock:
            self._listeners[i] = listener
        self._on_matching(i, pub, pub.matching_status.matching)

    def _on_matching(self, i: int, pub: Any, matching: bool) -> None:
        """Matching listener of slot ``i``'s publisher ``pub`` (a zenoh thread; a freed slot's is ignored)."""
        if self.pubs.get(i) is not pub:
            return
        self._match[i] = bool(matching)
        self._version += 1

    def release(self, i: int) -> list[Any]:
        """Slot ``i`` was given back: forget its publisher; returns the entities to undeclare."""
        pub = self.pubs.pop(i, None)
        self._match.pop(i, None)
        self._version += 1
        with self._lock:
            listener = self._listeners.pop(i, None)
        return [x for x in (listener, pub) if x is not None]

    def wanted(self, n: int) -> np.ndarray:
        """Per slot (shape (n,)): its telemetry publisher is declared and its key has a subscriber.

        Not before the publisher exists: a put through the session for each of a thousand robots being
        declared costs the tick tens of milliseconds, and nobody may be listening."""
        if self._mask.size != n or self._mask_version != self._version:
            self._mask_version = self._version
            mask = np.zeros(n, dtype=bool)
            for i, matching in list(self._match.items()):
                if i < n:
                    mask[i] = matching
            self._mask = mask
        return self._mask

    def batch_wanted(self) -> bool:
        """Whether the telemetry batch key has a subscriber (its publisher declared on the first call)."""
        node = self.node
        try:
            if self._batch_pub is None:
                key = node.keys.batch(node.tid, "telemetry")
                self._batch_pub = node._declare(node.session, key, "telemetry")
            return bool(self._batch_pub.matching_status.matching)
        except Exception:  # noqa: BLE001 - a session closing on the way out
            return False

    # ----------------------------------------------------------------------------- publishing
    def publish(self, now: float, n: int) -> None:
        """The telemetry due at this tick (UNIX time ``now`` [s]) of the first ``n`` slots."""
        node = self.node
        core, p = node.core, node.p
        if n == 0:
            return
        k_busy = max(1, round(p.rate / p.telemetry_rate))
        k_idle = max(1, round(p.rate / p.idle_telemetry_rate))
        phase = (-core.ticks) % k_busy  # the batch's slots this tick: phase, phase + k, phase + 2k, ...
        batch_on = self.batch_wanted()
        in_batch = np.zeros(n, dtype=bool)
        if batch_on:
            in_batch[phase::k_busy] = True
        slots = np.arange(n)
        busy = core.slots.phase[:n] != Phase.IDLE
        due = np.where(busy, (slots + core.ticks) % k_busy == 0, (slots + core.ticks) % k_idle == 0)
        due &= self.wanted(n)
        rows = np.flatnonzero((due | in_batch) & np.isfinite(core.slots.pt[:n]))
        if rows.size == 0:
            return
        rows = rows[node.policy.speaks(rows)]
        if rows.size == 0:
            return
        rec, goal_ids, ok = telemetry_frame(core, rows, now)
        if not ok.all():
            for i in rows[~ok].tolist():
                log.error("%s: telemetry not published (non-finite value)", core.robots[i])
        if batch_on:
            self._send_batch(rows, rec, goal_ids, ok & in_batch[rows])
        sel = np.flatnonzero(due[rows] & ok)
        if sel.size:
            idx = rows[sel]
            payloads = telemetry_rows(core, idx, rec[sel], [goal_ids[j] for j in sel.tolist()],
                                      np.ones(sel.size, dtype=bool), node.tid)
            pubs = self.pubs
            for i, payload in zip(idx.tolist(), payloads, strict=True):
                pub = pubs.get(i)
                if pub is not None:  # (wanted only once declared)
                    pub.put(payload)
            self.messages += sel.size

    def _send_batch(self, rows: np.ndarray, rec: np.ndarray, goal_ids: list[str | None],
                    keep: np.ndarray) -> None:
        """Publish the rows ``keep`` of a frame (finite, goal id within the batch's bound) as one batch."""
        short = MAX_GOAL_ID_BYTES // 4  # [characters] at most 4 bytes each in UTF-8: surely within the bound
        keep = keep & np.fromiter((g is None or len(g) <= short or len(g.encode()) <= MAX_GOAL_ID_BYTES
                                   for g in goal_ids), bool, count=len(goal_ids))
        sel = np.flatnonzero(keep)
        if sel.size == 0:
            return
        slots = rows[sel]
        key = slots.tobytes()
        if self._encoders_version != self.node.core.slots.version:  # slots changed hands: other ids
            self._encoders.clear()
            self._encoders_version = self.node.core.slots.version
        enc = self._encoders.get(key)
        if enc is None:
            if len(self._encoders) >= _ENCODER_CACHE:
                self._encoders.clear()
            enc = self._encoders[key] = TelemetryBatchEncoder(self.node.tid, [self.node.core.robots[i]
                                                                                for i in slots.tolist()])
        try:
            self._batch_pub.put(enc.encode([goal_ids[j] for j in sel.tolist()], rec[sel]))
            self.batches += 1
        except ProtocolError as exc:  # cannot happen with checked rows; never a crashed loop
            log.error("telemetry batch not published: %s", exc)

    def entities(self) -> list[Any]:
        """Every zenoh entity declared here (undeclared by the node's close)."""
        with self._lock:
            out = list(self._listeners.values())
        if self._batch_pub is not None:
            out.append(self._batch_pub)
        return out + list(self.pubs.values())
