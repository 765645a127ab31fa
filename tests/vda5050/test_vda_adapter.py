"""``refcart vda5050`` against a real mosquitto (started by the test on a free loopback port) and a real
``refcart up --carts 2``, with a paho client as the master.

One module-scoped stack; the tests run in order on cart1 (cart2 stands at (0, 1)): an order with base and
horizon stops at the decision point; an update through the stitching node then drives on; an update
sent while driving; a cancel mid-motion; cancelOrder while idle; the refusals; a flood of hostile
messages; the last will after SIGKILL and OFFLINE after a clean stop.  Every message the adapter sends
is checked against the official schema.  Figures go to ``tests/artifacts/vda5050/adapter/figures.json``.
"""

from __future__ import annotations

import json
import math
import signal
import time

import numpy as np
import pytest
import vdamsg as vda

from harness import ARTIFACTS as ALL_ARTIFACTS
from harness import Procs, wait_until
from harness.mqtt import Peer, start_mosquitto
from harness.up import running_up
from wire.vda5050.schemas import validate

pytestmark = pytest.mark.system

ARTIFACTS = ALL_ARTIFACTS / "vda5050" / "adapter"
TOKEN = "vda5050-adapter-test-token-7c1e"
UP_TIMEOUT = 120.0  # [s] on two shared cores
DRIVE_TIMEOUT = 120.0  # [s] a 2 m order (about 8 s unloaded)
ANSWER_TIMEOUT = 30.0  # [s] the adapter answers a message (a state with the verdict)
STANDING = 0.02  # [m/s]
HOPS = 15  # [-] short orders timed from receipt to the first command
PREFIX = "uagv/v2/refcart/cart1/"
FIGURES: dict = {}


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    tmp = tmp_path_factory.mktemp("vda")
    with Procs(ARTIFACTS) as procs:
        _, port = start_mosquitto(procs, tmp)
        with running_up(procs, tmp, TOKEN, ["--carts", "2"], ("pose",), UP_TIMEOUT) as up:
            up.wait_online(2, UP_TIMEOUT)
            argv = [
                "vda5050",
                "--broker",
                f"mqtt://127.0.0.1:{port}",
                "--robot",
                "cart1",
                "--robot",
                "cart2",
                "--url",
                str(up.http.base_url),
                "--state-period",
                "0.5",
            ]
            adapter = procs.refcart("vda5050", *argv, env={"REFCART_TOKEN": TOKEN})
            peer = Peer(port)
            try:
                peer.wait_for(
                    "state",
                    lambda b: b["serialNumber"] == "cart1" and "agvPosition" in b,
                    UP_TIMEOUT,
                    "cart1's first state",
                )
                yield {"procs": procs, "up": up, "peer": peer, "port": port, "adapter": adapter, "argv": argv}
            finally:
                peer.close()
                (ARTIFACTS / "figures.json").write_text(json.dumps(FIGURES, indent=2))


def send(stack, leaf: str, message) -> float:
    t = time.time()
    stack["peer"].publish(PREFIX + leaf, message)
    return t


def state(stack, pred, since: float, timeout: float = ANSWER_TIMEOUT, what: str = "a state"):
    return (
        stack["peer"]
        .wait_for("state", lambda b: b["serialNumber"] == "cart1" and pred(b), timeout, what, since=since)
        .body
    )


def pose(stack) -> dict:
    return stack["up"].http.get("/v1/robots/cart1").json()["pose"]


def track(stack, t_from: float, t_to: float) -> np.ndarray:
    """cart1's recorded poses (t, x, y, v) between two UNIX times, over Zenoh."""
    rows = sorted(
        (float(s.data["t"]), float(s.data["x"]), float(s.data["y"]), float(s.data.get("v", 0.0)))
        for s in stack["up"].recorders["pose"].samples
        if s.key.split("/")[-2] == "cart1" and "x" in s.data and t_from <= s.data["t"] <= t_to
    )
    return np.array(rows)


