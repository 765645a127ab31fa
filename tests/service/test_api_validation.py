"""Request validation and error mapping in process: the real app (FastAPI's ``TestClient``) on a real
runtime whose planner is OMPL/Ruckig in this process and whose robots' side is a
:class:`~service.robots.transport.LocalTransport` (no Zenoh, no uvicorn), swapped in through
``app.dependency_overrides[get_runtime]``.

Every refusal is checked with its positive control: the same request made valid is accepted,
recorded and sent to the tracker; a refused one records and sends nothing.
"""

from __future__ import annotations

import base64
import json
import math
import pickle
import re
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import FrozenInstanceError, dataclass
from pathlib import Path
from urllib.parse import quote

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from planner.limits import Limits
from service import errors
from service.api.app import create_app
from service.api.dependencies import get_runtime
from service.api.errors import http_status
from service.api.schemas import GoalIn, LawIn, Mode
from service.goals import checks
from service.goals.plan import plan_request
from service.planning import InlinePlanner, PlanRequest
from service.robots.transport import LocalTransport
from service.runtime import Runtime
from service.settings import Settings
from wire.errors import ProtocolError
from wire.keys import RESERVED_ROBOT_IDS, ROBOT_ID_PATTERN, validate_robot_id
from wire.payloads import Cancel, Pose, Reference

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[2]
TOKEN = "test-token-validation"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
START = (1.0, 1.0, 0.0)  # [m, m, rad] where the robots b1 and b2 stand


@dataclass
class App:
    client: TestClient
    runtime: Runtime
    transport: LocalTransport

    def total(self) -> int:
        return self.client.get("/v1/goals", headers=AUTH).json()["total"]


@contextmanager
def in_process(tmp: Path, **overrides) -> Iterator[App]:
    """The app with a test runtime swapped in by dependency override; robots b1 and b2 announced."""
    fields = {
        "token": TOKEN,
        "open_reads": False,
        "db_path": tmp / "goals.sqlite3",
        "map_store": tmp / "map",
        "pose_stale_after": 3600.0,  # [s] the announced poses stay fresh for the whole module
        "plan_time_budget": 1.0,  # [s]
    }
    settings = Settings(**{**fields, **overrides})
    transport = LocalTransport()
    runtime = Runtime(settings, planner=InlinePlanner(), transport=transport)
    for robot in ("b1", "b2"):
        transport.announce(robot, Pose(t=time.time(), x=START[0], y=START[1], theta=START[2]))
    app = create_app(settings)
    app.dependency_overrides[get_runtime] = lambda: runtime
    with TestClient(app) as client:  # the lifespan starts (and stops) the overriding runtime
        yield App(client, runtime, transport)


@pytest.fixture(scope="module")
def svc(tmp_path_factory) -> Iterator[App]:
    with in_process(tmp_path_factory.mktemp("validation")) as app:
        yield app


def test_the_override_is_the_runtime_serving_and_it_has_no_zenoh(svc: App):
    assert svc.client.get("/readyz").json() == {"ready": True, "zenoh": True, "planner": True, "db": True}
    assert svc.runtime.transport is svc.transport and svc.runtime.started
    assert {r["id"] for r in svc.client.get("/v1/robots", headers=AUTH).json()["items"]} >= {"b1", "b2"}


# ----------------------------------------------------------------------------------- goal bodies


def _lq(**gains) -> dict:
    return {"pose": [1.0, 2.0, 0.0], "law": {"name": "lq", "gains": gains}}


