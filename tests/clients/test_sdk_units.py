"""The SDK's pure parts: SSE parsing, the error mapping, JSON -> typed results, argument checks."""

from __future__ import annotations

import math

import pytest

from clients.sdk import (
    AuthError,
    Conflict,
    Goal,
    GoalPage,
    GoalState,
    InvalidRequest,
    MapInfo,
    NotFound,
    PlanningFailed,
    PoseEvent,
    Refcart,
    Robot,
    ServiceUnavailable,
    Status,
    Telemetry,
    TrajectorySamples,
    cusp_indices,
)
from clients.sdk.errors import ApiError, error_from_response
from clients.sdk.models import event_from_json
from clients.sdk.sse import SSEParser, iter_sse

pytestmark = pytest.mark.unit


def test_sse_parser_events_comments_multiline_and_ids():
    lines = [
        "retry: 2000", ": connected", "",
        "event: telemetry", 'data: {"a":', "data: 1}", "id: 7", "",
        ": keep-alive", "",
        'data: {"b": 2}', "",
        "event: status", "data:no-space", "",
    ]
    msgs = list(iter_sse(lines))
    assert [(m.event, m.data) for m in msgs] == [
        ("telemetry", '{"a":\n1}'), ("message", '{"b": 2}'), ("status", "no-space")]
    assert msgs[0].id == "7"


def test_sse_parser_needs_blank_line_to_dispatch():
    p = SSEParser()
    assert p.feed_line("event: pose") is None
    assert p.feed_line("data: {}") is None
    msg = p.feed_line("")
    assert msg is not None and msg.event == "pose"
    assert p.feed_line("") is None  # an empty event is not dispatched


@pytest.mark.parametrize(
    ("status", "body", "cls", "reason", "field"),
    [
        (401, {"code": "UNAUTHORIZED", "detail": "missing bearer token"}, AuthError, "UNAUTHORIZED", None),
        (404, {"code": "ROBOT_UNKNOWN", "detail": "never seen"}, ApiError, "ROBOT_UNKNOWN", None),
        (404, {"code": "GOAL_NOT_FOUND", "detail": "no goal"}, NotFound, "GOAL_NOT_FOUND", None),
        (422, {"code": "VALIDATION_ERROR", "detail": "invalid body",
               "errors": [{"field": "pose.2", "message": "must be <= 3.14159", "type": "less_than_equal"}]},
         InvalidRequest, "VALIDATION_ERROR", "pose.2"),
        (422, {"code": "GOAL_IN_COLLISION", "detail": "goal in an obstacle"}, PlanningFailed,
         "GOAL_IN_COLLISION", None),
        (409, {"code": "START_IN_COLLISION", "detail": "start in collision"}, PlanningFailed,
         "START_IN_COLLISION", None),
        (409, {"code": "GOAL_NOT_ACTIVE", "detail": "already succeeded"}, Conflict, "GOAL_NOT_ACTIVE", None),
        (503, {"code": "ZENOH_UNAVAILABLE", "detail": "no session"}, ServiceUnavailable, "ZENOH_UNAVAILABLE",
         None),
        (422, {"detail": [{"loc": ["body", "pose", 1], "msg": "bad", "type": "x"}]}, InvalidRequest, None,
         "pose.1"),
        (500, "Internal Server Error", ApiError, None, None),
    ],
)
def test_error_mapping(status, body, cls, reason, field):
    err = error_from_response(status, body)
    assert isinstance(err, cls)
    assert err.status == status and err.reason == reason and err.field == field
    text = str(err)
    assert "\n" not in text and f"HTTP {status}" in text
    if field:
        assert field in text


def test_robot_unknown_and_offline_are_robot_errors():
    from clients.sdk import RobotUnavailable

    assert isinstance(error_from_response(404, {"code": "ROBOT_UNKNOWN", "detail": "?"}), RobotUnavailable)
    assert isinstance(error_from_response(409, {"code": "ROBOT_OFFLINE", "detail": "?"}), RobotUnavailable)