def errors_of(body, kind: str) -> list:
    return [e for e in body["errors"] if e["errorType"] == kind]


def idle(b) -> bool:
    return not b["nodeStates"] and not b["driving"]


def test_connection_factsheet_retained_and_every_message_schema_valid(stack):
    late = Peer(stack["port"], ("uagv/v2/refcart/+/connection", "uagv/v2/refcart/+/factsheet"))
    try:
        conn = late.wait_for(
            "connection", lambda b: b["serialNumber"] == "cart1", 30.0, "retained connection"
        )
        assert conn.retain and conn.body["connectionState"] == "ONLINE"
        fs = late.wait_for("factsheet", lambda b: b["serialNumber"] == "cart2", 30.0, "retained factsheet")
        assert fs.retain
        assert fs.body["typeSpecification"]["agvKinematic"] == "DIFF"
        assert fs.body["physicalParameters"]["speedMax"] > 0
        assert validate("factsheet", fs.body, "2.0.0") == []
    finally:
        late.close()
    peer = stack["peer"]
    wait_until(lambda: len(peer.messages("visualization")) >= 2, 30.0, message="visualization messages")
    checked = 0
    for leaf in ("state", "connection", "factsheet", "visualization"):
        for s in peer.messages(leaf):
            assert validate(leaf, s.body, "2.0.0") == [], (leaf, s.body)
            checked += 1
    assert checked >= 6
    bad = dict(peer.messages("state")[-1].body, orderUpdateId="x")  # positive control
    assert validate("state", bad, "2.0.0")


def test_an_order_stops_at_its_decision_point_and_reports_its_horizon(stack):
    http = stack["up"].http
    p = pose(stack)
    assert math.hypot(p["x"], p["y"]) < 0.1, p  # cart1 starts at (0, 0)
    pts = [(p["x"], p["y"]), (1.0, 0.0), (2.0, 0.0), (3.0, 0.0)]
    t0 = send(stack, "order", vda.order("cart1", "o1", 0, pts, released=3, max_speed=0.4))
    first = state(stack, lambda b: b["orderId"] == "o1", t0, what="o1 accepted")
    assert [n["nodeId"] for n in first["nodeStates"]] == ["n2", "n4", "n6"]
    assert [n["released"] for n in first["nodeStates"]] == [True, True, False]
    assert [e["released"] for e in first["edgeStates"]] == [True, True, False]
    done = state(
        stack,
        lambda b: b["lastNodeId"] == "n4" and not b["driving"],
        t0,
        DRIVE_TIMEOUT,
        "o1 at its decision point",
    )
    assert [n["nodeId"] for n in done["nodeStates"]] == ["n6"]  # the horizon, reported, not driven
    assert done["newBaseRequest"] is True
    assert done["errors"] == []
    t1 = time.time()
    # the goal log: one path goal through (1, 0) to (2, 0), its legs capped by the edges, succeeded
    goals = http.get("/v1/goals", params={"robot": "cart1", "limit": 5}).json()["items"]
    g = goals[0]
    assert g["state"] == "succeeded", g
    assert g["pose"][:2] == pytest.approx([2.0, 0.0], abs=1e-6)
    assert g["trajectory"]["leg_v_max"] == pytest.approx([0.4, 0.4])  # each edge's maxSpeed caps its leg
    FIGURES.setdefault("order_to_first_command", []).append(g["started_at"] - t0)
    # it stands at the decision point: stays there (no creep toward the horizon node at x = 3)
    tr = track(stack, t0, t1)
    assert tr.shape[0] > 50, tr.shape
    assert tr[:, 1].max() < 2.1, tr[:, 1].max()
    assert abs(tr[-1, 1] - 2.0) < 0.05, tr[-1]
    # the state rate while driving (at least 1 Hz): states of cart1 between its first motion and its stop
    moving = tr[np.abs(tr[:, 3]) > 0.05]
    ta, tb = float(moving[0, 0]), float(moving[-1, 0])
    states = [
        s for s in stack["peer"].messages("state") if s.body["serialNumber"] == "cart1" and ta <= s.t <= tb
    ]
    gaps = np.diff([s.t for s in states])
    FIGURES["state_rate_driving_hz"] = len(states) / (tb - ta)
    FIGURES["state_gap_driving_max_s"] = float(gaps.max())
    assert gaps.max() < 1.0, gaps.max()
    FIGURES["decision_point_stop_min_speed"] = float(np.abs(tr[tr[:, 1] > 1.9][:, 3]).min())


