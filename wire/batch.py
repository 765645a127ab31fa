"""Batched poses and commands: one Zenoh sample per tick for a whole multi-cart process.

A process that serves many carts (``refcart sim --robots N``) publishes all its poses as one
:class:`PoseBatch` on ``P/batch/<sender>/pose``, and a tracker sends all the commands for that
process's carts as one :class:`CmdBatch` on ``P/batch/<sender>/cmd``.  The per-robot ``pose`` and
``cmd`` keys stay as they are (one robot per process, and everything written against them).

Layout (little-endian, documented with example vectors in ``docs/protocol.md`` and
``wire/schemas/examples/batch.vectors.json``)::

    offset size  field
    0      4     magic  b"RCB1"
    4      2     kind   u16: 1 = pose, 2 = cmd
    6      2     flags  u16: 0 (reserved)
    8      4     count  u32: number of records N
    12     4     sender_len u32: bytes of the sender id (the tracker id for cmd, the sim id for pose)
    16     4     ids_len    u32: bytes of the robot-id table
    20     4     reserved   u32: 0
    24     .     sender  UTF-8
    .      .     ids     UTF-8, the N robot ids joined by "\\n"
    .      .     padding to a multiple of 8 bytes from the start
    .      N*S   records, numpy dtype POSE_DTYPE (S = 48) or CMD_DTYPE (S = 56)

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

import numpy as np
from numpy.typing import NDArray

from wire.errors import ProtocolError
from wire.keys import validate_robot_id

__all__ = [
    "CMD_DTYPE",
    "BatchEncoder",
    "MAX_BATCH_BYTES",
    "MAX_BATCH_ROBOTS",
    "POSE_DTYPE",
    "CmdBatch",
    "PoseBatch",
    "decode_cmd_batch",
    "decode_pose_batch",
    "encode_cmd_batch",
    "encode_pose_batch",
]

MAGIC = b"RCB1"
KIND_POSE = 1
KIND_CMD = 2
HEADER = struct.Struct("<4sHHIIII")  # magic, kind, flags, count, sender_len, ids_len, reserved
MAX_BATCH_ROBOTS = 10_000  # [-] records in one batch
MAX_ID_BYTES = 64  # [bytes] longest robot id (the robot-id rule)
#: [bytes] largest batch: header, sender, id table, padding and records at the largest count
MAX_BATCH_BYTES = HEADER.size + MAX_ID_BYTES + (MAX_ID_BYTES + 1 + 56) * MAX_BATCH_ROBOTS + 8
_ID_CACHE_SIZE = 64  # distinct id tables kept parsed

#: one pose record: stamp [s UNIX], x [m], y [m], theta [rad], v [m/s], omega [rad/s]
POSE_DTYPE = np.dtype([("t", "<f8"), ("x", "<f8"), ("y", "<f8"), ("theta", "<f8"),
                       ("v", "<f8"), ("omega", "<f8")])
#: one command record: stamp [s UNIX], seq [-], claim epoch [-], v [m/s], omega [rad/s],
#: wheel_right, wheel_left [rad/s] (q̇1, q̇2 of map (4))
CMD_DTYPE = np.dtype([("t", "<f8"), ("seq", "<u8"), ("epoch", "<u8"), ("v", "<f8"), ("omega", "<f8"),
                      ("wheel_right", "<f8"), ("wheel_left", "<f8")])
_FLOATS = {KIND_POSE: ("t", "x", "y", "theta", "v", "omega"),
           KIND_CMD: ("t", "v", "omega", "wheel_right", "wheel_left")}
_DTYPES = {KIND_POSE: POSE_DTYPE, KIND_CMD: CMD_DTYPE}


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


_id_cache: OrderedDict[bytes, tuple[str, ...]] = OrderedDict()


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


def _decode(kind: int, data: bytes | bytearray | memoryview) -> tuple[str, tuple[str, ...], NDArray[np.void], int]:  # noqa: E501
    buf = memoryview(data).cast("B") if not isinstance(data, bytes) else data
    size = len(buf)
    if size > MAX_BATCH_BYTES:
        raise ProtocolError("batch", f"{size} bytes is over the limit of {MAX_BATCH_BYTES}")
    if size < HEADER.size:
        raise ProtocolError("batch", f"{size} bytes is shorter than the {HEADER.size}-byte header")
    magic, got_kind, _flags, n, s_len, ids_len, _ = HEADER.unpack_from(buf, 0)
    if magic != MAGIC:
        raise ProtocolError("magic", f"expected {MAGIC!r}, got {bytes(magic)!r}")
    if got_kind != kind:
        raise ProtocolError("kind", f"expected {kind}, got {got_kind}")
    if n > MAX_BATCH_ROBOTS:
        raise ProtocolError("count", f"at most {MAX_BATCH_ROBOTS} records, got {n}")
    if s_len > MAX_ID_BYTES or ids_len > (MAX_ID_BYTES + 1) * max(n, 1):
        raise ProtocolError("ids", "sender or id table longer than the ids it may hold")
    dtype = _DTYPES[kind]
    start = HEADER.size + s_len + ids_len
    start += -start % 8
    if size != start + n * dtype.itemsize:
        raise ProtocolError("batch", f"{size} bytes, expected {start + n * dtype.itemsize} for {n} records")
    try:
        sender = bytes(buf[HEADER.size:HEADER.size + s_len]).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ProtocolError("sender", "not UTF-8") from exc
    validate_robot_id(sender, "sender")
    robots = _ids(bytes(buf[HEADER.size + s_len:HEADER.size + s_len + ids_len]), n)
    rec = np.frombuffer(buf, dtype=dtype, count=n, offset=start)
    ok = np.ones(n, dtype=bool)
    for name in _FLOATS[kind]:
        ok &= np.isfinite(rec[name])
    dropped = int(n - np.count_nonzero(ok))
    if dropped:
        rec = rec[ok]
        robots = tuple(r for r, k in zip(robots, ok, strict=True) if k)
    return sender, robots, rec, dropped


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
    return PoseBatch(*_decode(KIND_POSE, data))


def encode_cmd_batch(sender: str, robots: tuple[str, ...] | list[str], records: NDArray[np.void]) -> bytes:
    """Encode N commands as one batch (``records`` of dtype :data:`CMD_DTYPE`, shape (N,))."""
    return _encode(KIND_CMD, sender, robots, records)


def decode_cmd_batch(data: bytes | bytearray | memoryview) -> CmdBatch:
    """Decode a command batch (same checks as :func:`decode_pose_batch`)."""
    return CmdBatch(*_decode(KIND_CMD, data))