GOAL = {
    "id": "a" * 32, "robot": "cart1", "mode": "park", "state": "executing", "reason": None, "detail": None,
    "pose": [1.0, 2.0, 0.5], "tolerance": [0.01, 0.02], "created_at": 1.0, "updated_at": 2.0,
    "started_at": 1.5, "finished_at": None,
    "progress": {"fraction": 0.25, "distance_left": 1.5, "time_left": None},
    "trajectory": {"kind": "park", "duration": None, "length": None, "plan_time": 0.01, "start": None},
}


def test_goal_and_page_from_service_json():
    g = Goal.from_json(GOAL)
    assert g.state is GoalState.EXECUTING and not g.terminal
    assert g.pose == (1.0, 2.0, 0.5) and g.progress.fraction == 0.25 and g.progress.time_left is None
    done = Goal.from_json({**GOAL, "state": "succeeded"})
    assert done.terminal
    page = GoalPage.from_json({"items": [GOAL, GOAL], "total": 5, "limit": 2, "offset": 0})
    assert len(page.items) == 2 and page.next_offset == 2
    last = GoalPage.from_json({"items": [GOAL], "total": 5, "limit": 2, "offset": 4})
    assert last.next_offset is None


def test_unknown_state_is_kept_as_text():
    g = Goal.from_json({**GOAL, "state": "teleported"})
    assert g.state == "teleported" and not g.terminal


def test_robot_map_and_trajectory_from_service_json():
    r = Robot.from_json({"id": "cart2", "online": True,
                         "pose": {"t": 5.0, "x": 0.5, "y": 1.0, "theta": -0.1, "v": 0.2, "omega": 0.0},
                         "last_seen": 5.0, "current_goal": "b" * 32, "goal_state": "parking"})
    assert r.pose == (0.5, 1.0, -0.1) and r.v == 0.2 and r.goal_id == "b" * 32 and r.goal_state == "parking"
    m = MapInfo.from_json({"format": "json", "version": 3, "map": {
        "bounds": [0, 0, 4, 3], "obstacles": [{"circle": [1, 1, 0.2]}], "footprint": {"radius": 0.3}}})
    assert m.bounds == (0.0, 0.0, 4.0, 3.0) and m.obstacles == [{"circle": [1, 1, 0.2]}]
    assert m.footprint == {"radius": 0.3} and m.version == 3
    none = MapInfo.from_json({"format": "none", "version": 0, "map": None, "summary": None})
    assert none.bounds is None and none.obstacles == []
    tr = TrajectorySamples.from_json({"goal_id": "c", "kind": "trajectory", "duration": 2.0, "dt": 1.0,
                                      "t": [0, 1, 2, 3], "x": [0, 1, 0.5, 0], "y": [0, 0, 0, 0],
                                      "theta": [0, 0, 0, 0], "v": [0.5, 0.0, -0.5, 0.0],
                                      "omega": [0, 0, 0, 0]})
    assert tr.cusps == [2] and tr.duration == 2.0


def test_cusps_ignore_stops_and_find_each_reversal():
    assert cusp_indices([0, 1, 1, 0, 0, -1, -1, 0, 1]) == [5, 8]
    assert cusp_indices([0.0, 0.0]) == []
    assert cusp_indices([1e-9, -1e-9, 1.0]) == []


def test_live_events_by_kind_and_by_shape():
    tel = {"t": 1.0, "robot": "cart1", "tracker": "t1", "goal_id": None, "state": "idle",
           "pose": [0, 0, 0], "reference": None, "error": None, "cmd": [0, 0], "progress": None}
    st = {"t": 1.0, "robot": "cart1", "tracker": "t1", "goal_id": "g", "state": "succeeded", "reason": None}
    pose = {"t": 1.0, "x": 1.0, "y": 2.0, "theta": 0.3, "v": 0.0, "omega": 0.0}
    assert isinstance(event_from_json("telemetry", tel), Telemetry)
    assert isinstance(event_from_json(None, tel), Telemetry)
    s = event_from_json("status", st)
    assert isinstance(s, Status) and s.terminal
    p = event_from_json("pose", pose, "cart3")
    assert isinstance(p, PoseEvent) and p.robot == "cart3" and p.pose == (1.0, 2.0, 0.3)
    assert isinstance(event_from_json(None, pose), PoseEvent)


