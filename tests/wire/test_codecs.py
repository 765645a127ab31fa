"""wire.codecs, the tracker's hot-path codecs, held equal to the dataclass codecs and the JSON Schemas."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wire import codecs
from wire.errors import ProtocolError
from wire.payloads import Cancel, Cmd, Pose, Reference, Telemetry
from wire.schema import EXAMPLES_DIR, validate_schema
from wire.states import GoalState

pytestmark = pytest.mark.unit

finite = st.floats(allow_nan=False, allow_infinity=False)
number = st.one_of(finite, st.integers(-(2**62), 2**62))
goal_ids = st.one_of(st.none(), st.text(min_size=1, max_size=20))
triple = st.lists(finite, min_size=3, max_size=3)
progress = st.fixed_dictionaries({"fraction": st.floats(0, 1), "distance_left": st.floats(0, 1e6),
                                  "time_left": st.one_of(st.none(), st.floats(0, 1e6))})
EXAMPLES = {name: json.loads((EXAMPLES_DIR / f"{name}.valid.json").read_text())
            for name in ("pose", "cmd", "telemetry")}
INVALID = [c["payload"] for c in json.loads((EXAMPLES_DIR / "invalid.json").read_text())
           if c["schema"] == "pose"]


def as_tuple(pose: Pose) -> tuple[float, ...]:
    return (pose.t, pose.x, pose.y, pose.theta, pose.v, pose.omega)


# -------------------------------------------------------------------------------------------- pose
@pytest.mark.parametrize("payload", EXAMPLES["pose"])
def test_pose_examples_decode_as_the_dataclass_does(payload):
    raw = json.dumps(payload).encode()
    got = codecs.decode_pose(raw)
    assert got == as_tuple(Pose.decode(raw)) and all(type(v) is float for v in got)


@settings(max_examples=300, deadline=None)
@given(st.fixed_dictionaries({"t": number, "x": number, "y": number, "theta": number},
                             optional={"v": number, "omega": number, "extra": st.text()}))
def test_pose_round_trip_equals_the_dataclass_and_the_schema_agrees(d):
    raw = json.dumps(d).encode()
    validate_schema("pose", d)
    got = codecs.decode_pose(raw)
    assert got == as_tuple(Pose.decode(raw))
    assert codecs.decode_pose(Pose(*got).encode()) == got  # and back through the dataclass encoder


@pytest.mark.parametrize("payload", INVALID)
def test_invalid_pose_examples_are_refused_like_the_dataclass(payload):
    raw = json.dumps(payload).encode()
    with pytest.raises(ProtocolError) as fast:
        codecs.decode_pose(raw)
    with pytest.raises(ProtocolError) as slow:
        Pose.decode(raw)
    assert fast.value.field == slow.value.field


@pytest.mark.parametrize(("raw", "field"), [
    (b'{"t": 1, "x": NaN, "y": 0, "theta": 0}', ""),  # NaN is not JSON: malformed, no field
    (b'{"t": 1, "x": 1e999, "y": 0, "theta": 0}', "x"),
    (b'{"t": true, "x": 0, "y": 0, "theta": 0}', "t"),
    (b'{"t": 1, "x": "0", "y": 0, "theta": 0}', "x"),
    (b'{"t": 1, "x": 0, "y": 0, "theta": 0, "v": null}', "v"),  # the schema's side (see the module)
    (b'{"t": 1, "x": 0, "y": 0}', "theta"),
    (b'{"t": 1, "x": ' + b"9" * 400 + b', "y": 0, "theta": 0}', "x"),  # too large for a float
    (b"[1, 2]", ""),
    (b"\xff{", ""),
    (b"{", ""),
    (b"[" * 100_000 + b"]" * 100_000, ""),  # over the size cap: refused unread
    (b"[" * 1000 + b"]" * 1000, ""),  # nested, under the cap
    (b'{"t": 1, "x": 0, "y": 0, "theta": 0, "e": ' + b"[" * 1500 + b"]" * 1500 + b"}", ""),  # deep extra
])
def test_bad_poses_raise_protocol_error_naming_the_field(raw, field):
    with pytest.raises(ProtocolError) as exc:
        codecs.decode_pose(raw)
    assert exc.value.field == field


# --------------------------------------------------------------------------------------------- cmd
@settings(max_examples=300, deadline=None)
@given(finite, st.integers(0, 2**62), goal_ids, finite, finite, finite, finite)
def test_cmd_encoding_is_byte_equal_to_the_dataclass(t, seq, goal_id, v, w, q_r, q_l):
    enc = codecs.CmdEncoder("tracker-1")
    raw = enc.encode(t, seq, goal_id, v, w, q_r, q_l)
    want = Cmd(t=t, seq=seq, tracker="tracker-1", goal_id=goal_id, v=v, omega=w, wheel_right=q_r,
                 wheel_left=q_l)
    assert raw == want.encode()
    assert Cmd.decode(raw) == want
    validate_schema("cmd", json.loads(raw))


@pytest.mark.parametrize("payload", EXAMPLES["cmd"])
def test_cmd_examples_encode_back_to_themselves(payload):
    enc = codecs.CmdEncoder(payload["tracker"])
    raw = enc.encode(payload["t"], payload["seq"], payload["goal_id"], payload["v"], payload["omega"],
                     payload["wheel_right"], payload["wheel_left"], payload.get("epoch"))
    assert Cmd.decode(raw) == Cmd.from_dict(payload)


def test_cmd_batch_encoding_and_refusals():
    enc = codecs.CmdEncoder("t")
    gids = [codecs.goal_id_json("a"), codecs.goal_id_json(None)]
    out = enc.encode_many(5.0, np.array([3, 4]), gids, np.array([0.1, 0.0]), [0.2, 0.0], [1.0, 0.0],
                          [2.0, 0.0])
    decoded = [Cmd.decode(b) for b in out]
    assert [c.goal_id for c in decoded] == ["a", None] and [c.seq for c in decoded] == [3, 4]
    assert enc.encode_many(5.0, [], [], [], [], [], []) == []
    for bad in ({"v": [math.nan]}, {"omega": [math.inf]}, {"wheel_left": [-math.inf]}, {"t": math.nan},
                {"seq": [-1]}):
        kw = {"t": 5.0, "seq": [1], "goal_json": ["null"], "v": [0.0], "omega": [0.0], "wheel_right": [0.0],
              "wheel_left": [0.0], **bad}
        with pytest.raises(ProtocolError, match=next(iter(bad))):
            enc.encode_many(**kw)


def test_a_command_of_the_tracker_decodes_through_the_dataclass_and_the_schema():
    from tracker.core import TrackerCore
    from tracker.params import TrackerParams
    from tracker.payloads import command_payloads

    t0 = 1_000_000.0
    core = TrackerCore(TrackerParams(tracker_id="t-codec"))
    core.set_pose("c1", t0, 0.0, 0.0, 0.0, 0.0, 0.0)
    core.set_pose("c2", t0, 0.0, 1.0, 0.0, 0.0, 0.0)
    core.submit("c1", Reference(goal_id="g-1", robot="c1", mode="point", t0=t0, goal=(1.0, 1.0, 0.0)))
    core.submit("c2", Reference(goal_id="g-2", robot="c2", mode="park", t0=t0, goal=(0.5, 1.0, 0.0)))
    enc = codecs.CmdEncoder("t-codec")
    core.tick(t0)
    seen = []
    for k, ids in ((1, ["g-1", "g-2"]), (2, ["g-1", None])):  # tick 2: c2 stopping, no goal id
        if k == 2:
            core.submit("c2", Cancel(goal_id=None, t=t0))
        now = t0 + 0.02 * k
        send, _ = core.tick(now)
        payloads = command_payloads(core, send, now, enc)
        for raw in payloads:
            validate_schema("cmd", json.loads(raw))
        cmds = [Cmd.decode(raw) for raw in payloads]
        assert [c.goal_id for c in cmds] == ids and {c.tracker for c in cmds} == {"t-codec"}
        assert [c.t for c in cmds] == [now, now] and [c.seq for c in cmds] == [k + 1, k + 1]
        seen.append(cmds)
    assert seen[-1][0].v > 0.0  # a real command: the point law drives c1 towards its goal


# --------------------------------------------------------------------------------------- telemetry
@settings(max_examples=200, deadline=None)
@given(finite, goal_ids, st.sampled_from(sorted(s.value for s in GoalState)), triple,
       st.one_of(st.none(), triple), st.lists(finite, min_size=2, max_size=2), st.one_of(st.none(), progress))
def test_telemetry_encoding_equals_the_dataclass(t, goal_id, state, pose, ref, cmd, progress):
    raw = codecs.encode_telemetry(t, "cart-1", "tracker-1", goal_id, state, pose, ref, ref, cmd, progress)
    want = Telemetry(t=t, robot="cart-1", tracker="tracker-1", goal_id=goal_id, state=state,
                       pose=tuple(pose), reference=None if ref is None else tuple(ref),
                       error=None if ref is None else tuple(ref), cmd=tuple(cmd), progress=progress)
    assert json.loads(raw) == json.loads(want.encode())  # the same JSON values (msgspec's float format)
    assert Telemetry.decode(raw) == want
    validate_schema("telemetry", json.loads(raw))


def test_telemetry_of_the_tracker_decodes_and_non_finite_is_refused():
    from tracker.core import TrackerCore
    from tracker.params import TrackerParams
    from tracker.payloads import telemetry_payload

    t0 = 1_000_000.0
    core = TrackerCore(TrackerParams(tracker_id="t-codec"))
    core.set_pose("c1", t0, 0.0, 0.0, 0.0, 0.0, 0.0)
    core.set_pose("c2", t0, 5.0, 5.0, 0.0, 0.0, 0.0)
    core.submit("c1", Reference(goal_id="g-1", robot="c1", mode="point", t0=t0, goal=(1.0, 1.0, 0.5)))
    core.tick(t0)
    core.tick(t0 + 0.02)
    busy = Telemetry.decode(telemetry_payload(core, core.index["c1"], t0 + 0.02, "t-codec"))
    idle = Telemetry.decode(telemetry_payload(core, core.index["c2"], t0 + 0.02, "t-codec"))
    assert (busy.goal_id, busy.state, busy.reference[2], busy.error[2]) == ("g-1", "executing", 0.5, 0.0)
    assert busy.progress is not None and 0.0 <= busy.progress["fraction"] <= 1.0
    assert (idle.goal_id, idle.state, idle.reference, idle.progress) == (None, "idle", None, None)
    with pytest.raises(ProtocolError, match="non-finite"):
        codecs.encode_telemetry(0.0, "c", "t", None, "idle", [0.0, math.nan, 0.0], None, None, [0.0, 0.0],
                                None)


@pytest.mark.parametrize("where", ["t", "reference", "error", "cmd", "progress"])
def test_telemetry_refuses_a_non_finite_number_anywhere(where):
    args = {"t": 1.0, "reference": [0.0, 0.0, 0.0], "error": [0.0, 0.0, 0.0], "cmd": [0.0, 0.0],
            "progress": {"fraction": 0.5, "distance_left": 1.0, "time_left": None}}
    codecs.encode_telemetry(args["t"], "c", "t", "g", "executing", [0.0, 0.0, 0.0], args["reference"],
                            args["error"], args["cmd"], args["progress"])  # positive control: encodes
    if where == "t":
        args["t"] = math.inf
    elif where == "progress":
        args["progress"] = {**args["progress"], "distance_left": math.nan}
    else:
        args[where] = [*args[where][:-1], math.nan]
    with pytest.raises(ProtocolError):
        codecs.encode_telemetry(args["t"], "c", "t", "g", "executing", [0.0, 0.0, 0.0], args["reference"],
                                args["error"], args["cmd"], args["progress"])