BAD_GOALS = [
    # (body, field named in the 422)
    ({"pose": [1.0, 2.0, True]}, "pose.2"),  # bool for the heading
    ({"pose": [1.0, 2.0, None]}, "pose.2"),  # no heading
    ({"pose": [1.0, 2.0]}, "pose"),  # too short
    ({"pose": [1.0, 2.0, 0.0, 1.0]}, "pose"),  # too long
    ({"pose": ["1", 2.0, 0.0]}, "pose.0"),  # string for a number
    ({"pose": [True, 2.0, 0.0]}, "pose.0"),  # boolean for a number
    ({"pose": [1e9, 2.0, 0.0]}, "pose.0"),  # absurd magnitude
    ({"pose": [1.0, 2.0, 0.0], "speed": 3}, "speed"),  # extra field
    ({"mode": "path"}, "pose"),  # missing pose
    ({"pose": [1.0, 2.0, 0.0], "mode": "fly"}, "mode"),
    ({"pose": [1.0, 2.0, 0.0], "tolerance": [0.0, 0.1]}, "tolerance.0"),
    ({"pose": [1.0, 2.0, 0.0], "tolerance": [0.1, 4.0]}, "tolerance.1"),
    ({"pose": [1.0, 2.0, 0.0], "limits": {"v_max": -1.0}}, "limits.v_max"),
    ({"pose": [1.0, 2.0, 0.0], "limits": {"v_max": 1e6}}, "limits.v_max"),
    ({"pose": [1.0, 2.0, 0.0], "limits": {"warp": 9}}, "limits.warp"),
    ({"pose": [1.0, 2.0, 0.0], "law": {"name": "eq99"}}, "law.name"),
    ({"pose": [1.0, 2.0, 0.0], "law": {"name": "eq28", "gains": {"g1": -1.0}}}, "law"),  # condition fails
    ({"pose": [1.0, 2.0, 0.0], "law": {"name": "eq28", "gains": {"zz": 1.0}}}, "law"),  # unknown gain
    ({"pose": [1.0, 2.0, 0.0], "law": {"name": "eq14"}}, "law.name"),  # point law for a path goal
    ({"pose": [1.0, 2.0, 0.0], "mode": "point", "law": {"name": "eq28"}}, "law.name"),
    (_lq(Q=[[1.0, 0.0], [0.0, 1.0]]), "law.gains.Q"),  # lq's Q is 3x3 (or its diagonal)
    (_lq(Q=1.0), "law.gains.Q"),
    (_lq(Q=[[1, 0, 0], [0, 1], [0, 0, 1]]), "law.gains.Q"),  # ragged rows
    (_lq(R=[[1.0, "0"], [0.0, 1.0]]), "law.gains.R"),
    (_lq(R=[[1e9, 0.0], [0.0, 1.0]]), "law.gains.R"),  # absurd magnitude
    (_lq(Q=[[1, 2, 0], [0, 1, 0], [0, 0, 1]]), "law"),  # not symmetric: the law's condition
    ({"pose": [1.0, 2.0, 0.0], "law": {"name": "eq28", "gains": {"g1": [[1.0]]}}}, "law.gains.g1"),
    (_lq(Q=[1.0, 1.0, 1.0]), "law.gains"),  # no design point: undefined where the reference stops
    ({"pose": [1.0, 2.0, 0.0], "mode": "park", "law": {"name": "eq25", "gains": {}}}, "law.gains"),
]
RAW_BAD = [
    ('{"pose": [1.0, 2.0, NaN]}', "pose.2"),
    ('{"pose": [Infinity, 2.0, 0.0]}', "pose.0"),
    ('{"pose": [1.0, -Infinity, 0.0]}', "pose.1"),
    ('{"pose": [1.0, 2.0, 1e400]}', "pose.2"),
    ('{"pose": [1.0, 2.0, 0.0], "tolerance": [NaN, 0.1]}', "tolerance.0"),
    ('{"pose": [1.0, 2.0, 0.0], "limits": {"a_max": Infinity}}', "limits.a_max"),
    ('{"pose": [1.0, 2.0, 0.0], "law": {"name": "eq28", "gains": {"g1": NaN}}}', "law.gains.g1"),
    ('{"pose": [1.0, 2.0, 0.0], "law": {"name": "lq", "gains": {"Q": [[1, 0, NaN], [0, 1, 0], [0, 0, 1]]}}}',
     "law.gains.Q"),
    ('{"pose": [1.0, 2.0, 0.0], "law": {"name": "lq", "gains": {"R": [Infinity, 1]}}}', "law.gains.R"),
    ('{"pose": [1.0, 2.0, 0.0]', "body"),  # malformed JSON
]
_DESIGN = {"v_r": 0.3, "omega_r": 0.0}
GOOD_GOALS = [
    # the positive controls: each is one edit away from a refused body above
    {"pose": [1.0, 2.0, 3.14159]},  # theta within [-pi, pi]
    {"pose": [1.0, 2.0, -3.14159], "mode": "park"},
    {"pose": [1000.0, -1000.0, 0.0], "mode": "point"},  # the magnitude bound itself
    {"pose": [1.0, 2.0, 0.0], "mode": "park", "tolerance": [0.01, 3.14159]},
    {"pose": [1.0, 2.0, 0.0], "limits": {"v_max": 0.4, "a_max": 0.5}},
    {"pose": [1.0, 2.0, 0.0], "mode": "park", "law": {"name": "eq28", "gains": {"g1": 1.0}}},
    {"pose": [1.0, 2.0, 0.0], "mode": "point", "law": {"name": "eq14"}},
    {"pose": [1.0, 2.0, 0.0], "mode": "point", "law": {"name": "eq13"}},
    {"pose": [1.0, 2.0, 0.0], "mode": "park",
     "law": {"name": "lq", "gains": {"Q": [[4, 0, 0], [0, 4, 0], [0, 0, 1]], "R": [1, 0.5], **_DESIGN}}},
    {"pose": [1.0, 2.0, 0.0], "mode": "park", "law": {"name": "lq", "gains": {"Q": [1, 1, 1], **_DESIGN}}},
    {"pose": [1.0, 2.0, 0.0], "mode": "park", "law": {"name": "eq25", "gains": {"v_r": 0.3}}},
]


def _references(svc: App) -> list[tuple[str, Reference]]:
    """The references sent so far (the cancels of earlier goals are sent again: no tracker confirms them)."""
    return [(robot, m) for robot, m in svc.transport.sent if isinstance(m, Reference)]