@pytest.mark.parametrize(
    ("pose", "field"),
    [((1.0, math.nan, 0.0), "pose.1"), ((1.0, 2.0), "pose"), ((0.0, 0.0, math.inf), "pose.2"),
     (("a", 0, 0), "pose")],
)
def test_send_goal_refuses_broken_pose_before_sending(pose, field):
    api = Refcart("http://127.0.0.1:9", token="t")  # port 9 (discard): nothing must be sent
    with pytest.raises(InvalidRequest) as ei:
        api.send_goal("cart1", pose)
    assert ei.value.field == field and ei.value.status is None
    api.close()


@pytest.mark.parametrize(
    ("via", "field"),
    [("1,2", "via"), ({"pose": [1.0, 2.0]}, "via"), ([(1.0, math.nan)], "via.0.1"), ([(1.0,)], "via.0"),
     ([(1.0, 2.0, 0.0), {"pose": [1.0, math.inf]}], "via.1.pose.1")],
)
def test_send_goal_refuses_broken_vias_before_sending(via, field):
    with Refcart("http://127.0.0.1:9", token="t") as api, pytest.raises(InvalidRequest) as ei:
        api.path("cart1", (1.0, 0.0, 0.0), via=via)  # port 9 (discard): nothing must be sent
    assert ei.value.field == field and ei.value.status is None


@pytest.mark.parametrize(
    ("caps", "field"),
    [("0.3", "leg_v_max"), ([0.3, "x"], "leg_v_max.1"), ([math.nan], "leg_v_max.0"), ([0.0], "leg_v_max.0")],
)
def test_send_goal_refuses_broken_leg_caps_before_sending(caps, field):
    with Refcart("http://127.0.0.1:9", token="t") as api, pytest.raises(InvalidRequest) as ei:
        api.path("cart1", (1.0, 0.0, 0.0), leg_v_max=caps)  # port 9 (discard): nothing must be sent
    assert ei.value.field == field and ei.value.status is None


def test_goal_via_and_progress_via_passed_from_service_json():
    passes = [{"pose": [1.0, 2.0], "tolerance": [0.05], "heading": 0.3, "t": 2.0, "s": 1.5, "error": 0.0,
               "heading_error": 0.0, "v": 0.5}]
    progress = {"fraction": 0.5, "distance_left": 1.0, "time_left": 2.0, "via_passed": 1}
    g = Goal.from_json({"id": "a" * 32, "robot": "cart1", "state": "executing", "trajectory": {"via": passes},
                        "progress": progress})
    assert g.via == passes and g.progress.via_passed == 1
    g = Goal.from_json({"id": "a" * 32, "robot": "cart1", "state": "executing", "trajectory": {"via": None},
                        "progress": {"fraction": 0.5}})
    assert g.via == [] and g.progress.via_passed is None


def test_send_goal_refuses_an_unknown_mode():
    with Refcart("http://127.0.0.1:9", token="t") as api, pytest.raises(InvalidRequest) as ei:
        api.send_goal("cart1", (0.0, 0.0, 0.0), "fly")
    assert ei.value.field == "mode" and "path, park, point" in str(ei.value)


# ------------------------------------------------------------------------- a path goal's planning options


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"timing": "fast"}, "timing"), ({"reversing": "backwards"}, "reversing"),
     ({"reversing": 1}, "reversing"), ({"reverse_penalty": math.nan}, "reverse_penalty"),
     ({"reverse_penalty": True}, "reverse_penalty"), ({"cusp_penalty": "1"}, "cusp_penalty"),
     ({"cusp_penalty": -math.inf}, "cusp_penalty")],
)
def test_send_goal_refuses_broken_planning_options_before_sending(kwargs, field):
    with Refcart("http://127.0.0.1:9", token="t") as api, pytest.raises(InvalidRequest) as ei:
        api.path("cart1", (1.0, 0.0, 0.0), **kwargs)  # port 9 (discard): nothing must be sent
    assert ei.value.field == field and ei.value.status is None and field in str(ei.value)


