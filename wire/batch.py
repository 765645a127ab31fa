"""Batched poses, commands and telemetry: one Zenoh sample per tick for a whole multi-cart process.

A process that serves many carts (``refcart sim --robots N``) publishes all its poses as one
:class:`PoseBatch` on ``P/batch/<sender>/pose``, and a tracker sends all the commands for that
process's carts as one :class:`CmdBatch` on ``P/batch/<sender>/cmd``; a tracker publishes the
telemetry of the carts due at a tick as one :class:`TelemetryBatch` on ``P/batch/<tracker>/telemetry``.
The per-robot ``pose``, ``cmd`` and ``telemetry`` keys stay as they are (one robot per process, and
everything written against them).

Layout (little-endian, documented with example vectors in ``docs/protocol.md`` and
``wire/schemas/examples/batch.vectors.json``)::

    offset size  field
    0      4     magic  b"RCB1"
    4      2     kind   u16: 1 = pose, 2 = cmd, 3 = telemetry
    6      2     flags  u16: 0 (reserved)
    8      4     count  u32: number of records N
    12     4     sender_len u32: bytes of the sender id (the tracker id for cmd, the sim id for pose)
    16     4     ids_len    u32: bytes of the robot-id table
    20     4     goals_len  u32: bytes of the goal-id table (telemetry; 0 for pose and cmd)
    24     .     sender  UTF-8
    .      .     ids     UTF-8, the N robot ids joined by "\\n"
    .      .     goals   UTF-8, telemetry only: the N goal ids joined by "\\n" ("" for none)
    .      .     padding to a multiple of 8 bytes from the start
    .      N*S   records, numpy dtype POSE_DTYPE (S = 48), CMD_DTYPE (S = 56) or TELEMETRY_DTYPE (S = 152)

Decoding is one ``np.frombuffer`` for the records; the id table is parsed and checked once per
distinct table (a small cache keyed by its bytes), since a sender repeats the same table every tick.
Every bound is checked before anything is allocated: the total size (:data:`MAX_BATCH_BYTES`), the
count (:data:`MAX_BATCH_ROBOTS`), the lengths adding up exactly, each id following the robot-id rule
and appearing once.  Records with a non-finite number are dropped and counted, never returned.
"""

from __future__ import annotations

import struct
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import msgspec
import numpy as np
from numpy.typing import NDArray

from wire.errors import ProtocolError
from wire.keys import validate_robot_id
from wire.states import HOLD_REASONS

__all__ = [
    "CMD_DTYPE",
    "TELEMETRY_DTYPE",
    "TELEMETRY_STATES",
    "BatchEncoder",
    "MAX_BATCH_BYTES",
    "MAX_BATCH_ROBOTS",
    "MAX_TELEMETRY_BATCH_BYTES",
    "POSE_DTYPE",
    "CmdBatch",
    "PoseBatch",
    "TelemetryBatch",
    "TelemetryBatchEncoder",
    "decode_cmd_batch",
    "decode_pose_batch",
    "decode_telemetry_batch",
    "encode_cmd_batch",
    "encode_pose_batch",
    "encode_telemetry_batch",
    "telemetry_dicts",
]

MAGIC = b"RCB1"
KIND_POSE = 1
KIND_CMD = 2
KIND_TELEMETRY = 3
HEADER = struct.Struct("<4sHHIIII")  # magic, kind, flags, count, sender_len, ids_len, goals_len
MAX_BATCH_ROBOTS = 10_000  # [-] records in one batch
MAX_ID_BYTES = 64  # [bytes] longest robot id (the robot-id rule)
#: [bytes] largest batch: header, sender, id table, padding and records at the largest count
#: [bytes] longest goal id a telemetry batch carries (a record whose goal id is longer is left out by
#: the tracker and goes on its per-robot key only)
MAX_GOAL_ID_BYTES = 256
#: [bytes] largest goal-id table for N records: a JSON array of N strings of at most MAX_GOAL_ID_BYTES
#: (each escaped character counts 6 bytes at most) or nulls
_GOALS_PER_RECORD = 6 * MAX_GOAL_ID_BYTES + 3
#: [bytes] largest pose or command batch: header, sender, id table, padding and records at the largest count
MAX_BATCH_BYTES = HEADER.size + MAX_ID_BYTES + (MAX_ID_BYTES + 1 + 56) * MAX_BATCH_ROBOTS + 8
#: [bytes] largest telemetry batch: the same with the goal table and 152-byte records
MAX_TELEMETRY_BATCH_BYTES = (HEADER.size + MAX_ID_BYTES + 2 + 8
                             + (MAX_ID_BYTES + 1 + _GOALS_PER_RECORD + 152) * MAX_BATCH_ROBOTS)
