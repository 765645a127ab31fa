"""The wire protocol: example payloads against the JSON Schemas and the decoders, keys, NaN refusal."""

from __future__ import annotations

import json
import math

import pytest

from wire.errors import ProtocolError
from wire.keys import Keys
from wire.payloads import (
    DEFAULT_TOLERANCE,
    PAYLOAD_CLASSES,
    Cancel,
    Pose,
    Reference,
    decode_reference_message,
)
from wire.qos import QOS
from wire.schema import EXAMPLES_DIR, SCHEMA_NAMES, validate_schema

pytestmark = pytest.mark.unit

VALID = [(name, i, ex) for name in SCHEMA_NAMES
         for i, ex in enumerate(json.loads((EXAMPLES_DIR / f"{name}.valid.json").read_text()))]
INVALID = json.loads((EXAMPLES_DIR / "invalid.json").read_text())


@pytest.mark.parametrize(("name", "i", "payload"), VALID, ids=[f"{n}-{i}" for n, i, _ in VALID])
def test_example_payloads_validate_against_their_schema(name, i, payload):
    validate_schema(name, payload)
    cls = PAYLOAD_CLASSES[name]
    obj = cls.from_dict(payload)
    again = cls.decode(obj.encode())
    assert again == obj
    validate_schema(name, json.loads(obj.encode()))  # what the encoder emits is valid too


@pytest.mark.parametrize("case", INVALID, ids=[f"{c['schema']}-{c['field']}" for c in INVALID])
def test_invalid_payloads_are_rejected_by_schema_and_decoder_naming_the_field(case):
    with pytest.raises(ProtocolError) as by_schema:
        validate_schema(case["schema"], case["payload"])
    with pytest.raises(ProtocolError) as by_decoder:
        PAYLOAD_CLASSES[case["schema"]].from_dict(case["payload"])
    assert by_decoder.value.field.split("[")[0] == case["field"]
    parts = case["field"].split(".")  # e.g. law.gains.Q: the schema names the element below it (.1.1)
    assert by_schema.value.field.split(".")[:len(parts)] == parts


def test_every_schema_has_examples_and_every_example_file_a_schema():
    files = {p.name.split(".")[0] for p in EXAMPLES_DIR.glob("*.valid.json")}
    assert files == set(SCHEMA_NAMES)
    assert {c["schema"] for c in INVALID} == set(SCHEMA_NAMES)


def test_reference_messages_dispatch_on_type():
    ref, cancel = (json.loads((EXAMPLES_DIR / f"{n}.valid.json").read_text())[0]
                   for n in ("reference", "cancel"))
    assert isinstance(decode_reference_message(json.dumps(ref).encode()), Reference)
    assert isinstance(decode_reference_message(json.dumps(cancel)), Cancel)
    with pytest.raises(ProtocolError, match="type"):
        decode_reference_message(b'{"type": "launch"}')
    with pytest.raises(ProtocolError, match="not UTF-8 JSON"):
        decode_reference_message(b"\xff{")


def test_non_finite_numbers_never_encode_nor_decode():
    pose = Pose(t=1.0, x=math.nan, y=0.0, theta=0.0)
    with pytest.raises(ProtocolError, match="non-finite"):
        pose.encode()
    with pytest.raises(ProtocolError):
        Pose.decode(b'{"t": 1, "x": NaN, "y": 0, "theta": 0}')
    with pytest.raises(ProtocolError, match="x"):
        Pose.decode(b'{"t": 1, "x": 1e999, "y": 0, "theta": 0}')  # parses to inf


def test_keys_under_a_prefix_and_their_parsing():
    k = Keys("fleet/a")
    assert k.pose("cart1") == "fleet/a/cart1/pose"
    assert k.cmd("cart1") == "fleet/a/cart1/cmd"
    assert k.reference("c") == "fleet/a/c/reference"
    assert k.telemetry("c") == "fleet/a/c/telemetry" and k.status("c") == "fleet/a/c/status"
    assert k.alive_robot("c") == "fleet/a/alive/robot/c" and k.alive_tracker("t") == "fleet/a/alive/tracker/t"
    assert k.stats("t") == "fleet/a/tracker/t/stats"
    assert k.all("pose") == "fleet/a/*/pose"
    assert k.parse("fleet/a/cart1/pose") == ("cart1", "pose")
    for bad in ("other/cart1/pose", "fleet/a/alive/robot/x"):
        with pytest.raises(ProtocolError):
            k.parse(bad)
    for robot in ("alive", "tracker", "a/b", "*", "", "x" * 65):
        with pytest.raises(ProtocolError):
            k.pose(robot)
    for prefix in ("", "a/*", "a b", "$x"):
        with pytest.raises(ProtocolError):
            Keys(prefix)