def _assert_refused(svc: App, send, field: str) -> None:
    before, sent = svc.total(), len(_references(svc))
    r = send()
    assert r.status_code == 422, r.text
    d = r.json()
    assert d["code"] in ("VALIDATION_ERROR", "LAW_INVALID"), d
    fields = [e["field"] for e in d["errors"]]
    assert any(f == field or f.startswith(field + ".") for f in fields), (field, d)
    assert field in d["detail"] or d["code"] == "LAW_INVALID"
    assert svc.total() == before  # nothing recorded
    assert len(_references(svc)) == sent  # nothing sent to the tracker
    assert svc.client.get("/v1/robots/b2", headers=AUTH).json()["current_goal"] is None


def refused_body(svc: App, body, field: str) -> None:
    """POST ``body`` as b2's goal: a 422 naming ``field``, nothing recorded or sent."""
    _assert_refused(svc, lambda: svc.client.post("/v1/robots/b2/goals", json=body, headers=AUTH), field)


def refused_text(svc: App, text: str, field: str) -> None:
    """POST the raw JSON ``text`` as b2's goal: a 422 naming ``field``, nothing recorded or sent."""
    headers = {**AUTH, "Content-Type": "application/json"}
    _assert_refused(svc, lambda: svc.client.post("/v1/robots/b2/goals", content=text, headers=headers), field)


@pytest.mark.parametrize("body,field", BAD_GOALS, ids=[f for _, f in BAD_GOALS])
def test_bad_goal_is_422_naming_the_field_and_records_nothing(svc: App, body, field: str):
    refused_body(svc, body, field)


@pytest.mark.parametrize("text,field", RAW_BAD, ids=[f for _, f in RAW_BAD])
def test_non_finite_or_malformed_json_is_422(svc: App, text: str, field: str):
    refused_text(svc, text, field)


DUPLICATED = [
    # (a body with a duplicated key, the field named, the same body with the key given once)
    ('{"pose": [1.0, 2.0, 0.0], "mode": "park", "mode": "path"}', "mode",
     '{"pose": [1.0, 2.0, 0.0], "mode": "park"}'),
    ('{"pose": [1.0, 2.0, 0.0], "pose": [1.0, 2.0, 0.0]}', "pose", '{"pose": [1.0, 2.0, 0.0]}'),
    ('{"pose": [1.0, 2.0, 0.0], "limits": {"v_max": 0.4, "v_max": 0.5}}', "limits.v_max",
     '{"pose": [1.0, 2.0, 0.0], "limits": {"v_max": 0.4}}'),
    ('{"pose": [1.0, 2.0, 0.0], "mode": "park", "law": {"name": "eq28", "gains": {"g1": 1.0, "g1": 2.0}}}',
     "law.gains.g1",
     '{"pose": [1.0, 2.0, 0.0], "mode": "park", "law": {"name": "eq28", "gains": {"g1": 1.0}}}'),
]


@pytest.mark.parametrize("text,field,once", DUPLICATED, ids=[f for _, f, _ in DUPLICATED])
def test_a_duplicated_json_key_is_422_naming_it(svc: App, text: str, field: str, once: str):
    refused_text(svc, text, field)
    headers = {**AUTH, "Content-Type": "application/json"}
    r = svc.client.post("/v1/robots/b2/goals", content=once, headers=headers)  # positive control
    assert r.status_code == 202, r.text
    assert svc.client.delete(f"/v1/goals/{r.json()['id']}", headers=AUTH).status_code == 202  # no tracker


def test_a_duplicated_key_in_a_map_is_422_and_the_map_stays(tmp_path: Path):
    headers = {**AUTH, "Content-Type": "application/json"}
    with in_process(tmp_path) as app:
        c = app.client
        version = c.get("/v1/map", headers=AUTH).json()["version"]
        twice = '{"format": "json", "map": {"bounds": [0, 0, 9, 9], "bounds": [0, 0, 1, 1]}}'
        r = c.put("/v1/map", content=twice, headers=headers)
        assert r.status_code == 422 and r.json()["errors"][0]["field"] == "map.bounds", r.text
        assert c.get("/v1/map", headers=AUTH).json()["version"] == version
        r = c.put("/v1/map", content='{"format": "json", "map": {"bounds": [0, 0, 9, 9]}}', headers=headers)
        assert r.status_code == 200 and r.json()["version"] == version + 1, r.text


def test_every_route_with_a_body_refuses_duplicated_keys(svc: App):
    spec = svc.client.get("/openapi.json").json()
    with_body = [(m.upper(), path) for path, ops in spec["paths"].items() for m, op in ops.items()
                 if "requestBody" in op]
    assert {("POST", "/v1/robots/{robot}/goals"), ("PUT", "/v1/map")} <= set(with_body)
    headers = {**AUTH, "Content-Type": "application/json"}
    before, sent = svc.total(), len(_references(svc))
    for method, path in with_body:
        url = re.sub(r"\{[^}]+\}", "b2", path)
        r = svc.client.request(method, url, content='{"twice": 1, "twice": 2}', headers=headers)
        assert r.status_code == 422, (method, path, r.text)
        assert r.json()["errors"][0]["field"] == "twice" and "duplicate key" in r.json()["detail"], r.text
        r = svc.client.request(method, url, content='{"twice": 1}', headers=headers)  # positive control
        assert r.status_code == 422 and "duplicate" not in r.json()["detail"], (method, path, r.text)
    assert svc.total() == before and len(_references(svc)) == sent


