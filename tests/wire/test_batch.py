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
from wire.states import HOLD_REASONS

pytestmark = pytest.mark.unit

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
    assert k.batch("trk-1", "telemetry") == "refcart/batch/trk-1/telemetry"
    assert k.all_batches("telemetry") == "refcart/batch/*/telemetry"
    with pytest.raises(ProtocolError):
        k.batch("sim-1", "status")
    with pytest.raises(ProtocolError):
        k.all_batches("reference")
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


# ------------------------------------------------------------------------------------------ telemetry
def _telemetry(n: int) -> np.ndarray:
    rec = np.zeros(n, B.TELEMETRY_DTYPE)
    for name in B.TELEMETRY_DTYPE.names:
        if B.TELEMETRY_DTYPE[name].kind == "f":
            rec[name] = np.linspace(-5, 5, n)
    rec["t"] = 1.7e9
    rec["state"] = np.arange(n) % 3
    rec["flags"] = np.arange(n) % 8
    rec["held"] = np.arange(n) % 4
    return rec


def test_telemetry_round_trip_with_goal_ids_of_any_text() -> None:
    ids = [f"cart{i}" for i in range(7)]
    goals = [None, "g-1", 'quote " and \\ back', "new\nline", "ünï", "x" * B.MAX_GOAL_ID_BYTES, None]
    rec = _telemetry(7)
    out = B.decode_telemetry_batch(B.encode_telemetry_batch("trk-1", ids, goals, rec))
    assert out.sender == "trk-1" and out.robots == tuple(ids) and out.goal_ids == tuple(goals)
    assert out.dropped == 0 and out.records.dtype == B.TELEMETRY_DTYPE
    np.testing.assert_array_equal(out.records, rec)
    enc = B.TelemetryBatchEncoder("trk-1", ids)  # the encoder of a fixed id table writes the same bytes
    assert enc.encode(goals, rec) == B.encode_telemetry_batch("trk-1", ids, goals, rec)
    assert B.TELEMETRY_DTYPE.itemsize == 152 and B.TELEMETRY_STATES == ("idle", "executing", "parking")


def test_telemetry_vector_parsed_by_hand_follows_the_documented_layout() -> None:
    vec = VECTORS["telemetry"]
    data = bytes.fromhex(vec["hex"])  # read with struct and json only, not with wire.batch
    magic, kind, flags, n, s_len, ids_len, g_len = struct.unpack_from("<4sHHIIII", data, 0)
    assert (magic, kind, flags, n) == (b"RCB1", 3, 0, 2)
    at = 24 + s_len + ids_len
    assert data[24:24 + s_len] == b"trk-a" and data[24 + s_len:at] == b"cart1\ncart2"
    assert json.loads(data[at:at + g_len]) == ["g-park", "g-path"]
    start = at + g_len + (-(at + g_len) % 8)
    assert len(data) == start + 2 * 152
    floats = struct.unpack_from("<18d", data, start)
    assert floats[:4] == (1767225600.0, 1.0, 2.0, 0.5) and floats[10:12] == (0.25, -0.1)
    assert struct.unpack_from("<3B", data, start + 144) == (2, 3, 0)  # state parking, flags, not held
    assert struct.unpack_from("<3B", data, start + 152 + 144) == (1, 0, 1)  # executing, held POSE_STALE
    dec = B.decode_telemetry_batch(data)
    assert list(dec.goal_ids) == vec["goal_ids"] and list(dec.robots) == vec["robots"]
    for r, want in zip(dec.records, vec["records"], strict=True):
        assert {k: (float(r[k]) if B.TELEMETRY_DTYPE[k].kind == "f" else int(r[k])) for k in want} == want
    rec = np.zeros(2, B.TELEMETRY_DTYPE)
    for k, want in enumerate(vec["records"]):
        for name, v in want.items():
            rec[name][k] = v
    assert B.encode_telemetry_batch(vec["sender"], vec["robots"], vec["goal_ids"], rec) == data