def test_plan_options_body_takes_enums_and_names():
    from clients.sdk import Reversing, Timing
    from clients.sdk.options import plan_options

    assert plan_options() == {}  # left out: the service's defaults
    assert plan_options(Timing.RS_EXACT, "forbidden") == {"timing": "rs_exact", "reversing": "forbidden"}
    assert plan_options(reversing=Reversing.PENALISED, reverse_penalty=3, cusp_penalty=0) == {
        "reversing": "penalised", "reverse_penalty": 3.0, "cusp_penalty": 0.0}


@pytest.fixture(scope="module")
def service_sdk(tmp_path_factory):
    """The SDK against the real service app in this process (its planner inline, its robots on a local
    transport, no Zenoh): an httpx transport handing every request to the app's TestClient."""
    import httpx
    from fastapi.testclient import TestClient

    from service.api.app import create_app
    from service.api.dependencies import get_runtime
    from service.planning import InlinePlanner
    from service.robots.transport import LocalTransport
    from service.runtime import Runtime
    from service.settings import Settings
    from wire.payloads import Pose

    tmp = tmp_path_factory.mktemp("sdk-service")
    settings = Settings(token="t", open_reads=False, db_path=tmp / "goals.sqlite3", map_store=tmp / "map",
                        pose_stale_after=3600.0, plan_time_budget=1.0)
    transport = LocalTransport()
    transport.announce("cart1", Pose(t=0.0, x=0.0, y=0.0, theta=0.0))
    runtime = Runtime(settings, planner=InlinePlanner(), transport=transport)
    app = create_app(settings)
    app.dependency_overrides[get_runtime] = lambda: runtime
    with TestClient(app) as client:
        def forward(request: httpx.Request) -> httpx.Response:
            r = client.request(request.method, request.url.path, params=request.url.params,
                               content=request.content, headers=request.headers)
            return httpx.Response(r.status_code, headers=r.headers, content=r.content)

        with Refcart("http://testserver", token="t", transport=httpx.MockTransport(forward)) as api:
            yield api


def test_planning_options_reach_the_service_and_come_back_in_the_goal(service_sdk):
    api = service_sdk
    g = api.path("cart1", (1.5, 2.0, math.pi), reversing="forbidden", timing="rs_exact")
    assert g.planning == {"timing": "rs_exact", "reversing": "forbidden", "reverse_penalty": None,
                          "cusp_penalty": None}
    assert g.trajectory["reverse_length"] == 0.0 and g.trajectory["cusps"] == 0
    allowed = api.path("cart1", (1.5, 2.0, math.pi), reversing="allowed")  # control: this goal reverses
    assert allowed.planning["reversing"] == "allowed" and allowed.trajectory["reverse_length"] > 0.5
    default = api.path("cart1", (1.5, 2.0, math.pi))  # free space: the default drives forward only
    assert default.planning == {"timing": "cc", "reversing": "quickest", "reverse_penalty": 2.0,
                                "cusp_penalty": 1.0}
    assert default.trajectory["reverse_length"] == 0.0
    assert api.park("cart1", (1.0, 0.0, 0.0)).planning is None
    with pytest.raises(InvalidRequest) as ei:  # in range only the service knows: its 422 names the field
        api.path("cart1", (1.5, 2.0, math.pi), reverse_penalty=0.5)
    assert ei.value.status == 422 and ei.value.field == "reverse_penalty"
    with pytest.raises(InvalidRequest) as ei:
        api.park("cart1", (1.0, 0.0, 0.0), timing="cc")
    assert ei.value.status == 422 and ei.value.field == "timing"


def test_a_cancel_no_tracker_confirms_comes_back_pending(service_sdk):
    """No tracker in process: the service answers 202, and the SDK says the stop is not confirmed."""
    api = service_sdk
    g = api.park("cart1", (1.0, 0.5, 0.0))
    c = api.cancel(g.id)
    assert c.state == GoalState.CANCELED and c.terminal
    assert c.cancel_pending and not c.stopped
    assert api.get_goal(g.id).cancel_pending
    done = Goal.from_json({"id": "g", "robot": "r", "state": "canceled", "cancel_pending": False})
    assert done.stopped and not done.cancel_pending  # control: a confirmed stop