def _label(body: dict) -> str:
    law = body.get("law", {}).get("name", "default")
    return f"{body.get('mode', 'path')}-{law}-" + "-".join(k for k in body if k not in ("mode", "law"))


@pytest.mark.parametrize("body", GOOD_GOALS, ids=[_label(b) for b in GOOD_GOALS])
def test_valid_goal_is_accepted_recorded_and_sent(svc: App, body: dict):
    before, sent = svc.total(), len(_references(svc))
    r = svc.client.post("/v1/robots/b2/goals", json=body, headers=AUTH)
    assert r.status_code == 202, r.text
    g = r.json()
    assert g["state"] == "accepted" and g["robot"] == "b2" and g["mode"] == body.get("mode", "path")
    assert svc.total() == before + 1
    assert len(_references(svc)) == sent + 1
    robot, ref = _references(svc)[-1]
    law = {"gains": {}, **body["law"]} if "law" in body else None  # omitted gains: the law's defaults
    assert robot == "b2" and isinstance(ref, Reference) and ref.goal_id == g["id"]
    assert ref.goal == pytest.approx(tuple(body["pose"])) and ref.law == law
    assert (ref.trajectory is not None) == (g["mode"] == "path")  # only path goals are planned
    if "law" in body and g["mode"] == "point":  # the law's own controlled point (eq13: d = 0)
        assert (ref.d == 0.0) if body["law"]["name"] == "eq13" else (ref.d > 0.0), ref.d
    stored = svc.client.get(f"/v1/goals/{g['id']}", headers=AUTH).json()
    assert stored["law"] == law and stored["limits"] == body.get("limits")
    assert svc.client.delete(f"/v1/goals/{g['id']}", headers=AUTH).json()["state"] == "canceled"
    sent = svc.transport.sent
    assert any(robot == "b2" and isinstance(m, Cancel) and m.goal_id == g["id"] for robot, m in sent)


@pytest.mark.parametrize("theta", [3.1416, -3.1416, 3.2, 7.0, -4.0 * math.pi - 0.5, 1.0e6, math.pi, -math.pi])
def test_a_goal_angle_as_people_write_it_is_wrapped_into_minus_pi_pi(tmp_path: Path, theta: float):
    """Any finite heading is taken modulo 2 pi into (-pi, pi]: the goal's record and its reference carry the
    wrapped angle (the same heading), and the cart is sent there."""
    with in_process(tmp_path) as svc:
        r = svc.client.post("/v1/robots/b2/goals", json={"pose": [1.0, 2.0, theta]}, headers=AUTH)
        assert r.status_code == 202, r.text
        g = r.json()
        wrapped = g["pose"][2]
        assert -math.pi < wrapped <= math.pi
        assert math.cos(wrapped - theta) == pytest.approx(1.0, abs=1e-9)  # the same heading
        assert wrapped == theta or not (-math.pi < theta <= math.pi)  # a wrapped angle is kept as it is
        _, ref = _references(svc)[-1]
        assert ref.goal_id == g["id"] and ref.goal[2] == wrapped
        assert svc.client.get(f"/v1/goals/{g['id']}", headers=AUTH).json()["pose"][2] == wrapped


def test_a_goal_preempts_the_previous_one_in_the_log(svc: App):
    a = svc.client.post("/v1/robots/b1/goals", json={"pose": [2.0, 1.5, 0.5]}, headers=AUTH).json()
    b = svc.client.post("/v1/robots/b1/goals", json={"pose": [1.0, 1.0, 0.0], "mode": "point"},
                        headers=AUTH).json()
    ga = svc.client.get(f"/v1/goals/{a['id']}", headers=AUTH).json()
    assert ga["state"] == "preempted" and ga["reason"] == "PREEMPTED" and b["id"] in ga["detail"]
    assert svc.client.get("/v1/robots/b1", headers=AUTH).json()["current_goal"] == b["id"]
    r = svc.client.get(f"/v1/goals/{b['id']}/trajectory", headers=AUTH)
    assert r.status_code == 404 and r.json()["code"] == "NO_TRAJECTORY"  # a point goal plans nothing
    tr = svc.client.get(f"/v1/goals/{a['id']}/trajectory", params={"dt": 0.2}, headers=AUTH).json()
    assert (tr["x"][0], tr["y"][0]) == pytest.approx(START[:2], abs=1e-6)
    assert (tr["x"][-1], tr["y"][-1], tr["theta"][-1]) == pytest.approx((2.0, 1.5, 0.5), abs=1e-6)
    svc.client.delete(f"/v1/goals/{b['id']}", headers=AUTH)


