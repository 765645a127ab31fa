"""The reusable VDA 5050 layer (``wire.vda5050``): topics, the vendored schemas, the order checks the
schemas cannot make, the acceptance rules of an order against the one held, and that every message
builder's output is schema-valid for 2.0.0 and 2.1.0."""

from __future__ import annotations

import copy
import json

import pytest

from wire.vda5050 import messages as m
from wire.vda5050.orders import Held, OrderRefused, check_order, classify
from wire.vda5050.schemas import SCHEMA_DIR, SUPPORTED_VERSIONS, schema, validate
from wire.vda5050.topics import Topics, major_of

pytestmark = pytest.mark.unit


def order(n: int = 3, released: int | None = None, oid: str = "o1", uid: int = 0, s0: int = 0) -> dict:
    """A valid order of ``n`` nodes along +x, the first ``released`` of them released (all by default)."""
    released = n if released is None else released
    nodes = [
        {
            "nodeId": f"n{s0 // 2 + i}",
            "sequenceId": s0 + 2 * i,
            "released": i < released,
            "actions": [],
            "nodePosition": {"x": float(i), "y": 0.0, "mapId": "refcart"},
        }
        for i in range(n)
    ]
    edges = [
        {
            "edgeId": f"e{s0 // 2 + i}",
            "sequenceId": s0 + 2 * i + 1,
            "released": i + 1 < released,
            "startNodeId": nodes[i]["nodeId"],
            "endNodeId": nodes[i + 1]["nodeId"],
            "actions": [],
        }
        for i in range(n - 1)
    ]
    return {
        "headerId": 1,
        "timestamp": "2026-01-01T00:00:00.00Z",
        "version": "2.0.0",
        "manufacturer": "refcart",
        "serialNumber": "cart1",
        "orderId": oid,
        "orderUpdateId": uid,
        "nodes": nodes,
        "edges": edges,
    }


def test_topics():
    t = Topics("uagv", major_of("2.0.0"), "refcart", "cart1")
    assert t.topic("order") == "uagv/v2/refcart/cart1/order"
    assert t.leaf("uagv/v2/refcart/cart1/instantActions") == "instantActions"
    assert t.leaf("uagv/v2/refcart/cart2/order") is None
    assert t.leaf("uagv/v2/refcart/cart1/bogus") is None
    for bad in ("a/b", "a+", "#", ""):
        with pytest.raises(ValueError):
            Topics("uagv", "v2", "refcart", bad)
    with pytest.raises(ValueError):
        major_of("2.0")


@pytest.mark.parametrize("version", SUPPORTED_VERSIONS)
def test_every_schema_loads_and_a_valid_order_passes(version):
    for kind in ("order", "instantActions", "state", "visualization", "connection", "factsheet"):
        assert schema(kind, version)["type"] == "object"
    o = order()
    o["version"] = version
    assert validate("order", o, version) == []
    bad = copy.deepcopy(o)
    del bad["nodes"][1]["sequenceId"]  # positive control: the schema sees a missing field
    issues = validate("order", bad, version)
    assert issues and issues[0].path == "nodes.1", issues


def test_the_2_0_0_state_schema_is_mended_not_edited():
    raw = (SCHEMA_DIR / "2.0.0" / "state.schema").read_text()
    with pytest.raises(json.JSONDecodeError):  # the published file is not JSON (its trailing comma)
        json.loads(raw)
    assert "controlPoints" in json.dumps(schema("state", "2.0.0"))


def test_hostile_documents_give_a_bounded_answer():
    junk = {"nodes": [{"x": i} for i in range(5000)], "edges": "no"}
    issues = validate("order", junk, "2.0.0")
    assert 0 < len(issues) <= 10
    assert all(len(i.message) <= 200 for i in issues)


def test_a_sound_order_passes_the_code_checks():
    check_order(order())
    check_order(order(5, released=3))
    check_order(order(1))
    check_order(order(3, s0=8))


