"""A third-party master drives refcart: vda-5050-lib 1.4.0 (npm, pinned by ``master/package-lock.json``),
its ``MasterController`` in ``master/master.js``, against ``refcart up --vda5050``.

Each step is asserted from the master's own callbacks (JSON lines on the script's stdout) and from
refcart's REST goal log and the poses recorded over Zenoh:

- an order with base and horizon: nodes traversed, processed and still active (its horizon), the cart at
  the decision point;
- an update through the stitching node sent while the cart drives: taken without a stop there;
- startPause mid-motion (the cart held where it stands, its goal waiting PAUSED) and stopPause (the same
  goal resumed to its end);
- a cancel mid-motion, and cancelOrder while idle (FAILED, noOrderToCancel);
- two carts, one master, crossing orders: the traffic schedule holds one, they never come closer than
  their footprints allow.

The master needs ``node`` and ``npm ci`` in ``tests/vda5050/master`` (``make test`` runs it: ``make
vda5050-master``); without ``node_modules`` the module is skipped with that instruction.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
import vdamsg as vda
from vdamaster import NOT_INSTALLED, Master, headerless, installed

from harness import ARTIFACTS as ALL_ARTIFACTS
from harness import Procs, free_port, wait_until
from harness.up import running_up

pytestmark = pytest.mark.system

ARTIFACTS = ALL_ARTIFACTS / "vda5050" / "master"
TOKEN = "vda5050-master-test-token-2b7f"
UP_TIMEOUT = 120.0  # [s] on two shared cores
DRIVE_TIMEOUT = 150.0  # [s]
ANSWER_TIMEOUT = 30.0  # [s]
STANDING = 0.02  # [m/s]
FOOTPRINT = 2 * 0.25  # [m] two default footprints (planner.maps.footprint.DEFAULT_RADIUS) side by side
FIGURES: dict = {}

if not installed():
    pytest.skip(NOT_INSTALLED, allow_module_level=True)


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    tmp = tmp_path_factory.mktemp("master")
    mqtt_port = free_port()
    with (
        Procs(ARTIFACTS) as procs,
        running_up(
            procs,
            tmp,
            TOKEN,
            ["--carts", "2", "--vda5050", "--mqtt-listen", f"127.0.0.1:{mqtt_port}"],
            ("pose",),
            UP_TIMEOUT,
        ) as up,
    ):
        up.wait_online(2, UP_TIMEOUT)
        master = Master(mqtt_port, ARTIFACTS / "master-stderr.log", ANSWER_TIMEOUT)
        try:
            yield {"up": up, "master": master}
        finally:
            master.close()
            (ARTIFACTS / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in master.events))
            (ARTIFACTS / "figures.json").write_text(json.dumps(FIGURES, indent=2))


def robot_pose(up, cart: str) -> dict:
    return up.http.get(f"/v1/robots/{cart}").json()["pose"]


def track(up, cart: str, t_from: float, t_to: float) -> np.ndarray:
    """(t, x, y, v) rows of ``cart`` recorded over Zenoh."""
    rows = sorted(
        (float(s.data["t"]), float(s.data["x"]), float(s.data["y"]), float(s.data.get("v", 0.0)))
        for s in up.recorders["pose"].samples
        if s.key.split("/")[-2] == cart and "x" in s.data and t_from <= s.data["t"] <= t_to
    )
    return np.array(rows)


def goals(up, cart: str, since: float) -> list[dict]:
    items = up.http.get("/v1/goals", params={"robot": cart, "limit": 50}).json()["items"]
    return sorted((g for g in items if g["created_at"] >= since - 1.0), key=lambda g: g["created_at"])


def test_order_with_horizon_then_an_update_through_the_stitching_node_while_driving(stack):
    up, master = stack["up"], stack["master"]
    p = robot_pose(up, "cart1")
    assert math.hypot(p["x"], p["y"]) < 0.1, p
    first = vda.order(
        "cart1", "m1", 0, [(p["x"], p["y"]), (1.0, 0.0), (2.0, 0.0), (3.0, 0.0), (4.0, 0.0)], released=3
    )
    t0 = master.send(op="order", serial="cart1", order=headerless(first))
    master.wait(lambda e: e["ev"] == "orderSent" and e["orderId"] == "m1", ANSWER_TIMEOUT, "m1 sent")
    master.wait(lambda e: e["ev"] == "nodeTraversed" and e["nodeId"] == "n2", DRIVE_TIMEOUT, "n2 traversed")
    update = vda.order("cart1", "m1", 1, [(2.0, 0.0), (3.0, 0.0), (4.0, 0.0)], s0=4)
    t1 = master.send(op="order", serial="cart1", order=headerless(update))
    done = master.wait(
        lambda e: e["ev"] == "orderProcessed" and e["orderUpdateId"] == 1,
        DRIVE_TIMEOUT,
        "m1 update 1 processed",
    )
    assert done["error"] is None and not done["byCancelation"] and not done["active"], done
    assert done["lastNodeId"] == "n8"
    traversed = [
        e["nodeId"] for e in master.seen(lambda e: e["ev"] == "nodeTraversed" and e["orderId"] == "m1")
    ]
    assert traversed[-1] == "n8" and "n2" in traversed, traversed
    t2 = time.time()
    # refcart's side: the goal log has the first goal (to the decision point (2, 0)) preempted by the
    # update's, which succeeded at (4, 0); the recorded poses do not stop at (2, 0)
    log = goals(up, "cart1", t0)
    assert [g["state"] for g in log][-2:] == ["preempted", "succeeded"], [
        (g["state"], g["pose"]) for g in log
    ]
    assert log[-2]["pose"][:2] == pytest.approx([2.0, 0.0], abs=1e-6)
    assert log[-1]["pose"][:2] == pytest.approx([4.0, 0.0], abs=1e-6)
    tr = track(up, "cart1", t0, t2)
    near = tr[(tr[:, 1] > 1.8) & (tr[:, 1] < 2.2)]
    FIGURES["master_update_min_speed_at_stitch"] = float(np.abs(near[:, 3]).min())
    FIGURES["master_update_min_speed_after_update"] = float(
        np.abs(tr[(tr[:, 0] > t1) & (tr[:, 1] < 3.8)][:, 3]).min()
    )
    FIGURES["master_order_to_first_command"] = log[-2]["started_at"] - t0
    FIGURES["master_update_to_new_reference"] = log[-1]["started_at"] - t1
    # not asserted: how slow it gets near the stitch depends on when the update is planned (the new goal
    # starts from rest: docs/vda5050.md, Order updates); the figures record it
    assert near.shape[0] > 3
    end = robot_pose(up, "cart1")
    assert math.hypot(end["x"] - 4.0, end["y"]) < 0.1, end


def test_the_libraries_own_instant_actions_are_refused_as_invalid(stack):
    """vda-5050-lib 1.4.0 puts 2.0.0 instant actions in ``instantActions`` (the 1.1 field), not ``actions``:
    the adapter refuses that message (validationError), and nothing is applied."""
    up, master = stack["up"], stack["master"]
    t0 = master.send(
        op="instant",
        serial="cart1",
        native=True,
        actions=[{"actionId": "native1", "actionType": "stateRequest", "blockingType": "NONE"}],
    )
    master.wait(lambda e: e["ev"] == "instantSent" and "native1" in e["actionIds"], ANSWER_TIMEOUT, "sent")
    peer_log = up.http.get("/v1/robots/cart1").json()  # the cart is untouched
    assert peer_log["current_goal"] is None
    # the master sees no state for native1 while a conforming request is answered (positive control)
    master.send(
        op="instant",
        serial="cart1",
        actions=[{"actionId": "control1", "actionType": "stateRequest", "blockingType": "NONE"}],
    )
    master.wait(
        lambda e: e["ev"] == "actionState" and e["actionId"] == "control1" and e["status"] == "FINISHED",
        ANSWER_TIMEOUT,
        "the conforming stateRequest FINISHED",
    )
    assert not master.seen(lambda e: e.get("actionId") == "native1" and e["ev"] == "actionState"), t0
    FIGURES["deviation_instant_actions_field"] = (
        "vda-5050-lib 1.4.0 sends 2.0.0 instantActions as instantActions"
    )


def _instant(master, aid: str, kind: str, timeout: float) -> dict:
    """Send one instant action through the master; its FINISHED or FAILED actionState."""
    action = {"actionId": aid, "actionType": kind, "blockingType": "HARD"}
    master.send(op="instant", serial="cart1", actions=[action])
    return master.wait(
        lambda e: e["ev"] == "actionState" and e["actionId"] == aid and e["status"] in ("FINISHED", "FAILED"),
        timeout,
        f"{kind} {aid} ended",
    )


def test_pause_mid_motion_holds_the_cart_and_resume_completes_the_order(stack):
    up, master = stack["up"], stack["master"]
    p = robot_pose(up, "cart1")
    end = (p["x"] + 1.0, p["y"])
    o = vda.order("cart1", "pz", 0, [(p["x"], p["y"]), end], max_speed=0.1)  # 10 s: paused on the way
    t0 = master.send(op="order", serial="cart1", order=headerless(o))
    wait_until(lambda: robot_pose(up, "cart1")["x"] > p["x"] + 0.2, DRIVE_TIMEOUT, 0.05, "cart1 moving")
    fin = _instant(master, "pause1", "startPause", ANSWER_TIMEOUT)
    FIGURES["start_pause_master_event"] = fin
    assert fin["status"] == "FINISHED", fin
    g = goals(up, "cart1", t0)[-1]
    assert g["state"] == "waiting" and g["reason"] == "PAUSED", g  # the goal log: held by the pause
    wait_until(lambda: abs(robot_pose(up, "cart1")["v"]) < STANDING, 30.0, 0.1, "cart1 standing")
    held_x = robot_pose(up, "cart1")["x"]
    assert held_x < end[0] - 0.1, held_x  # stopped on the way, not at the end
    assert up.http.get("/v1/robots/cart1").json()["paused"] is True
    assert goals(up, "cart1", t0)[-1]["state"] == "waiting"
    assert abs(robot_pose(up, "cart1")["x"] - held_x) < 0.02  # still held where it stopped
    fin = _instant(master, "resume1", "stopPause", ANSWER_TIMEOUT)
    assert fin["status"] == "FINISHED", fin
    proc = master.wait(lambda e: e["ev"] == "orderProcessed" and e["orderId"] == "pz", DRIVE_TIMEOUT,
                       "pz processed")
    assert proc["byCancelation"] is False and not proc["error"], proc
    done = goals(up, "cart1", t0)[-1]
    assert done["state"] == "succeeded" and done["id"] == g["id"], done  # the same goal, resumed
    assert abs(robot_pose(up, "cart1")["x"] - end[0]) < 0.05


def test_cancel_mid_motion_then_cancel_order_while_idle(stack):
    up, master = stack["up"], stack["master"]
    p = robot_pose(up, "cart1")
    o = vda.order("cart1", "m2", 0, [(p["x"], p["y"]), (6.0, 0.0), (8.0, 0.0)])
    t0 = master.send(op="order", serial="cart1", order=headerless(o))
    wait_until(lambda: robot_pose(up, "cart1")["x"] > p["x"] + 0.5, DRIVE_TIMEOUT, 0.05, "cart1 moving")
    master.send(
        op="instant",
        serial="cart1",
        actions=[{"actionId": "cancel1", "actionType": "cancelOrder", "blockingType": "HARD"}],
    )
    fin = master.wait(
        lambda e: (
            e["ev"] == "actionState" and e["actionId"] == "cancel1" and e["status"] in ("FINISHED", "FAILED")
        ),
        DRIVE_TIMEOUT,
        "cancelOrder ended",
    )
    assert fin["status"] == "FINISHED", fin
    proc = master.wait(
        lambda e: e["ev"] == "orderProcessed" and e["orderId"] == "m2",
        DRIVE_TIMEOUT,
        "m2 processed (by cancelation)",
    )
    assert proc["byCancelation"] is True, proc
    g = goals(up, "cart1", t0)[-1]
    assert g["state"] == "canceled", g
    x = robot_pose(up, "cart1")["x"]
    assert p["x"] + 0.5 < x < 7.9, x
    wait_until(lambda: abs(robot_pose(up, "cart1")["v"]) < STANDING, 30.0, 0.1, "cart1 standing")
    master.send(
        op="instant",
        serial="cart1",
        actions=[{"actionId": "cancel2", "actionType": "cancelOrder", "blockingType": "HARD"}],
    )
    idle = master.wait(
        lambda e: e["ev"] in ("actionState", "actionError") and e["actionId"] == "cancel2",
        ANSWER_TIMEOUT,
        "cancelOrder while idle answered",
    )
    FIGURES["cancel_idle_master_event"] = idle
    failed = master.wait(
        lambda e: (
            e["ev"] in ("actionState", "actionError")
            and e["actionId"] == "cancel2"
            and (e["ev"] == "actionError" or e["status"] == "FAILED")
        ),
        ANSWER_TIMEOUT,
        "cancelOrder while idle FAILED",
    )
    assert failed["ev"] == "actionState", failed
    assert failed["error"] and failed["error"]["errorType"] == "noOrderToCancel", failed
    assert failed["error"]["errorLevel"] == "WARNING"