def test_a_failed_publish_is_503_and_the_goal_is_recorded_failed(svc: App):
    svc.transport.close()
    try:
        r = svc.client.post("/v1/robots/b1/goals", json={"pose": [1.0, 2.0, 0.0], "mode": "park"},
                            headers=AUTH)
        assert r.status_code == 503 and r.json()["code"] == "ZENOH_UNAVAILABLE", r.text
        failed = svc.client.get("/v1/goals", params={"robot": "b1", "limit": 1}, headers=AUTH).json()
        assert failed["items"][0]["state"] == "failed" and failed["items"][0]["reason"] == "ZENOH_UNAVAILABLE"
    finally:
        svc.transport.open()
    r = svc.client.post("/v1/robots/b1/goals", json={"pose": [1.0, 2.0, 0.0], "mode": "park"}, headers=AUTH)
    assert r.status_code == 202, r.text  # positive control: the same goal once the transport is back
    svc.client.delete(f"/v1/goals/{r.json()['id']}", headers=AUTH)


def test_robot_states_refuse_goals_with_their_code(svc: App):
    svc.transport.announce("mute", None)  # a liveliness token, no pose
    svc.transport.announce("gone", Pose(t=time.time(), x=0.0, y=0.0, theta=0.0), online=False)
    for robot, status, code in (("mute", 409, "POSE_STALE"), ("gone", 409, "ROBOT_OFFLINE"),
                                ("ghost", 404, "ROBOT_UNKNOWN")):
        before = svc.total()
        r = svc.client.post(f"/v1/robots/{robot}/goals", json={"pose": [0.0, 0.0, 0.0]}, headers=AUTH)
        assert (r.status_code, r.json()["code"]) == (status, code), r.text
        assert svc.total() == before


# ------------------------------------------------------------------------- queries and path params


@pytest.mark.parametrize(
    "url,params,field",
    [
        ("/v1/goals", {"state": "bogus"}, "state"),
        ("/v1/goals", {"limit": 0}, "limit"),
        ("/v1/goals", {"limit": 501}, "limit"),
        ("/v1/goals", {"offset": -1}, "offset"),
        ("/v1/goals", {"robot": "-cart"}, "robot"),
        ("/v1/goals/not-an-id", {}, "goal_id"),
        ("/v1/goals/" + "0" * 32 + "/trajectory", {"dt": 0}, "dt"),
        ("/v1/goals/" + "0" * 32 + "/trajectory", {"dt": "nan"}, "dt"),
        ("/v1/robots/b1/telemetry", {"events": "pose,gossip"}, "events"),
    ],
)
def test_bad_query_or_path_is_422_naming_it(svc: App, url: str, params: dict, field: str):
    r = svc.client.get(url, params=params, headers=AUTH)
    assert r.status_code == 422, r.text
    assert field in [e["field"] for e in r.json()["errors"]], r.json()


def test_queries_at_their_bounds_are_answered(svc: App):
    for params in ({"state": "accepted"}, {"limit": 1}, {"limit": 500}, {"offset": 0}, {"robot": "b1"}):
        assert svc.client.get("/v1/goals", params=params, headers=AUTH).status_code == 200, params
    r = svc.client.get("/v1/goals/" + "0" * 32 + "/trajectory", params={"dt": 0.01}, headers=AUTH)
    assert r.status_code == 404 and r.json()["code"] == "GOAL_NOT_FOUND"  # valid: it went to the log


def _robot_url(robot: str) -> str:
    return "/v1/robots/" + quote(robot, safe="")


def _wire_accepts(robot: str) -> bool:
    try:
        validate_robot_id(robot)
    except ProtocolError:
        return False
    return True


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(robot=st.from_regex(ROBOT_ID_PATTERN, fullmatch=True).filter(lambda r: r not in RESERVED_ROBOT_IDS))
def test_get_robot_takes_every_id_the_wire_accepts(svc: App, robot: str):
    assert _wire_accepts(robot)
    r = svc.client.get(_robot_url(robot), headers=AUTH)
    assert r.status_code in (200, 404), r.text
    assert r.status_code == 200 or r.json()["code"] == "ROBOT_UNKNOWN"


_NOT_IDS = st.one_of(
    st.text(min_size=1, max_size=70),
    st.from_regex(r"\A[-.][A-Za-z0-9_.\-]{0,10}\Z"),  # a leading - or . (taken for a flag / hidden)
    st.from_regex(r"\A[A-Za-z0-9_][A-Za-z0-9_.\-]{64,70}\Z"),  # too long
    st.sampled_from(sorted(RESERVED_ROBOT_IDS)),
).filter(lambda r: "/" not in r and r not in (".", "..") and not _wire_accepts(r))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(robot=_NOT_IDS)
def test_get_robot_refuses_every_id_the_wire_refuses(svc: App, robot: str):
    r = svc.client.get(_robot_url(robot), headers=AUTH)
    assert r.status_code == 422, (robot, r.text)
    assert r.json()["errors"][0]["field"] == "robot"