_ID_CACHE_SIZE = 64  # distinct id tables kept parsed

#: one pose record: stamp [s UNIX], x [m], y [m], theta [rad], v [m/s], omega [rad/s]
POSE_DTYPE = np.dtype([("t", "<f8"), ("x", "<f8"), ("y", "<f8"), ("theta", "<f8"),
                       ("v", "<f8"), ("omega", "<f8")])
#: one command record: stamp [s UNIX], seq [-], claim epoch [-], v [m/s], omega [rad/s],
#: wheel_right, wheel_left [rad/s] (q̇1, q̇2 of map (4))
CMD_DTYPE = np.dtype([("t", "<f8"), ("seq", "<u8"), ("epoch", "<u8"), ("v", "<f8"), ("omega", "<f8"),
                      ("wheel_right", "<f8"), ("wheel_left", "<f8")])
#: telemetry state of each ``state`` code (the ``state`` field of ``P/<robot>/telemetry``)
TELEMETRY_STATES = ("idle", "executing", "parking")
#: bits of the telemetry ``flags`` field: which optional parts of the per-robot telemetry are present
TEL_REFERENCE = 1  # reference and error (else both null)
TEL_PROGRESS = 2  # progress fraction and distance_left
TEL_TIME_LEFT = 4  # progress time_left (path goals)
#: one telemetry record (the numbers of ``P/<robot>/telemetry``, 152 bytes): stamp [s UNIX]; pose x [m],
#: y [m], theta [rad]; reference ref_x [m], ref_y [m], ref_theta [rad] and error err_x [m], err_y [m],
#: err_theta [rad] (0 unless flags & TEL_REFERENCE); command v [m/s], omega [rad/s]; progress fraction
#: [-], distance_left [m] (0 unless TEL_PROGRESS), time_left [s] (0 unless TEL_TIME_LEFT); hold
#: held_since [s UNIX], held_duration [s], held_total [s] (0 unless held > 0); state u8 (index in
#: TELEMETRY_STATES), flags u8, held u8 (0: not held, else 1 + index in wire.states.HOLD_REASONS), 5 pad
TELEMETRY_DTYPE = np.dtype([("t", "<f8"), ("x", "<f8"), ("y", "<f8"), ("theta", "<f8"),
                            ("ref_x", "<f8"), ("ref_y", "<f8"), ("ref_theta", "<f8"),
                            ("err_x", "<f8"), ("err_y", "<f8"), ("err_theta", "<f8"),
                            ("v", "<f8"), ("omega", "<f8"), ("fraction", "<f8"), ("distance_left", "<f8"),
                            ("time_left", "<f8"), ("held_since", "<f8"), ("held_duration", "<f8"),
                            ("held_total", "<f8"), ("state", "u1"), ("flags", "u1"), ("held", "u1"),
                            ("_pad", "V5")])
_FLOATS = {KIND_POSE: ("t", "x", "y", "theta", "v", "omega"),
           KIND_CMD: ("t", "v", "omega", "wheel_right", "wheel_left"),
           KIND_TELEMETRY: tuple(n for n in TELEMETRY_DTYPE.names if TELEMETRY_DTYPE[n].kind == "f")}
_DTYPES = {KIND_POSE: POSE_DTYPE, KIND_CMD: CMD_DTYPE, KIND_TELEMETRY: TELEMETRY_DTYPE}


