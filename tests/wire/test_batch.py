"""The batched pose/command codec: round trips, the layout's example vectors, and hostile input."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wire import batch as B
from wire.errors import ProtocolError
from wire.keys import Keys
from wire.schema import EXAMPLES_DIR

VECTORS = json.loads((EXAMPLES_DIR / "batch.vectors.json").read_text())


def _poses(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    rec = np.zeros(n, B.POSE_DTYPE)
    for name in B.POSE_DTYPE.names:
        rec[name] = rng.uniform(-10, 10, n)
    rec["t"] = 1.7e9 + rng.uniform(0, 1, n)
    return rec


def _cmds(n: int) -> np.ndarray:
    rec = np.zeros(n, B.CMD_DTYPE)
    rec["t"] = 1.7e9
    rec["seq"] = np.arange(n, dtype=np.uint64) * 7
    rec["epoch"] = 3
    rec["v"] = np.linspace(-1, 1, n)
    rec["omega"] = np.linspace(2, -2, n)
    rec["wheel_right"] = rec["v"] / 0.05 + rec["omega"] * 0.2 / 0.05
    rec["wheel_left"] = rec["v"] / 0.05 - rec["omega"] * 0.2 / 0.05
    return rec


def test_pose_round_trip_and_layout() -> None:
    ids = [f"cart{i}" for i in range(1, 1001)]
    rec = _poses(1000)
    data = B.encode_pose_batch("sim-a", ids, rec)
    assert data[:4] == b"RCB1"
    out = B.decode_pose_batch(data)
    assert out.sender == "sim-a" and out.robots == tuple(ids) and out.dropped == 0
    assert out.records.dtype == B.POSE_DTYPE and out.records.shape == (1000,)
    np.testing.assert_array_equal(out.records, rec)
    table = len("\n".join(ids))
    assert len(data) % 8 == 0 and len(data) == 24 + 5 + table + (-(29 + table) % 8) + 48000


def test_cmd_round_trip() -> None:
    rec = _cmds(5)
    out = B.decode_cmd_batch(B.encode_cmd_batch("trk-1", ["a", "b", "c", "d", "e"], rec))
    assert out.sender == "trk-1" and out.robots == ("a", "b", "c", "d", "e")
    np.testing.assert_array_equal(out.records, rec)
    assert out.records["epoch"].tolist() == [3] * 5


@given(n=st.integers(0, 40), seed=st.integers(0, 2**16))
@settings(max_examples=60, deadline=None)
def test_round_trip_any_size(n: int, seed: int) -> None:
    ids = [f"r{seed}_{i}" for i in range(n)]
    rec = _poses(n, seed)
    out = B.decode_pose_batch(B.encode_pose_batch("s", ids, rec))
    assert out.robots == tuple(ids)
    np.testing.assert_array_equal(out.records, rec)


@pytest.mark.parametrize("kind", ["pose", "cmd"])
def test_example_vectors(kind: str) -> None:
    vec = VECTORS[kind]
    data = bytes.fromhex(vec["hex"])
    dec = B.decode_pose_batch(data) if kind == "pose" else B.decode_cmd_batch(data)
    assert dec.sender == vec["sender"] and list(dec.robots) == vec["robots"]
    names = dec.records.dtype.names
    assert [dict(zip(names, map(float, r), strict=True)) for r in dec.records] == vec["records"]
    dtype = B.POSE_DTYPE if kind == "pose" else B.CMD_DTYPE
    rec = np.array([tuple(r[n] for n in dtype.names) for r in vec["records"]], dtype=dtype)
    enc = B.encode_pose_batch if kind == "pose" else B.encode_cmd_batch
    assert enc(vec["sender"], vec["robots"], rec) == data  # the encoder writes the vector byte for byte


def test_non_finite_records_are_dropped_and_counted() -> None:
    rec = _poses(3)
    data = bytearray(B.encode_pose_batch("s", ["a", "b", "c"], rec))
    off = len(data) - 3 * 48 + 48 + 8  # record 1, field x
    data[off:off + 8] = struct.pack("<d", float("nan"))
    out = B.decode_pose_batch(bytes(data))
    assert out.robots == ("a", "c") and out.dropped == 1
    assert np.isfinite(out.records["x"]).all()
    data[off:off + 8] = struct.pack("<d", 1.0)  # positive control: the same record, finite, is kept
    assert B.decode_pose_batch(bytes(data)).robots == ("a", "b", "c")


def _header(kind: int = 1, n: int = 1, s_len: int = 1, ids_len: int = 1, magic: bytes = b"RCB1") -> bytes:
    return struct.pack("<4sHHIIII", magic, kind, 0, n, s_len, ids_len, 0)


@pytest.mark.parametrize(
    ("data", "field"),
    [
        (b"", "batch"),
        (b"RCB1", "batch"),
        (_header(magic=b"XXXX") + b"sa" + b"\0" * 6 + b"\0" * 48, "magic"),
        (_header(kind=2) + b"sa" + b"\0" * 6 + b"\0" * 48, "kind"),
        (_header(n=B.MAX_BATCH_ROBOTS + 1), "count"),
        (_header(n=2**32 - 1, ids_len=2**32 - 1), "count"),
        (_header(s_len=2**31), "ids"),
        (_header(n=1) + b"sa" + b"\0" * 6 + b"\0" * 47, "batch"),  # one byte short
        (_header(n=1) + b"sa" + b"\0" * 6 + b"\0" * 49, "batch"),  # one byte long
        (_header(n=1, ids_len=2) + b"s-a" + b"\0" * 5 + b"\0" * 48, "ids[0]"),  # id breaks the rule
        (_header(n=2, ids_len=3) + b"sa\na" + b"\0" * 4 + b"\0" * 96, "ids"),  # the same id twice
        (_header(n=1, ids_len=1) + b"s\xff" + b"\0" * 6 + b"\0" * 48, "ids"),  # not UTF-8
        (_header(n=2, ids_len=1) + b"sa" + b"\0" * 6 + b"\0" * 96, "ids"),  # 1 id for 2 records
        (_header(s_len=1, n=0, ids_len=0) + b"-" + b"\0" * 7, "sender"),
        (b"\0" * (B.MAX_BATCH_BYTES + 1), "batch"),
    ],
)
def test_hostile_batches_are_refused_with_the_field(data: bytes, field: str) -> None:
    with pytest.raises(ProtocolError) as exc:
        B.decode_pose_batch(data)
    assert exc.value.field == field


def test_valid_minimal_batch_decodes() -> None:  # positive control of the hostile cases' shape
    data = _header(n=1) + b"sa" + b"\0" * 6 + struct.pack("<6d", 1.7e9, 1, 2, 0.5, 0, 0)
    out = B.decode_pose_batch(data)
    assert out.sender == "s" and out.robots == ("a",) and out.records["y"][0] == 2.0


@given(st.binary(max_size=400))
@settings(max_examples=300, deadline=None)
def test_random_bytes_never_raise_anything_but_protocol_error(data: bytes) -> None:
    for dec in (B.decode_pose_batch, B.decode_cmd_batch):
        try:
            dec(data)
        except ProtocolError:
            pass


def test_encoder_refuses_what_the_decoder_would() -> None:
    rec = _poses(2)
    rec["theta"][1] = np.inf
    with pytest.raises(ProtocolError, match="records.theta"):
        B.encode_pose_batch("s", ["a", "b"], rec)
    with pytest.raises(ProtocolError):
        B.encode_pose_batch("s", ["a", "a/b"], _poses(2))
    with pytest.raises(ProtocolError):
        B.encode_pose_batch("s", ["a"], _poses(2))


def test_batch_keys() -> None:
    k = Keys("refcart")
    assert k.batch("sim-1", "pose") == "refcart/batch/sim-1/pose"
    assert k.all_batches("cmd") == "refcart/batch/*/cmd"
    with pytest.raises(ProtocolError):
        k.batch("sim-1", "telemetry")
    with pytest.raises(ProtocolError):
        k.pose("batch")  # a robot can never be called batch


def test_pose_vector_parsed_by_hand_follows_the_documented_layout() -> None:
    data = bytes.fromhex(VECTORS["pose"]["hex"])  # read with struct only, not with wire.batch
    magic, kind, flags, n, s_len, ids_len, reserved = struct.unpack_from("<4sHHIIII", data, 0)
    assert (magic, kind, flags, n, reserved) == (b"RCB1", 1, 0, 2, 0)
    assert data[24:24 + s_len] == b"sim-a"
    assert data[24 + s_len:24 + s_len + ids_len] == b"cart1\ncart2"
    start = 24 + s_len + ids_len
    start += -start % 8
    assert len(data) == start + 2 * 48
    assert struct.unpack_from("<6d", data, start) == (1767225600.0, 1.0, 2.0, 0.5, 0.25, -0.1)
    assert struct.unpack_from("<6d", data, start + 48)[1] == -3.5


@pytest.mark.parametrize("kind", ["pose", "cmd"])
def test_batch_encoder_equals_the_one_shot_encoder_and_checks_records(kind):
    robots = [f"cart{i}" for i in range(1, 6)]
    rec = _poses(5) if kind == "pose" else _cmds(5)
    enc = B.BatchEncoder(kind, "sim-a", robots)
    one_shot = B.encode_pose_batch if kind == "pose" else B.encode_cmd_batch
    assert enc.encode(rec) == one_shot("sim-a", robots, rec)
    decode = B.decode_pose_batch if kind == "pose" else B.decode_cmd_batch
    got = decode(enc.encode(rec))
    assert got.robots == tuple(robots) and got.records.tobytes() == rec.tobytes()
    bad = rec.copy()
    bad["v"][2] = np.nan
    with pytest.raises(ProtocolError, match="records.v"):
        enc.encode(bad)
    with pytest.raises(ProtocolError, match="shape"):
        enc.encode(rec[:4])
    with pytest.raises(ProtocolError):
        B.BatchEncoder(kind, "sim-a", ["cart1", "cart1"])