def test_robot_id_examples_both_ways(svc: App):
    assert svc.client.get("/v1/robots/b1", headers=AUTH).status_code == 200
    assert svc.client.get("/v1/robots/cart-1.a_b", headers=AUTH).json()["code"] == "ROBOT_UNKNOWN"
    assert svc.client.get("/v1/robots/" + "A" * 64, headers=AUTH).status_code == 404
    for bad in ("-cart", ".cart", "A" * 65, "a*b", "a b", "cart\n", *RESERVED_ROBOT_IDS):
        r = svc.client.get(_robot_url(bad), headers=AUTH)
        assert r.status_code == 422 and r.json()["errors"][0]["field"] == "robot", (bad, r.text)
    r = svc.client.post("/v1/robots/alive/goals", json={"pose": [0.0, 0.0, 0.0]}, headers=AUTH)
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "robot"


# ----------------------------------------------------------------------------------------- auth


def test_auth_required_on_mutations_and_reads(tmp_path: Path):
    with in_process(tmp_path) as app:
        c = app.client
        for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": "Basic abc"}):
            r = c.post("/v1/robots/b1/goals", json={"pose": [1.0, 1.0, 0.0]}, headers=headers)
            assert r.status_code == 401 and r.json()["code"] == "UNAUTHORIZED", r.text
            assert r.headers["www-authenticate"] == "Bearer"
            map_body = {"format": "json", "map": {"bounds": [0, 0, 1, 1]}}
            assert c.put("/v1/map", json=map_body, headers=headers).status_code == 401
            assert c.delete("/v1/goals/" + "0" * 32, headers=headers).status_code == 401
            assert c.get("/v1/goals", headers=headers).status_code == 401
            assert c.get("/v1/robots/b1/telemetry", headers=headers).status_code == 401
        assert c.get("/v1/goals", params={"token": TOKEN}).status_code == 401  # a token never goes in a URL
        assert c.post("/v1/telemetry/ticket").status_code == 401
        assert c.delete("/v1/goals/" + "0" * 32, headers=AUTH).json()["code"] == "GOAL_NOT_FOUND"
        assert c.get("/healthz").status_code == 200 and c.get("/metrics").status_code == 200  # always open


def test_tickets_open_the_streams_only(tmp_path: Path):
    with in_process(tmp_path) as app:
        c = app.client

        def ticket() -> str:
            return c.post("/v1/telemetry/ticket", headers=AUTH).json()["ticket"]

        # the SSE stream takes a ticket (for a robot never seen: past the access check, 404)
        t = ticket()
        assert c.get("/v1/robots/zz/telemetry", params={"ticket": t}).json()["code"] == "ROBOT_UNKNOWN"
        assert c.get("/v1/robots/zz/telemetry", params={"ticket": t}).status_code == 401  # once only
        for url in ("/v1/goals", "/v1/robots", "/v1/robots/b1", "/v1/traffic", "/v1/map"):
            assert c.get(url, headers=AUTH).status_code == 200, url  # positive control
            r = c.get(url, params={"ticket": ticket()})
            assert r.status_code == 401 and r.json()["code"] == "UNAUTHORIZED", (url, r.text)
        chained = c.post("/v1/telemetry/ticket", params={"ticket": ticket()})
        assert chained.status_code == 401  # a ticket does not buy a ticket


def test_trusted_proxies_are_addresses_or_networks():
    assert Settings().trusted_proxies == []  # believe no forwarded header by default
    assert Settings(trusted_proxies=["10.0.0.5", "10.1.0.7/24", "::1"]).trusted_proxies == [
        "10.0.0.5", "10.1.0.0/24", "::1"]  # written as uvicorn reads them
    for bad in ("proxy.example", "10.0.0.300", "*"):
        with pytest.raises(ValidationError, match="trusted_proxies"):
            Settings(trusted_proxies=[bad])


def test_bad_tokens_never_lock_out_the_holder(tmp_path: Path):
    """Bad tokens from the holder's address throttle that address, but not the token: the holder still
    submits, reads and cancels."""
    with in_process(tmp_path, auth_fail_limit=3) as app:
        c = app.client
        bad = {"Authorization": "Bearer wrong"}
        assert [c.get("/v1/goals", headers=bad).status_code for _ in range(3)] == [401, 401, 401]
        for attempt in (lambda: c.get("/v1/goals", headers=bad),
                        lambda: c.post("/v1/robots/b1/goals", json={"pose": [1.0, 1.0, 0.0]}, headers=bad),
                        lambda: c.delete("/v1/goals/" + "0" * 32, headers=bad)):
            r = attempt()
            assert r.status_code == 429 and r.json()["code"] == "TOO_MANY_FAILURES", r.text
            assert int(r.headers["retry-after"]) >= 1
        r = c.post("/v1/robots/b1/goals", json={"pose": [2.0, 1.0, 0.0]}, headers=AUTH)
        assert r.status_code == 202, r.text
        goal = r.json()["id"]
        assert c.get(f"/v1/goals/{goal}", headers=AUTH).status_code == 200
        assert c.get("/v1/goals", headers=bad).status_code == 429  # still throttled in between
        r = c.delete(f"/v1/goals/{goal}", headers=AUTH)
        assert r.status_code == 202 and r.json()["state"] == "canceled", r.text  # no tracker to confirm it
        assert app.transport.sent and isinstance(app.transport.sent[-1][1], Cancel)