@pytest.mark.parametrize(
    "breakage, needle",
    [
        (lambda o: o["edges"].pop(), "need 2 edges"),
        (lambda o: o["nodes"][1].update(sequenceId=4), "expected 2"),
        (lambda o: o["edges"][0].update(sequenceId=3), "expected 1"),
        (lambda o: o["edges"][0].update(endNodeId="n2"), "must join"),
        (lambda o: o["nodes"][0].update(released=False), "first node"),
        (lambda o: (o["nodes"][1].update(released=False), o["edges"][0].update(released=False)), "horizon"),
        (lambda o: o["edges"][1].update(released=False), "edge e1 is not released"),
        (lambda o: [n.update(sequenceId=n["sequenceId"] + 1) for n in o["nodes"]], "even"),
    ],
)
def test_unsound_orders_are_validation_errors(breakage, needle):
    o = order()
    breakage(o)
    with pytest.raises(OrderRefused) as exc:
        check_order(o)
    assert exc.value.error.type == "validationError"
    assert needle in exc.value.error.description, exc.value.error.description
    assert ("orderId", "o1") in exc.value.error.references


def test_acceptance_rules():
    idle = Held()
    assert classify(order(), idle) == "new"
    running = Held("o1", 0, active=True, decision=("n2", 4), last=("n0", 0))
    assert classify(order(oid="o1", uid=0), running) == "duplicate"
    assert classify(order(3, oid="o1", uid=1, s0=4), running) == "update"  # stitches at n2
    with pytest.raises(OrderRefused) as exc:
        classify(order(3, oid="o1", uid=1, s0=2), running)  # starts at n1: not the decision point
    assert exc.value.error.type == "orderUpdateError"
    stale = Held("o1", 3, active=True, decision=("n2", 4))
    with pytest.raises(OrderRefused) as exc:
        classify(order(oid="o1", uid=2, s0=4), stale)
    assert exc.value.error.type == "orderUpdateError" and "older" in exc.value.error.description
    with pytest.raises(OrderRefused) as exc:
        classify(order(oid="o2"), running)
    assert "still active" in exc.value.error.description
    done = Held("o1", 0, active=False, decision=("n2", 4), last=("n2", 4))
    assert classify(order(oid="o2"), done) == "new"
    assert classify(order(2, oid="o1", uid=1, s0=4), done) == "update"


@pytest.mark.parametrize("version", SUPPORTED_VERSIONS)
def test_every_builder_is_schema_valid(version):
    h = m.Headers(version, "refcart", "cart1")
    spec_circle = m.VehicleSpec("refcart-sim", 1.0, 1.5, 1.5, 0.05, 0.2, radius=0.3)
    spec_rect = m.VehicleSpec(
        "refcart-sim", 1.0, 1.5, 1.5, 0.05, 0.2, length=0.6, width=0.4, center_offset=0.1
    )
    for spec in (spec_circle, spec_rect):
        fs = h.stamp("factsheet", m.factsheet(spec, version))
        assert validate("factsheet", fs, version) == []
    for s in m.ConnectionState:
        assert validate("connection", h.stamp("connection", m.connection(s)), version) == []
    st = m.state(
        order_id="o1",
        order_update_id=2,
        last_node_id="n1",
        last_node_sequence_id=2,
        node_states=[
            {
                "nodeId": "n2",
                "sequenceId": 4,
                "released": True,
                "nodePosition": {"x": 1.0, "y": 2.0, "mapId": "refcart"},
            }
        ],
        edge_states=[{"edgeId": "e1", "sequenceId": 3, "released": True}],
        driving=True,
        paused=False,
        new_base_request=False,
        distance_since_last_node=0.4,
        position=(1.0, 2.0, 0.5),
        map_id="refcart",
        position_initialized=True,
        velocity=(0.3, 0.1),
        battery_charge=97.5,
        charging=False,
        action_states=[m.action_state("a1", m.ActionStatus.FAILED, "startPause", "x", "no")],
        errors=[{"errorType": "validationError", "errorLevel": "WARNING"}],
        info=[m.information("refcartGoal", "waiting: TRAFFIC", references=(("goalId", "g1"),))],
    )
    assert validate("state", h.stamp("state", st), version) == []
    bad = dict(st, driving="yes")  # positive control
    assert validate("state", h.stamp("state", bad), version)
    vis = m.visualization((1.0, 2.0, 0.5), "refcart", True, (0.3, 0.1))
    assert validate("visualization", h.stamp("visualization", vis), version) == []


def test_headers_count_per_topic_and_stamp_utc():
    h = m.Headers("2.0.0", "refcart", "cart1")
    a, b, c = h.stamp("state", {}), h.stamp("state", {}), h.stamp("connection", {})
    assert (a["headerId"], b["headerId"], c["headerId"]) == (0, 1, 0)
    assert a["timestamp"].endswith("Z") and len(a["timestamp"]) == len("2026-01-01T00:00:00.000Z")
    assert m.iso_now(0.0) == "1970-01-01T00:00:00.000Z"