@dataclass(frozen=True)
class _Batch:
    """A decoded batch.

    Attributes
    ----------
    sender : str
        Id of the sending process (sim id for poses, tracker id for commands).
    robots : tuple of str
        Robot ids, shape (N,), in record order (only the records kept).
    records : numpy.ndarray
        Structured array of shape (N,), dtype :data:`POSE_DTYPE` or :data:`CMD_DTYPE`, read-only.
    dropped : int
        Records dropped because a number in them was not finite.
    """

    sender: str
    robots: tuple[str, ...]
    records: NDArray[np.void]
    dropped: int = 0


class PoseBatch(_Batch):
    """A decoded pose batch (``P/batch/<sender>/pose``)."""


class CmdBatch(_Batch):
    """A decoded command batch (``P/batch/<sender>/cmd``)."""


@dataclass(frozen=True)
class TelemetryBatch(_Batch):
    """A decoded telemetry batch (``P/batch/<tracker>/telemetry``).

    Attributes
    ----------
    goal_ids : tuple of (str or None)
        Goal id of each record kept (None: no goal), shape (N,).
    """

    goal_ids: tuple[str | None, ...] = ()


_id_cache: OrderedDict[bytes, tuple[str, ...]] = OrderedDict()
_GOALS_DECODER = msgspec.json.Decoder(list[str | None])
_GOALS_ENCODE = msgspec.json.Encoder().encode


def _ids(table: bytes, count: int) -> tuple[str, ...]:
    hit = _id_cache.get(table)
    if hit is not None:
        _id_cache.move_to_end(table)
        return hit
    try:
        text = table.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ProtocolError("ids", "the id table is not UTF-8") from exc
    ids = tuple(text.split("\n")) if count else ()
    if len(ids) != count:
        raise ProtocolError("ids", f"{len(ids)} ids for {count} records")
    for i, r in enumerate(ids):
        validate_robot_id(r, f"ids[{i}]")
    if len(set(ids)) != count:
        raise ProtocolError("ids", "a robot id appears twice")
    _id_cache[table] = ids
    if len(_id_cache) > _ID_CACHE_SIZE:
        _id_cache.popitem(last=False)
    return ids


def _encode(kind: int, sender: str, robots: tuple[str, ...] | list[str], records: NDArray[np.void]) -> bytes:
    validate_robot_id(sender, "sender")
    n = len(robots)
    if n > MAX_BATCH_ROBOTS:
        raise ProtocolError("count", f"at most {MAX_BATCH_ROBOTS} records, got {n}")
    rec = np.asarray(records, dtype=_DTYPES[kind])
    if rec.shape != (n,):
        raise ProtocolError("records", f"shape {rec.shape} for {n} robots")
    for name in _FLOATS[kind]:
        if not np.isfinite(rec[name]).all():
            raise ProtocolError(f"records.{name}", "must be finite")
    for i, r in enumerate(robots):
        validate_robot_id(r, f"ids[{i}]")
    if len(set(robots)) != n:
        raise ProtocolError("ids", "a robot id appears twice")
    s, ids = sender.encode(), "\n".join(robots).encode()
    head = HEADER.pack(MAGIC, kind, 0, n, len(s), len(ids), 0) + s + ids
    return head + b"\0" * (-len(head) % 8) + rec.tobytes()