def test_open_reads_and_no_token(tmp_path: Path):
    with in_process(tmp_path, open_reads=True, token=None) as app:
        assert app.client.get("/v1/goals").status_code == 200
        assert app.client.get("/v1/robots").status_code == 200
        r = app.client.post("/v1/robots/b1/goals", json={"pose": [0, 0, 0]}, headers=AUTH)
        assert r.status_code == 401 and "no token configured" in r.json()["detail"]


# ------------------------------------------------------------------------------------------- map


def test_map_put_validated_before_it_replaces_the_map(tmp_path: Path):
    yaml_text = (ROOT / "examples" / "maps" / "room.yaml").read_text()
    img = base64.b64encode((ROOT / "examples" / "maps" / "room.pgm").read_bytes()).decode()
    with in_process(tmp_path) as app:
        c = app.client
        doc = {"bounds": [-5.0, -5.0, 5.0, 5.0], "obstacles": [{"circle": [2.0, 2.0, 0.5]}]}
        m = c.put("/v1/map", json={"format": "json", "map": doc}, headers=AUTH).json()
        assert m["format"] == "json" and m["version"] == 1 and m["map"] == doc
        assert m["summary"]["circles"] == 1
        m2 = c.put("/v1/map", json={"format": "ros", "yaml": yaml_text, "image": img}, headers=AUTH).json()
        assert m2["format"] == "ros" and m2["version"] == 2 and m2["image"] == img
        for body, field in [
            ({"format": "json", "map": {"bounds": [0, 0, -1, 1]}}, "map.bounds"),
            ({"format": "json", "map": {"bounds": [0, 0, 1, 1], "walls": []}}, "map.walls"),
            ({"format": "ros", "yaml": yaml_text, "image": "@@not base64@@"}, "image"),
            ({"format": "ros", "yaml": "image: x.pgm\norigin: [0, 0, 0]\n", "image": img}, "map.resolution"),
            ({"format": "ros", "yaml": yaml_text, "image": base64.b64encode(b"GIF89a").decode()}, "image"),
            ({"format": "svg", "map": {}}, "format"),
            ({"format": "json"}, "json.map"),
        ]:
            r = c.put("/v1/map", json=body, headers=AUTH)
            assert r.status_code == 422, (body, r.text)
            assert r.json()["code"] in ("VALIDATION_ERROR", "MAP_INVALID")
            fields = [e["field"] for e in r.json()["errors"]]
            assert any(f.startswith(field) or field in f for f in fields), r.json()
        assert c.get("/v1/map", headers=AUTH).json()["version"] == 2


def test_planning_refusals_in_process_record_nothing(tmp_path: Path):
    room = json.loads((ROOT / "examples" / "maps" / "warehouse.json").read_text())
    with in_process(tmp_path) as app:
        c = app.client
        assert c.put("/v1/map", json={"format": "json", "map": room}, headers=AUTH).status_code == 200
        r = c.post("/v1/robots/b1/goals", json={"pose": [3.3, 2.0, 0.0]}, headers=AUTH)  # in the wall
        assert (r.status_code, r.json()["code"]) == (422, "GOAL_IN_COLLISION"), r.text
        assert app.total() == 0 and app.transport.sent == []
        r = c.post("/v1/robots/b1/goals", json={"pose": [2.0, 1.5, 0.0]}, headers=AUTH)
        assert r.status_code == 202, r.text  # positive control: a free goal in the same map
        assert 'refcart_plan_seconds_count{outcome="GOAL_IN_COLLISION"} 1.0' in c.get("/metrics").text


# ------------------------------------------------------------------------------- the error tree


EXPECTED_STATUS = {
    errors.ServiceError: 500, errors.Unauthorized: 401, errors.NotFound: 404, errors.RobotUnknown: 404,
    errors.GoalNotFound: 404, errors.NoTrajectory: 404, errors.Conflict: 409, errors.RobotOffline: 409,
    errors.PoseStale: 409, errors.GoalNotActive: 409, errors.GoalOccupied: 409, errors.RobotBusy: 409,
    errors.NotPausable: 409,
    errors.InvalidRequest: 422,
    errors.LawInvalid: 422, errors.LimitAboveTracker: 422, errors.ReferenceTooLarge: 422,
    errors.MapInvalid: 422, errors.Unavailable: 503, errors.PlannerUnavailable: 503,
    errors.TransportUnavailable: 503, errors.ServiceLate: 503, errors.PlanTimeout: 504,
    errors.StorageFull: 507,
}


def _subclasses(cls: type) -> set[type]:
    return {cls} | {s for c in cls.__subclasses__() for s in _subclasses(c)}


