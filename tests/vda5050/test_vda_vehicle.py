"""``robots.vda5050.vehicle.Vehicle`` with a fake REST service and no MQTT: the goal an order becomes, how
the nodes reached follow the goal's progress, updates, cancel and the refusals leaving nothing applied."""

from __future__ import annotations

import json

import pytest
import vdamsg as vda

from robots.vda5050.vehicle import Vehicle, VehicleConfig
from wire.vda5050.schemas import validate

pytestmark = pytest.mark.unit


class FakeRest:
    """Goals accepted with ids g1, g2...; their state and progress set by the test."""

    def __init__(self) -> None:
        self.posted: list[dict] = []
        self.goals: dict[str, dict] = {}
        self.canceled: list[str] = []
        self.refuse: tuple[int, dict] | None = None

    def post_goal(self, robot, body):
        if self.refuse:
            return self.refuse
        gid = f"g{len(self.posted) + 1}"
        self.posted.append(body)
        self.goals[gid] = {"state": "accepted", "progress": {"via_passed": 0, "distance_left": 5.0}}
        return 202, {"id": gid, "state": "accepted"}

    def goal(self, gid):
        return 200, self.goals[gid]

    def cancel(self, gid):
        self.canceled.append(gid)
        self.goals[gid]["state"] = "canceled"
        return 200, {}


def vehicle(clock=lambda: 1000.0):
    rest, sent = FakeRest(), []
    v = Vehicle(VehicleConfig("cart1", "cart1"), rest, lambda leaf, m, retain: sent.append((leaf, m)), clock)
    v.on_robot(
        {
            "online": True,
            "pose": {"x": 0.0, "y": 0.0, "theta": 0.0, "v": 0.0, "omega": 0.0, "t": 999.9},
            "current_goal": None,
        }
    )
    return v, rest, sent


def msg(o) -> bytes:
    return json.dumps(o).encode()


def test_an_order_is_one_path_goal_through_its_released_nodes():
    v, rest, _ = vehicle()
    o = vda.order("cart1", "o1", 0, [(0, 0), (1, 0), (2, 0.5), (3, 0)], released=3, max_speed=0.3)
    o["nodes"][2]["nodePosition"].update(allowedDeviationXY=0.1, allowedDeviationTheta=0.2, theta=0.5)
    o["edges"][0]["maxSpeed"] = 0.6
    v.on_message("order", msg(o))
    assert v.errors == []
    (body,) = rest.posted
    assert body["mode"] == "path" and body["pose"] == [2.0, 0.5, 0.5]
    assert body["via"] == [{"pose": [1.0, 0.0], "tolerance": [0.05]}]
    assert body["tolerance"] == [0.1, 0.2]
    # each base edge's maxSpeed caps its leg (edge k arrives at the k-th node driven); the horizon's is not
    # counted, and nothing caps the whole goal
    assert body["leg_v_max"] == [0.6, 0.3] and "limits" not in body
    s = v.state_body()
    assert [n["nodeId"] for n in s["nodeStates"]] == ["n2", "n4", "n6"] and s["lastNodeId"] == "n0"
    # the via passed, then the goal succeeded: the nodes leave the state in order
    rest.goals["g1"]["progress"]["via_passed"] = 1
    v.tick()
    assert v.state_body()["lastNodeId"] == "n2"
    rest.goals["g1"]["state"] = "succeeded"
    v.tick()
    s = v.state_body()
    assert s["lastNodeId"] == "n4" and [n["nodeId"] for n in s["nodeStates"]] == ["n6"]
    assert s["newBaseRequest"] is True and v.goal is None and v.active
    assert validate("state", v.headers.stamp("state", s), "2.0.0") == []


def test_an_update_while_driving_replaces_the_goal_with_the_rest_of_the_base_and_the_new_one():
    v, rest, _ = vehicle()
    v.on_message("order", msg(vda.order("cart1", "o1", 0, [(0, 0), (1, 0), (2, 0), (3, 0)], released=3)))
    v.on_message("order", msg(vda.order("cart1", "o1", 1, [(2, 0), (3, 0), (4, 0)], s0=4)))
    assert v.errors == [] and len(rest.posted) == 2
    assert rest.posted[1]["pose"][:2] == [4.0, 0.0]
    assert [w["pose"] for w in rest.posted[1]["via"]] == [[1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]
    assert v.order.update_id == 1 and [n["nodeId"] for n in v.order.nodes] == ["n2", "n4", "n6", "n8"]


def test_refusals_apply_nothing():
    v, rest, _ = vehicle()
    v.on_message("order", msg(vda.order("cart1", "o1", 0, [(0, 0), (1, 0)], released=1)))
    held = (v.order.order_id, v.order.update_id, list(v.order.nodes))
    for payload, kind in [
        (msg(vda.order("cart1", "o2", 0, [(0, 0)])), "orderUpdateError"),  # another order while active
        (b"\xff\xfe", "validationError"),
        (msg([1, 2]), "validationError"),
        (msg(vda.order("cart2", "o1", 1, [(0, 0)])), "validationError"),  # addressed to another vehicle
        (msg(vda.order("cart1", "o1", 1, [(5, 0)], s0=2)), "orderUpdateError"),  # not the stitching node
    ]:
        n = len(v.errors)
        v.on_message("order", payload)
        assert len(v.errors) == n + 1 and v.errors[-1].type == kind, (payload[:60], v.errors[-1])
        assert (v.order.order_id, v.order.update_id, list(v.order.nodes)) == held
    assert len(rest.posted) == 0  # a horizon-only order drives nothing
    v.on_message("order", b"x" * 300_000, None)
    assert "exceeds" in v.errors[-1].description


def test_a_goal_the_service_refuses_is_a_no_route_error_and_nothing_is_held():
    v, rest, _ = vehicle()
    rest.refuse = (422, {"code": "NO_PATH_FOUND", "detail": "no path"})
    v.on_message("order", msg(vda.order("cart1", "o1", 0, [(0, 0), (1, 0)])))
    assert v.errors[-1].type == "noRouteError" and "NO_PATH_FOUND" in v.errors[-1].description
    assert v.order.order_id == "" and not v.active


def test_cancel_order_runs_until_the_cart_stands_then_clears_the_nodes():
    v, rest, _ = vehicle()
    v.on_message("order", msg(vda.order("cart1", "o1", 0, [(0, 0), (2, 0)])))
    v.on_robot(
        {
            "online": True,
            "pose": {"x": 0.5, "y": 0.0, "theta": 0.0, "v": 0.4, "omega": 0.0, "t": 999.9},
            "current_goal": "g1",
        }
    )
    v.on_message("instantActions", msg(vda.instant("cart1", ("c1", "cancelOrder"))))
    assert rest.canceled == ["g1"] and v.actions["c1"]["actionStatus"] == "RUNNING"
    v.tick()
    assert v.actions["c1"]["actionStatus"] == "RUNNING" and v.order.nodes  # still moving
    v.on_robot(
        {
            "online": True,
            "pose": {"x": 0.6, "y": 0.0, "theta": 0.0, "v": 0.0, "omega": 0.0, "t": 999.9},
            "current_goal": None,
        }
    )
    v.tick()
    assert v.actions["c1"]["actionStatus"] == "FINISHED" and v.order.nodes == [] and not v.active
    assert v.order.order_id == "o1"  # kept
    v.on_message("instantActions", msg(vda.instant("cart1", ("c2", "cancelOrder"))))
    assert v.actions["c2"]["actionStatus"] == "FAILED" and v.errors[-1].type == "noOrderToCancel"