def _decode(kind: int, data: bytes | bytearray | memoryview) -> tuple[Any, ...]:
    buf = memoryview(data).cast("B") if not isinstance(data, bytes) else data
    size = len(buf)
    cap = MAX_TELEMETRY_BATCH_BYTES if kind == KIND_TELEMETRY else MAX_BATCH_BYTES
    if size > cap:
        raise ProtocolError("batch", f"{size} bytes is over the limit of {cap}")
    if size < HEADER.size:
        raise ProtocolError("batch", f"{size} bytes is shorter than the {HEADER.size}-byte header")
    magic, got_kind, _flags, n, s_len, ids_len, g_len = HEADER.unpack_from(buf, 0)
    if magic != MAGIC:
        raise ProtocolError("magic", f"expected {MAGIC!r}, got {bytes(magic)!r}")
    if got_kind != kind:
        raise ProtocolError("kind", f"expected {kind}, got {got_kind}")
    if n > MAX_BATCH_ROBOTS:
        raise ProtocolError("count", f"at most {MAX_BATCH_ROBOTS} records, got {n}")
    if s_len > MAX_ID_BYTES or ids_len > (MAX_ID_BYTES + 1) * max(n, 1):
        raise ProtocolError("ids", "sender or id table longer than the ids it may hold")
    if kind != KIND_TELEMETRY:
        g_len = 0  # the reserved field of pose and command batches (written 0, not read)
    elif g_len > 2 + _GOALS_PER_RECORD * max(n, 1):
        raise ProtocolError("goals", "goal table longer than the goal ids it may hold")
    dtype = _DTYPES[kind]
    start = HEADER.size + s_len + ids_len + g_len
    start += -start % 8
    if size != start + n * dtype.itemsize:
        raise ProtocolError("batch", f"{size} bytes, expected {start + n * dtype.itemsize} for {n} records")
    try:
        sender = bytes(buf[HEADER.size:HEADER.size + s_len]).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ProtocolError("sender", "not UTF-8") from exc
    validate_robot_id(sender, "sender")
    robots = _ids(bytes(buf[HEADER.size + s_len:HEADER.size + s_len + ids_len]), n)
    goals: tuple[str | None, ...] = ()
    if kind == KIND_TELEMETRY:
        at = HEADER.size + s_len + ids_len
        try:
            goals = tuple(_GOALS_DECODER.decode(bytes(buf[at:at + g_len])))
        except (msgspec.DecodeError, RecursionError) as exc:
            raise ProtocolError("goals", f"not a JSON array of goal ids: {str(exc)[:80]}") from exc
        if len(goals) != n or any(g == "" for g in goals):
            raise ProtocolError("goals", f"{len(goals)} goal ids (non-empty or null) for {n} records")
    rec = np.frombuffer(buf, dtype=dtype, count=n, offset=start)
    ok = np.ones(n, dtype=bool)
    for name in _FLOATS[kind]:
        ok &= np.isfinite(rec[name])
    if kind == KIND_TELEMETRY:
        ok &= rec["state"] < len(TELEMETRY_STATES)
        ok &= rec["held"] <= len(HOLD_REASONS)
    dropped = int(n - np.count_nonzero(ok))
    if dropped:
        rec = rec[ok]
        keep = ok.tolist()
        robots = tuple(r for r, k in zip(robots, keep, strict=True) if k)
        goals = tuple(g for g, k in zip(goals, keep, strict=True) if k) if goals else goals
    return sender, robots, rec, dropped, goals


class BatchEncoder:
    """Encode batches of one sender for one id table, the header built and checked once.

    A sim sends the same ids every tick, and a tracker the same ids to a sim for as long as the
    same carts are driven: :meth:`encode` then only checks the records and copies them.

    Parameters
    ----------
    kind : {"pose", "cmd"}
    sender : str
        Id of the publishing process.
    robots : sequence of str
        Robot ids, length N, distinct (checked here, once).
    """

    def __init__(self, kind: str, sender: str, robots: tuple[str, ...] | list[str]):
        self.kind = {"pose": KIND_POSE, "cmd": KIND_CMD}[kind]
        self.robots = tuple(robots)
        self.dtype = _DTYPES[self.kind]
        # the header of an empty-record batch of these ids: _encode checks the sender, ids and count
        head = _encode(self.kind, sender, self.robots, np.zeros(len(self.robots), self.dtype))
        self._head = head[: len(head) - len(self.robots) * self.dtype.itemsize]

    def encode(self, records: NDArray[np.void]) -> bytes:
        """One batch of ``records`` (shape (N,), dtype :data:`POSE_DTYPE` or :data:`CMD_DTYPE`).

        Raises
        ------
        ProtocolError
            A wrong shape or a non-finite number (nothing is encoded).
        """
        rec = np.asarray(records, dtype=self.dtype)
        if rec.shape != (len(self.robots),):
            raise ProtocolError("records", f"shape {rec.shape} for {len(self.robots)} robots")
        for name in _FLOATS[self.kind]:
            if not np.isfinite(rec[name]).all():
                raise ProtocolError(f"records.{name}", "must be finite")
        return self._head + rec.tobytes()