def _tel_header(n: int, s_len: int, ids_len: int, g_len: int) -> bytes:
    return struct.pack("<4sHHIIII", b"RCB1", 3, 0, n, s_len, ids_len, g_len)


def _tel_body(goals: bytes, n: int = 1) -> bytes:
    head = _tel_header(n, 1, 1, len(goals)) + b"sa" + goals
    return head + b"\0" * (-len(head) % 8) + _telemetry(n).tobytes()


@pytest.mark.parametrize(
    ("goals", "field"),
    [
        (b'["g"', "goals"),  # not JSON
        (b'{"a": 1}', "goals"),  # not an array
        (b"[1]", "goals"),  # not a string
        (b'[""]', "goals"),  # an empty goal id
        (b'["a", "b"]', "goals"),  # two goal ids for one record
        (b"[" * 5000, "goals"),  # deep nesting
    ],
)
def test_hostile_goal_tables_are_refused(goals: bytes, field: str) -> None:
    with pytest.raises(ProtocolError) as exc:
        B.decode_telemetry_batch(_tel_body(goals))
    assert exc.value.field == field
    assert B.decode_telemetry_batch(_tel_body(b'["g"]')).goal_ids == ("g",)  # positive control
    assert B.decode_telemetry_batch(_tel_body(b"[null]")).goal_ids == (None,)


def test_telemetry_bounds_and_codes() -> None:
    big = _tel_header(1, 1, 1, 2 + 6 * B.MAX_GOAL_ID_BYTES + 3 + 1) + b"sa"  # goal table over its bound
    with pytest.raises(ProtocolError, match="goal table"):
        B.decode_telemetry_batch(big + b"\0" * 4000)
    with pytest.raises(ProtocolError) as exc:  # a pose batch is not a telemetry batch
        B.decode_telemetry_batch(B.encode_pose_batch("s", ["a"], _poses(1)))
    assert exc.value.field == "kind"
    rec = _telemetry(3)
    data = bytearray(B.encode_telemetry_batch("s", ["a", "b", "c"], ["g1", "g2", None], rec))
    off = len(data) - 3 * 152 + 152 + 144  # record 1, state
    data[off] = 3  # no such state
    out = B.decode_telemetry_batch(bytes(data))
    assert out.robots == ("a", "c") and out.goal_ids == ("g1", None) and out.dropped == 1
    data[off] = 1  # positive control
    assert B.decode_telemetry_batch(bytes(data)).robots == ("a", "b", "c")
    data[off + 2] = len(HOLD_REASONS) + 1  # no such hold reason
    assert B.decode_telemetry_batch(bytes(data)).dropped == 1
    bad = _telemetry(2)
    bad["err_x"][1] = np.nan
    with pytest.raises(ProtocolError, match="records.err_x"):
        B.encode_telemetry_batch("s", ["a", "b"], [None, None], bad)
    with pytest.raises(ProtocolError, match="goals"):
        B.encode_telemetry_batch("s", ["a"], ["x" * (B.MAX_GOAL_ID_BYTES + 1)], _telemetry(1))
    with pytest.raises(ProtocolError, match="goals"):
        B.encode_telemetry_batch("s", ["a"], [""], _telemetry(1))
    with pytest.raises(ProtocolError, match="goals"):
        B.encode_telemetry_batch("s", ["a", "b"], ["g"], _telemetry(2))
    codes = _telemetry(1)
    codes["state"] = 3
    with pytest.raises(ProtocolError, match="code"):
        B.encode_telemetry_batch("s", ["a"], [None], codes)


@given(st.binary(max_size=400))
@settings(max_examples=200, deadline=None)
def test_random_bytes_never_break_the_telemetry_decoder(data: bytes) -> None:
    for blob in (data, _tel_header(1, 1, 1, len(data)) + b"sa" + data):
        try:
            B.decode_telemetry_batch(blob)
        except ProtocolError:
            pass