def test_an_update_through_the_stitching_node_drives_on(stack):
    # the cart stands at n4 (2, 0), the decision point of o1: the update starts there
    pts = [(2.0, 0.0), (3.0, 0.0), (4.0, 0.0)]
    stale_start = vda.order("cart1", "o1", 1, [(3.0, 0.0), (4.0, 0.0)], s0=6)  # control: not the stitch
    t0 = send(stack, "order", stale_start)
    refused = state(stack, lambda b: errors_of(b, "orderUpdateError"), t0, what="no stitching node: refused")
    assert refused["orderUpdateId"] == 0 and refused["lastNodeId"] == "n4"
    t0 = send(stack, "order", vda.order("cart1", "o1", 1, pts, s0=4))
    done = state(
        stack,
        lambda b: b["orderUpdateId"] == 1 and b["lastNodeId"] == "n8" and idle(b),
        t0,
        DRIVE_TIMEOUT,
        "o1 update 1 done",
    )
    assert done["errors"] == [] and done["nodeStates"] == [] and done["edgeStates"] == []
    p = pose(stack)
    assert math.hypot(p["x"] - 4.0, p["y"]) < 0.1, p


def test_an_update_while_driving_extends_the_order(stack):
    p = pose(stack)
    pts = [(p["x"], p["y"]), (5.0, 0.0), (6.0, 0.0), (7.0, 0.0)]
    t0 = send(stack, "order", vda.order("cart1", "o2", 0, pts, released=3))
    state(stack, lambda b: b["orderId"] == "o2" and b["driving"], t0, DRIVE_TIMEOUT, "o2 driving")
    wait_until(lambda: pose(stack)["x"] > 4.6, DRIVE_TIMEOUT, 0.05, "cart1 past x = 4.6")
    update = vda.order("cart1", "o2", 1, [(6.0, 0.0), (7.0, 0.0), (8.0, 0.0)], s0=4)
    t1 = send(stack, "order", update)
    up1 = state(stack, lambda b: b["orderUpdateId"] == 1, t1, what="o2 update 1 accepted")
    assert up1["errors"] == [], up1["errors"]
    done = state(
        stack,
        lambda b: b["orderUpdateId"] == 1 and b["lastNodeId"] == "n8" and idle(b),
        t1,
        DRIVE_TIMEOUT,
        "o2 done at (8, 0)",
    )
    assert done["nodeStates"] == []
    tr = track(stack, t1, time.time())
    near = tr[(tr[:, 1] > 5.7) & (tr[:, 1] < 6.3)]
    assert near.shape[0] > 5
    after = tr[(tr[:, 0] > t1) & (tr[:, 1] < 7.5)]
    FIGURES["update_while_driving_min_speed_at_stitch"] = float(np.abs(near[:, 3]).min())
    FIGURES["update_while_driving_min_speed_after_update"] = float(np.abs(after[:, 3]).min())
    # the first goal, to the old decision point (6, 0), was preempted by the update's: not driven to its end
    log = stack["up"].http.get("/v1/goals", params={"robot": "cart1", "limit": 2}).json()["items"]
    assert [g["state"] for g in log] == ["succeeded", "preempted"], [(g["state"], g["pose"]) for g in log]
    assert log[1]["pose"][:2] == pytest.approx([6.0, 0.0], abs=1e-6)
    p = pose(stack)
    assert math.hypot(p["x"] - 8.0, p["y"]) < 0.1, p