def encode_pose_batch(sender: str, robots: tuple[str, ...] | list[str], records: NDArray[np.void]) -> bytes:
    """Encode N poses as one batch.

    Parameters
    ----------
    sender : str
        Id of the publishing process.
    robots : sequence of str
        Robot ids, length N, distinct.
    records : numpy.ndarray
        Shape (N,), dtype :data:`POSE_DTYPE` (or convertible to it).

    Raises
    ------
    ProtocolError
        An invalid id, a non-finite number, or more than :data:`MAX_BATCH_ROBOTS` records.
    """
    return _encode(KIND_POSE, sender, robots, records)


def decode_pose_batch(data: bytes | bytearray | memoryview) -> PoseBatch:
    """Decode a pose batch (bounds checked before any allocation; non-finite records dropped).

    Raises
    ------
    ProtocolError
        Naming the field that breaks the layout.
    """
    return PoseBatch(*_decode(KIND_POSE, data)[:4])


def encode_cmd_batch(sender: str, robots: tuple[str, ...] | list[str], records: NDArray[np.void]) -> bytes:
    """Encode N commands as one batch (``records`` of dtype :data:`CMD_DTYPE`, shape (N,))."""
    return _encode(KIND_CMD, sender, robots, records)


def decode_cmd_batch(data: bytes | bytearray | memoryview) -> CmdBatch:
    """Decode a command batch (same checks as :func:`decode_pose_batch`)."""
    return CmdBatch(*_decode(KIND_CMD, data)[:4])


def _check_telemetry(robots: tuple[str, ...], goal_ids: Any, rec: NDArray[np.void]) -> bytes:
    """The goal table of a telemetry batch (checks the goal ids and the codes of ``rec``)."""
    goals = list(goal_ids)
    if len(goals) != len(robots):
        raise ProtocolError("goals", f"{len(goals)} goal ids for {len(robots)} robots")
    short = MAX_GOAL_ID_BYTES // 4  # [characters] at most 4 bytes each in UTF-8: surely within the bound
    for i, g in enumerate(goals):
        if g is None:
            continue
        if type(g) is not str or not g or (len(g) > short and len(g.encode()) > MAX_GOAL_ID_BYTES):
            raise ProtocolError(f"goals[{i}]", f"a goal id is a non-empty string of at most "
                                f"{MAX_GOAL_ID_BYTES} bytes, or null")
    if rec.size and (rec["state"].max() >= len(TELEMETRY_STATES) or rec["held"].max() > len(HOLD_REASONS)):
        raise ProtocolError("records", "state or held code out of range")
    return _GOALS_ENCODE(goals)


def encode_telemetry_batch(sender: str, robots: tuple[str, ...] | list[str], goal_ids: Any,
                           records: NDArray[np.void]) -> bytes:
    """Encode N carts' telemetry as one batch.

    Parameters
    ----------
    sender : str
        Id of the publishing tracker.
    robots : sequence of str
        Robot ids, length N, distinct.
    goal_ids : sequence of (str or None)
        Goal id of each record (None: no goal), length N, each at most :data:`MAX_GOAL_ID_BYTES`.
    records : numpy.ndarray
        Shape (N,), dtype :data:`TELEMETRY_DTYPE`.

    Raises
    ------
    ProtocolError
        An invalid id, a non-finite number, a code out of range, or more than :data:`MAX_BATCH_ROBOTS`.
    """
    return TelemetryBatchEncoder(sender, robots).encode(goal_ids, records)