def test_every_service_error_has_its_one_status():
    classes = _subclasses(errors.ServiceError) - {errors.PlanningFailed}
    assert classes == set(EXPECTED_STATUS)  # a new error class needs its status decided here too
    for cls, status in EXPECTED_STATUS.items():
        exc = cls("x", field="f") if issubclass(cls, errors.InvalidRequest) else cls("x")
        assert http_status(exc) == status, cls
    for code, status in (("START_IN_COLLISION", 409), ("NO_PATH_FOUND", 422), ("REFERENCE_TOO_LONG", 422),
                         ("A_NEW_CODE", 422)):
        exc = errors.PlanningFailed(code, "x")
        assert (exc.code, http_status(exc)) == (code, status)
    assert len({c.code for c in classes}) == len(classes)  # one code per class


# ---------------------------------------------------------------------------------- pipeline steps


def test_check_law_takes_d_from_the_catalogue():
    from control.catalogue import LAWS

    eq13 = checks.check_law(Mode.POINT, LawIn(name="eq13"))
    eq14 = checks.check_law(Mode.POINT, LawIn(name="eq14"))
    assert eq13.d == LAWS["eq13"].default_d == 0.0 and eq14.d == LAWS["eq14"].default_d > 0.0
    assert checks.check_law(Mode.PATH, LawIn(name="eq28")).d is None  # tracking: the tracker's d
    assert checks.check_law(Mode.PARK, None) == checks.LawChoice(None, None)
    with pytest.raises(errors.LawInvalid) as e:
        checks.check_law(Mode.PARK, LawIn(name="eq13"))
    assert e.value.field == "law.name"
    needs = [n for n, info in LAWS.items() if info.needs_design_point]
    assert needs  # the catalogue flags the linear laws
    for name in needs:
        with pytest.raises(errors.LawInvalid) as e:
            checks.check_law(Mode.PARK, LawIn(name=name))
        assert e.value.field == "law.gains"
        design = {"v_r": 0.3} if name == "eq25" else _DESIGN  # eq25 is scheduled on v_r alone
        assert checks.check_law(Mode.PARK, LawIn(name=name, gains=design)).spec["name"] == name


def test_plan_request_is_typed_frozen_and_pickles():
    body = GoalIn.model_validate({"pose": [2.0, 1.0, 0.5], "limits": {"v_max": 0.4}})
    goal = checks.check_goal("b1", body, (0.05, 0.1))
    req = plan_request(goal, START, ("/maps/m.json", 3), Settings(turning_radius=0.5))
    assert req == PlanRequest(START, (2.0, 1.0, 0.5), ("/maps/m.json", 3), Limits(v_max=0.4), 0.5,
                              Settings().plan_time_budget, max_duration=Settings().reference_duration_cap())
    assert pickle.loads(pickle.dumps(req)) == req
    with pytest.raises(FrozenInstanceError):
        req.time_budget = 1.0
    assert goal.tolerance == (0.05, 0.1) and goal.limits == {"v_max": 0.4}


# ------------------------------------------------------------------------------------ HTTP guard


def test_the_app_is_behind_the_guard(svc: App):
    c = svc.client
    before = svc.total()
    big = {"pose": [1.0, 1.0, 0.0], "pad": "x" * (2 << 20)}  # over the 1 MiB default body limit
    r = c.post("/v1/robots/b1/goals", json=big, headers=AUTH)
    assert r.status_code == 413 and r.json()["code"] == "BODY_TOO_LARGE"
    r = c.post("/v1/robots/b1/goals", json=big)  # no token: refused before the body
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    assert svc.total() == before  # nothing recorded
    for path in ("/healthz", "/v1/goals", "/docs"):
        r = c.get(path, headers=AUTH)
        assert r.status_code == 200, path
        assert r.headers["x-frame-options"] == "DENY" and "frame-ancestors 'none'" in r.headers[
            "content-security-policy"]
    assert "/docs/assets/swagger-ui-bundle.js" in c.get("/docs").text  # served locally
    assert c.get("/docs/assets/swagger-ui-bundle.js").status_code == 200


def test_fake_trackers_cannot_grow_the_stats_or_the_metric_labels(tmp_path: Path):
    stats = {"window": 10, "rate": 50.0, "ticks": 1, "overruns": 0, "carts": 0, "active": 0,
             "tick_p50": 0.001, "tick_p99": 0.002, "tick_max": 0.003, "jitter_p50": 0.0, "jitter_p99": 0.0}
    with in_process(tmp_path, max_trackers=8) as app:
        app.runtime.events.on_event("stats", "real-tracker", stats)
        text = app.client.get("/metrics").text
        assert 'tracker="real-tracker"' in text  # positive control: one tracker is a label set
        for i in range(5000):
            app.runtime.events.on_event("stats", f"evil-{i}", stats)
        text = app.client.get("/metrics").text
        lines = [line for line in text.splitlines() if 'tracker="' in line]
        labels = {line.split('tracker="')[1].split('"')[0] for line in lines}
        assert len(labels) == 8 and len(app.runtime.events.tracker_stats) == 8
        assert "refcart_trackers_dropped_total 4993.0" in text