def test_cancel_order_mid_motion_stops_the_cart(stack):
    http = stack["up"].http
    p = pose(stack)
    pts = [(p["x"], p["y"]), (9.0, 0.0), (10.0, 0.0), (11.0, 0.0)]
    t0 = send(stack, "order", vda.order("cart1", "o3", 0, pts))
    state(stack, lambda b: b["orderId"] == "o3" and b["driving"], t0, DRIVE_TIMEOUT, "o3 driving")
    wait_until(lambda: pose(stack)["x"] > 8.5, DRIVE_TIMEOUT, 0.05, "cart1 past x = 8.5")
    t1 = send(stack, "instantActions", vda.instant("cart1", ("c1", "cancelOrder")))
    running = state(
        stack, lambda b: any(a["actionId"] == "c1" for a in b["actionStates"]), t1, what="cancelOrder seen"
    )
    assert running["orderId"] == "o3"
    done = state(
        stack,
        lambda b: any(a["actionId"] == "c1" and a["actionStatus"] == "FINISHED" for a in b["actionStates"]),
        t1,
        DRIVE_TIMEOUT,
        "cancelOrder FINISHED",
    )
    assert not done["driving"] and done["orderId"] == "o3"
    assert done["nodeStates"] == [] and done["edgeStates"] == []  # cleared once it stands
    g = http.get("/v1/goals", params={"robot": "cart1", "limit": 1}).json()["items"][0]
    assert g["state"] == "canceled", g
    x = pose(stack)["x"]
    assert 8.5 < x < 10.9, x  # stopped on the way, short of the order's end


def test_cancel_order_while_idle_fails_with_no_order_to_cancel(stack):
    t0 = send(stack, "instantActions", vda.instant("cart1", ("c2", "cancelOrder")))
    b = state(stack, lambda b: any(a["actionId"] == "c2" for a in b["actionStates"]), t0)
    (a,) = [a for a in b["actionStates"] if a["actionId"] == "c2"]
    assert a["actionStatus"] == "FAILED"
    (e,) = errors_of(b, "noOrderToCancel")
    assert e["errorLevel"] == "WARNING"
    assert {"referenceKey": "actionId", "referenceValue": "c2"} in e["errorReferences"]


def test_order_to_first_command_latency(stack):
    """Short orders back and forth (0.4 m, the last node's heading 0, so the cart reverses on the way
    back): order published -> the goal's reference t0 (the tracker's first command), p50 and p99."""
    http = stack["up"].http
    lat = []
    for k in range(HOPS):
        p = pose(stack)
        dx = 0.4 if k % 2 == 0 else -0.4
        o = vda.order("cart1", f"hop{k}", 0, [(p["x"], p["y"]), (p["x"] + dx, 0.0)], theta_last=0.0)
        o["nodes"][-1]["nodePosition"]["allowedDeviationXY"] = 0.05
        t0 = send(stack, "order", o)
        state(
            stack,
            lambda b, k=k: b["orderId"] == f"hop{k}" and b["lastNodeId"] == "n2" and idle(b),
            t0,
            DRIVE_TIMEOUT,
            f"hop {k} done",
        )
        g = http.get("/v1/goals", params={"robot": "cart1", "limit": 1}).json()["items"][0]
        assert g["state"] == "succeeded" and g["created_at"] >= t0 - 1.0, g
        lat.append(g["started_at"] - t0)
    lat.sort()
    FIGURES["order_to_first_command_samples"] = lat
    FIGURES["order_to_first_command_p50"] = float(np.percentile(lat, 50))
    FIGURES["order_to_first_command_p99"] = float(np.percentile(lat, 99))
    assert all(x > 0 for x in lat), lat