class TelemetryBatchEncoder:
    """Encode telemetry batches of one tracker for one id table (sender and ids checked once).

    Parameters
    ----------
    sender : str
        Id of the publishing tracker.
    robots : sequence of str
        Robot ids, length N, distinct.
    """

    def __init__(self, sender: str, robots: tuple[str, ...] | list[str]):
        self.robots = tuple(robots)
        head = _encode(KIND_TELEMETRY, sender, self.robots, np.zeros(len(self.robots), TELEMETRY_DTYPE))
        self._s_len, self._ids_len = HEADER.unpack_from(head, 0)[4:6]
        self._body = head[HEADER.size:HEADER.size + self._s_len + self._ids_len]  # sender and ids

    def encode(self, goal_ids: Any, records: NDArray[np.void]) -> bytes:
        """One batch: ``goal_ids`` (length N, str or None) and ``records`` (shape (N,), TELEMETRY_DTYPE).

        Raises
        ------
        ProtocolError
            A wrong shape, a non-finite number, a code out of range or an invalid goal id.
        """
        n = len(self.robots)
        rec = np.asarray(records, dtype=TELEMETRY_DTYPE)
        if rec.shape != (n,):
            raise ProtocolError("records", f"shape {rec.shape} for {n} robots")
        for name in _FLOATS[KIND_TELEMETRY]:
            if not np.isfinite(rec[name]).all():
                raise ProtocolError(f"records.{name}", "must be finite")
        goals = _check_telemetry(self.robots, goal_ids, rec)
        head = HEADER.pack(MAGIC, KIND_TELEMETRY, 0, n, self._s_len, self._ids_len, len(goals))
        head += self._body + goals
        return head + b"\0" * (-len(head) % 8) + rec.tobytes()


def decode_telemetry_batch(data: bytes | bytearray | memoryview) -> TelemetryBatch:
    """Decode a telemetry batch (same checks as :func:`decode_pose_batch`, and the goal table's: a JSON
    array of N non-empty strings or nulls within its bound; a record with a non-finite number or a code
    out of range is dropped and counted)."""
    sender, robots, rec, dropped, goals = _decode(KIND_TELEMETRY, data)
    return TelemetryBatch(sender, robots, rec, dropped, goals)


def telemetry_dicts(batch: TelemetryBatch, rows: NDArray[np.intp] | None = None) -> list[dict[str, Any]]:
    """The per-robot telemetry (the dict of ``wire.payloads.Telemetry.to_dict``) of ``rows`` of a batch.

    The same dict the per-robot JSON of that record decodes to (``P/<robot>/telemetry``, the tracker
    naming itself the batch's sender), built from a few column conversions: a consumer of the batch
    applies each robot's row as it would that robot's message.

    Parameters
    ----------
    batch : TelemetryBatch
    rows : ndarray of int, shape (M,), optional
        Indices of the records wanted (default: every record), in the order returned.
    """
    rec = batch.records if rows is None else batch.records[rows]
    idx = range(len(batch.robots)) if rows is None else np.asarray(rows).tolist()
    robots, goals, tracker = batch.robots, batch.goal_ids, batch.sender
    c = {name: rec[name].tolist() for name in _FLOATS[KIND_TELEMETRY]}
    t, x, y, th = c["t"], c["x"], c["y"], c["theta"]
    rx, ry, rth, ex, ey, eth = c["ref_x"], c["ref_y"], c["ref_theta"], c["err_x"], c["err_y"], c["err_theta"]
    v, w, fr, dl, tl = c["v"], c["omega"], c["fraction"], c["distance_left"], c["time_left"]
    hs, hd, ht = c["held_since"], c["held_duration"], c["held_total"]
    flags, state, held = rec["flags"].tolist(), rec["state"].tolist(), rec["held"].tolist()
    out: list[dict[str, Any]] = []
    for k, j in enumerate(idx):
        f, h = flags[k], held[k]
        ref_on = f & TEL_REFERENCE
        progress = None
        if f & TEL_PROGRESS:
            progress = {"fraction": fr[k], "distance_left": dl[k],
                        "time_left": tl[k] if f & TEL_TIME_LEFT else None}
        out.append({
            "t": t[k], "robot": robots[j], "tracker": tracker, "goal_id": goals[j],
            "state": TELEMETRY_STATES[state[k]], "pose": [x[k], y[k], th[k]],
            "reference": [rx[k], ry[k], rth[k]] if ref_on else None,
            "error": [ex[k], ey[k], eth[k]] if ref_on else None, "cmd": [v[k], w[k]], "progress": progress,
            "held": None if not h else {"reason": HOLD_REASONS[h - 1].value, "since": hs[k],
                                        "duration": hd[k], "total": ht[k]}})
    return out