def test_reference_defaults_and_mode_rules():
    base = {"type": "reference", "goal_id": "g", "robot": "c", "t0": 1.0, "goal": [0, 0, 0]}
    r = Reference.from_dict({**base, "mode": "park"})
    assert r.tolerance == DEFAULT_TOLERANCE and r.law is None and r.d is None
    with pytest.raises(ProtocolError, match="trajectory"):
        Reference.from_dict({**base, "mode": "point", "trajectory": {"kind": "trajectory"}})
    with pytest.raises(ProtocolError, match="trajectory.kind"):
        Reference.from_dict({**base, "mode": "path", "trajectory": {"kind": "park"}})
    with pytest.raises(ProtocolError, match="park.shrink"):
        Reference.from_dict({**base, "mode": "park", "park": {"shrink": 0.5}})
    with pytest.raises(ProtocolError, match="law.gains.g1"):
        Reference.from_dict({**base, "mode": "park", "law": {"name": "eq28", "gains": {"g1": "x"}}})


def test_law_gains_are_numbers_or_small_numeric_matrices():
    base = {"type": "reference", "goal_id": "g", "robot": "c", "t0": 1.0, "goal": [0, 0, 0], "mode": "park"}
    gains = {"Q": [[4, 0, 0], [0, 4, 0], [0, 0, 1]], "R": [1, 0.5], "v_r": 1}
    r = Reference.from_dict({**base, "law": {"name": "lq", "gains": gains}})
    assert r.law["gains"] == {"Q": [[4.0, 0.0, 0.0], [0.0, 4.0, 0.0], [0.0, 0.0, 1.0]], "R": [1.0, 0.5],
                              "v_r": 1.0}
    assert all(isinstance(x, float) for row in r.law["gains"]["Q"] for x in row)
    assert Reference.decode(r.encode()) == r
    bad = {
        "law.gains.Q[1]": {"Q": [[1, 0, 0], [0, 1], [0, 0, 1]]},  # ragged rows
        "law.gains.Q[0][2]": {"Q": [[1, 0, math.nan], [0, 1, 0], [0, 0, 1]]},
        "law.gains.R[1]": {"R": [1.0, math.inf]},
        "law.gains.Q[2][0]": {"Q": [[1, 0, 0], [0, 1, 0], [True, 0, 1]]},
        "law.gains.Q": {"Q": [[1]] * 4},  # more rows than any law's matrix
        "law.gains.R[0]": {"R": [[1, 2, 3, 4]]},
        "law.gains.k1": {"k1": []},
    }
    for field, g in bad.items():
        with pytest.raises(ProtocolError) as exc:
            Reference.from_dict({**base, "law": {"name": "lq", "gains": g}})
        assert exc.value.field == field, (field, str(exc.value))


def test_qos_choices_protect_references_and_status():
    for kind in ("reference", "status"):
        assert QOS[kind].reliability == "reliable" and QOS[kind].congestion_control == "block"
    for kind in ("pose", "cmd", "telemetry", "stats"):
        assert QOS[kind].congestion_control == "drop"
    assert QOS["cmd"].priority == "real_time"
    assert not QOS["cmd"].express and not QOS["pose"].express  # batched: affordable for large fleets


def test_dumps_writes_the_same_text_as_json_dumps_in_pieces():
    """wire.fields.dumps (what every payload is encoded with) writes exactly json.dumps's text, in pieces:
    long lists in slices, objects key by key; NaN and Inf still raise."""
    from wire.fields import DUMPS_CHUNK, dumps

    n = 3 * DUMPS_CHUNK + 7  # several slices, the last one short
    doc = {"kind": "trajectory", "samples": {"t": [i * 0.25 for i in range(n)],
                                             "x": [math.sin(i) for i in range(n)]},
           "segments": [{"kappa": 2.0, "profile": {"phases": [[0.1, 1e-12, -3]] * 5}}] * 3, "empty": [],
           "nested": [[], [[1, 2]], {"a": None, "b": True}], "tuple": (1.5, 2),
           "big": [[i, i] for i in range(n)], "unicode": "é", "n": n}
    for seps in ((",", ":"), (", ", ": ")):
        assert dumps(doc, seps) == json.dumps(doc, separators=seps, allow_nan=False)
    assert dumps([]) == "[]" and dumps({}) == "{}" and dumps(1.0) == "1.0"
    for bad in (math.nan, math.inf):
        with pytest.raises(ValueError):
            dumps({"samples": {"x": [0.0] * n + [bad]}})