def _verdict(stack, leaf, message, kind: str, what: str, since_errors: int | None = None):
    """Send a hostile or refused message; the next state carries an error ``kind`` naming it."""
    t0 = send(stack, leaf, message)
    return state(stack, lambda b: len(errors_of(b, kind)) > (since_errors or 0), t0, what=what)


def test_refusals_each_with_the_spec_error_and_nothing_applied(stack):
    p = pose(stack)
    here = (p["x"], p["y"])
    # a held order with a horizon only: active, nothing to drive
    t0 = send(stack, "order", vda.order("cart1", "h1", 0, [here, (here[0] + 1.0, 0.0)], released=1))
    held = state(stack, lambda b: b["orderId"] == "h1", t0, what="h1 held")
    assert held["errors"] == [] and [n["released"] for n in held["nodeStates"]] == [False]
    t0 = send(stack, "order", vda.order("cart1", "h1", 2, [here, (here[0] + 1.0, 0.0)], released=1))
    state(stack, lambda b: b["orderUpdateId"] == 2, t0, what="h1 update 2 (stitching at n0)")
    cases = [
        ("order", vda.order("cart1", "h1", 1, [here], released=1), "orderUpdateError", "stale update"),
        ("order", vda.order("cart1", "h9", 0, [here]), "orderUpdateError", "a new order while one is held"),
        ("order", vda.order("cart1", "h1", 3, [here], version="2.1.0"), "validationError", "wrong version"),
        ("order", b"{not json", "validationError", "malformed JSON"),
        ("order", b"[" * 100000 + b"]" * 100000, "validationError", "deeply nested JSON"),
        ("order", b'{"a": "' + b"x" * (1 << 20) + b'"}', "validationError", "a 1 MB payload"),
        ("order", {"orderId": "h1"}, "validationError", "schema"),
        ("instantActions", vda.instant("cart1", ("p1", "liftUp")), "unsupportedActionError", "unknown"),
    ]
    for leaf, message, kind, what in cases:
        before = len(errors_of(stack["peer"].messages("state")[-1].body, kind))
        b = _verdict(stack, leaf, message, kind, what, before)
        assert b["orderId"] == "h1" and b["orderUpdateId"] == 2, (what, b["orderId"], b["orderUpdateId"])
        assert stack["adapter"].alive(), what
    # a duplicate is ignored (6.6.4.3), said in information
    t0 = send(stack, "order", vda.order("cart1", "h1", 2, [here, (here[0] + 1.0, 0.0)], released=1))
    b = state(stack, lambda b: any(i["infoType"] == "duplicateOrderIgnored" for i in b["information"]), t0)
    assert b["orderUpdateId"] == 2
    t0 = send(stack, "instantActions", vda.instant("cart1", ("c3", "cancelOrder")))
    state(
        stack,
        lambda b: any(a["actionId"] == "c3" and a["actionStatus"] == "FINISHED" for a in b["actionStates"]),
        t0,
        what="h1 canceled",
    )
    # new orders refused for where they start and what they use
    far = vda.order("cart1", "f1", 0, [(here[0] + 5.0, 0.0), (here[0] + 6.0, 0.0)])
    b = _verdict(stack, "order", far, "noRouteError", "first node out of range")
    assert b["orderId"] == "h1"
    other_map = vda.order("cart1", "f2", 0, [here, (here[0] + 1.0, 0.0)])
    for n in other_map["nodes"]:
        n["nodePosition"]["mapId"] = "elsewhere"
    b = _verdict(stack, "order", other_map, "orderError", "an unknown mapId")
    assert any(
        r["referenceValue"] == "elsewhere"
        for e in errors_of(b, "orderError")
        for r in e.get("errorReferences", [])
    )
    curve = vda.order("cart1", "f3", 0, [here, (here[0] + 1.0, 0.0)])
    curve["edges"][0]["trajectory"] = {
        "degree": 1,
        "knotVector": [0, 0, 1, 1],
        "controlPoints": [{"x": here[0], "y": 0.0}, {"x": here[0] + 1, "y": 0.0}],
    }
    before = len(errors_of(b, "orderError"))
    _verdict(stack, "order", curve, "orderError", "an edge trajectory", before)
    unsound = vda.order("cart1", "f4", 0, [here, (here[0] + 1.0, 0.0)])
    unsound["edges"][0]["sequenceId"] = 3
    before = len(errors_of(stack["peer"].messages("state")[-1].body, "validationError"))
    _verdict(stack, "order", unsound, "validationError", "a sequenceId gap", before)
    # positive control: a sound order is still taken, and clears the warnings
    t0 = send(stack, "order", vda.order("cart1", "f5", 0, [here]))
    b = state(stack, lambda b: b["orderId"] == "f5", t0, what="a sound order after the refusals")
    assert b["errors"] == [] and b["nodeStates"] == []


