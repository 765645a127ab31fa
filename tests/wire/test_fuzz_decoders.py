"""Hypothesis fuzz of every wire decoder: any bytes, any JSON, and mutated valid payloads give a decoded
value or a ProtocolError, never another exception (no OverflowError, RecursionError, ValueError...)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wire import batch as B
from wire import codecs
from wire.errors import ProtocolError
from wire.payloads import (
    Cancel,
    Cmd,
    Pose,
    Reference,
    Status,
    Telemetry,
    TrackerStats,
    decode_reference_message,
)
from wire.schema import EXAMPLES_DIR

pytestmark = pytest.mark.unit

DECODERS = {
    "pose": Pose.decode, "cmd": Cmd.decode, "reference": Reference.decode, "cancel": Cancel.decode,
    "reference_message": decode_reference_message, "telemetry": Telemetry.decode,
    "status": Status.decode, "stats": TrackerStats.decode, "fast_pose": codecs.decode_pose,
    "fast_cmd": codecs.decode_cmd, "pose_batch": B.decode_pose_batch, "cmd_batch": B.decode_cmd_batch,
}
HOSTILE = [b'{"t": 1.0, "x": ' + b"1" * 401 + b', "y": 0.0, "theta": 0.0}', b"[" * 5000 + b"]" * 5000,
           b'{"a":' * 5000 + b"1" + b"}" * 5000, b'{"t": ' + b"9" * 5000 + b"}", b"1e999", b"-1e999",
           b" " * (5 * 1024 * 1024), b"\xff", b""]
SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False) | st.text(),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=12), inner, max_size=6),
    max_leaves=30)


def _valid(kind: str) -> dict:
    name = {"fast_pose": "pose", "fast_cmd": "cmd", "reference_message": "reference"}.get(kind, kind)
    return json.loads((EXAMPLES_DIR / f"{name}.valid.json").read_text())


def _decode(kind: str, raw: bytes) -> None:
    try:
        DECODERS[kind](raw)
    except ProtocolError:
        pass  # refused: the only acceptable failure


@pytest.mark.parametrize("kind", sorted(DECODERS))
@pytest.mark.parametrize("raw", HOSTILE, ids=range(len(HOSTILE)))
def test_issue12_payloads_are_a_protocol_error_for_every_decoder(kind, raw):
    with pytest.raises(ProtocolError):
        DECODERS[kind](raw)


@pytest.mark.parametrize("kind", sorted(DECODERS))
@SETTINGS
@given(raw=st.binary(max_size=512))
def test_any_bytes_decode_or_raise_protocol_error(kind, raw):
    _decode(kind, raw)


@pytest.mark.parametrize("kind", sorted(DECODERS))
@SETTINGS
@given(value=json_values)
def test_any_json_decodes_or_raises_protocol_error(kind, value):
    _decode(kind, json.dumps(value).encode())


@pytest.mark.parametrize("kind", [k for k in sorted(DECODERS) if "batch" not in k])
@SETTINGS
@given(data=st.data())
def test_valid_payloads_with_one_field_replaced_decode_or_raise_protocol_error(kind, data):
    examples = _valid(kind)
    d = dict(data.draw(st.sampled_from(examples if isinstance(examples, list) else [examples])))
    field = data.draw(st.sampled_from(sorted(d) or ["t"]))
    d[field] = data.draw(json_values | st.integers(min_value=10**300, max_value=10**400)
                         | st.just([[[[[[[[[[1]]]]]]]]]]))
    _decode(kind, json.dumps(d).encode())


def test_the_valid_examples_decode():  # positive control of the field-replacement fuzz
    for kind in ("pose", "cmd", "telemetry", "status", "stats", "fast_pose", "fast_cmd"):
        examples = _valid(kind)
        for d in examples if isinstance(examples, list) else [examples]:
            DECODERS[kind](json.dumps(d).encode())


@pytest.mark.parametrize("kind", ["pose_batch", "cmd_batch"])
@SETTINGS
@given(data=st.data())
def test_mutated_batches_decode_or_raise_protocol_error(kind, data):
    dtype = B.POSE_DTYPE if kind == "pose_batch" else B.CMD_DTYPE
    n = data.draw(st.integers(0, 5))
    rec = np.zeros(n, dtype)
    raw = bytearray((B.encode_pose_batch if kind == "pose_batch" else B.encode_cmd_batch)(
        "sim-a", [f"c{i}" for i in range(n)], rec))
    DECODERS[kind](bytes(raw))  # positive control: the unmutated batch decodes
    for _ in range(data.draw(st.integers(1, 6))):
        pos = data.draw(st.integers(0, max(len(raw) - 1, 0)))
        if raw:
            raw[pos] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(raw)))
    _decode(kind, bytes(raw[:cut] if data.draw(st.booleans()) else raw))