def test_a_flood_of_hostile_messages_neither_kills_nor_bloats_the_adapter(stack):
    pid = stack["adapter"].pid

    def rss() -> int:  # [kB]
        with open(f"/proc/{pid}/status") as f:
            return next(int(line.split()[1]) for line in f if line.startswith("VmRSS"))

    junk = b'{"a": "' + b"x" * 200_000 + b'"}'
    for _ in range(3):  # warm-up
        stack["peer"].publish(PREFIX + "order", junk)
    base = rss()
    for i in range(300):
        stack["peer"].publish(PREFIX + ("order" if i % 2 else "instantActions"), junk, qos=0)
    t0 = send(stack, "instantActions", vda.instant("cart1", ("s1", "stateRequest")))
    state(
        stack,
        lambda b: any(a["actionId"] == "s1" and a["actionStatus"] == "FINISHED" for a in b["actionStates"]),
        t0,
        what="stateRequest answered after the flood",
    )
    grown = rss() - base
    FIGURES["flood_rss_growth_kb"] = grown
    assert stack["adapter"].alive()
    assert grown < 64_000, grown  # bounded: the inbox keeps at most 8 MiB


def test_last_will_after_sigkill_and_offline_after_a_clean_stop(stack):
    procs, adapter = stack["procs"], stack["adapter"]
    adapter.signal(signal.SIGKILL)
    adapter.wait(30.0)
    peer = stack["peer"]
    t0 = time.time()
    # the broker sends the will after 1.5 keep-alives (15 s) at most, retained
    late_wait = 60.0
    wait_until(
        lambda: any(
            s.body["connectionState"] == "CONNECTIONBROKEN"
            for s in peer.messages("connection")
            if s.t >= t0 - 1 and s.body["serialNumber"] == "cart1"
        ),
        late_wait,
        message="the last will",
    )
    late = Peer(stack["port"], ("uagv/v2/refcart/cart1/connection",))
    try:
        s = late.wait_for("connection", lambda b: True, 30.0, "retained connection")
        assert s.retain and s.body["connectionState"] == "CONNECTIONBROKEN"
    finally:
        late.close()
    again = procs.refcart("vda5050", *stack["argv"], env={"REFCART_TOKEN": TOKEN})
    t1 = time.time()
    peer.wait_for(
        "connection",
        lambda b: b["serialNumber"] == "cart1" and b["connectionState"] == "ONLINE",
        60.0,
        "ONLINE again",
        since=t1,
    )
    again.stop(signal.SIGTERM)
    peer.wait_for(
        "connection",
        lambda b: b["serialNumber"] == "cart1" and b["connectionState"] == "OFFLINE",
        30.0,
        "OFFLINE on a clean stop",
        since=t1,
    )
    late = Peer(stack["port"], ("uagv/v2/refcart/cart1/connection",))
    try:
        s = late.wait_for("connection", lambda b: True, 30.0, "retained connection")
        assert s.retain and s.body["connectionState"] == "OFFLINE"
    finally:
        late.close()
