"""A goal's planning options (timing, reversing, reverse_penalty, cusp_penalty) end to end in process: the
real app and planner (OMPL/Ruckig in this process) behind ``app.dependency_overrides[get_runtime]``, as in
test_api_validation.

Refused values are 422 naming the field with nothing recorded or sent; each has an accepted twin one edit
away.  Accepted options reach the planner (the reference's timing, no reverse metre when reversing is
forbidden) and the goal's record (``trajectory.planning``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path

import pytest
from test_api_validation import AUTH, START, App, in_process, refused_body, refused_text

from harness import ROOT
from planner.paths.cost import MAX_PENALTY, Reversing
from planner.paths.costaware import Timing as PlannerTiming
from service.api.schemas import PLAN_OPTIONS, GoalIn
from service.goals import checks
from service.goals.plan import plan_request
from service.settings import Settings
from wire.payloads import Pose, Reference

pytestmark = pytest.mark.unit

BEHIND = [START[0] + 1.5, START[1] + 2.0, math.pi]  # beside the start, heading back (tests/planner)


@pytest.fixture(scope="module")
def svc(tmp_path_factory) -> Iterator[App]:
    with in_process(tmp_path_factory.mktemp("plan-options")) as app:
        # b1 out of b2's way (they start at the same pose): no traffic holds in b2's references (not too
        # far either: the traffic replan's planning map spans every cart)
        app.transport.announce("b1", Pose(t=0.0, x=-3.0, y=-3.0, theta=0.0))
        yield app


def _planned(doc: dict) -> dict:
    """The planner's own document of a reference (the base of one the traffic schedule held)."""
    return doc["base"] if doc.get("timing") == "held" else doc


def _goal(**opts) -> dict:
    return {"pose": BEHIND, **opts}


BAD = [
    # (body, field named in the 422)
    (_goal(timing="fast"), "timing"),  # unknown enum
    (_goal(timing="CC"), "timing"),  # names are lower case
    (_goal(timing=1), "timing"),  # wrong type
    (_goal(reversing="backwards"), "reversing"),
    (_goal(reversing=True), "reversing"),
    (_goal(reversing=["forbidden"]), "reversing"),
    (_goal(reverse_penalty=-1.0), "reverse_penalty"),  # negative
    (_goal(reverse_penalty=0.5), "reverse_penalty"),  # a reverse metre cheaper than a forward one
    (_goal(reverse_penalty=MAX_PENALTY * 10), "reverse_penalty"),  # huge
    (_goal(reverse_penalty="2"), "reverse_penalty"),  # string for a number
    (_goal(reverse_penalty=True), "reverse_penalty"),  # boolean for a number
    (_goal(cusp_penalty=-0.1), "cusp_penalty"),
    (_goal(cusp_penalty=1e9), "cusp_penalty"),
    (_goal(cusp_penalty=None, timing="cc", reversing="allowed", reverse_penalty=3.0), "reverse_penalty"),
    (_goal(reversing="forbidden", cusp_penalty=2.0), "cusp_penalty"),  # unused penalty: refused
    ({"pose": BEHIND, "mode": "park", "timing": "cc"}, "timing"),  # park and point goals plan no path
    ({"pose": BEHIND, "mode": "point", "reversing": "forbidden"}, "reversing"),
    ({"pose": BEHIND, "mode": "park", "reverse_penalty": 2.0}, "reverse_penalty"),
]
RAW_BAD = [
    ('{"pose": [1.0, 2.0, 0.0], "reverse_penalty": NaN}', "reverse_penalty"),
    ('{"pose": [1.0, 2.0, 0.0], "reverse_penalty": Infinity}', "reverse_penalty"),
    ('{"pose": [1.0, 2.0, 0.0], "cusp_penalty": -Infinity}', "cusp_penalty"),
    ('{"pose": [1.0, 2.0, 0.0], "cusp_penalty": 1e400}', "cusp_penalty"),
]


@pytest.mark.parametrize("body,field", BAD, ids=[f"{f}-{i}" for i, (_, f) in enumerate(BAD)])
def test_bad_option_is_422_naming_the_field_and_records_nothing(svc: App, body: dict, field: str):
    refused_body(svc, body, field)


@pytest.mark.parametrize("text,field", RAW_BAD, ids=[f"{f}-{i}" for i, (_, f) in enumerate(RAW_BAD)])
def test_non_finite_penalty_is_422_naming_the_field(svc: App, text: str, field: str):
    refused_text(svc, text, field)


def _accepted(svc: App, body: dict) -> tuple[dict, Reference]:
    sent = len(svc.transport.sent)
    r = svc.client.post("/v1/robots/b2/goals", json=body, headers=AUTH)
    assert r.status_code == 202, r.text
    g = r.json()
    mine = [(robot, m) for robot, m in svc.transport.sent[sent:] if m.goal_id == g["id"]]
    assert len(mine) == 1, mine  # (the earlier goals' cancels are still sent: no tracker confirms them)
    robot, ref = mine[0]
    assert robot == "b2" and isinstance(ref, Reference) and ref.goal_id == g["id"]
    stored = svc.client.get(f"/v1/goals/{g['id']}", headers=AUTH).json()
    assert stored["trajectory"] == g["trajectory"]  # the record shows what the answer showed
    assert svc.client.delete(f"/v1/goals/{g['id']}", headers=AUTH).status_code == 202  # no tracker confirms
    return g, ref


GOOD = [
    # (body, the record's planning, the reference's timing): each is one edit from a refused body above
    (_goal(), {"timing": "cc", "reversing": "quickest", "reverse_penalty": 2.0, "cusp_penalty": 1.0},
     "cc"),
    (_goal(timing="rs_exact"),
     {"timing": "rs_exact", "reversing": "quickest", "reverse_penalty": 2.0, "cusp_penalty": 1.0},
     "rs_exact"),
    (_goal(reversing="allowed"),
     {"timing": "cc", "reversing": "allowed", "reverse_penalty": None, "cusp_penalty": None}, "cc"),
    (_goal(reversing="forbidden", timing="rs_exact"),
     {"timing": "rs_exact", "reversing": "forbidden", "reverse_penalty": None, "cusp_penalty": None},
     "rs_exact"),
    (_goal(reverse_penalty=1.0, cusp_penalty=0.0),  # the bounds themselves
     {"timing": "cc", "reversing": "quickest", "reverse_penalty": 1.0, "cusp_penalty": 0.0}, "cc"),
    (_goal(reversing="penalised", reverse_penalty=MAX_PENALTY, cusp_penalty=MAX_PENALTY),
     {"timing": "cc", "reversing": "penalised", "reverse_penalty": MAX_PENALTY, "cusp_penalty": MAX_PENALTY},
     "cc"),
    (_goal(reversing="forward_first", reverse_penalty=3.0),  # its fallback is penalised: the penalties apply
     {"timing": "cc", "reversing": "forward_first", "reverse_penalty": 3.0, "cusp_penalty": 1.0}, "cc"),
]


@pytest.mark.parametrize("body,planning,timing", GOOD, ids=[str(i) for i in range(len(GOOD))])
def test_options_reach_the_planner_and_the_record(svc: App, body: dict, planning: dict, timing: str):
    g, ref = _accepted(svc, body)
    assert g["trajectory"]["planning"] == planning
    doc = _planned(ref.trajectory)
    assert doc["timing"] == timing
    if timing == "cc":  # the curvature-continuous reference carries the cost model it was planned with
        assert doc["plan"]["reversing"] == planning["reversing"]
    rev, cusps = g["trajectory"]["reverse_length"], g["trajectory"]["cusps"]
    assert rev >= 0.0 and cusps == len(doc["cusps"])
    if planning["reversing"] == "forbidden":
        assert rev == 0.0 and cusps == 0 and all(s["direction"] > 0 for s in doc["segments"])


def test_reversing_changes_the_plan(svc: App):
    # positive control of the figures above: allowed reverses to this goal, forbidden and the default do not
    allowed, _ = _accepted(svc, _goal(reversing="allowed"))
    assert allowed["trajectory"]["reverse_length"] > 0.5 and allowed["trajectory"]["cusps"] >= 1
    for body in (_goal(), _goal(reversing="forbidden")):
        g, _ = _accepted(svc, body)
        assert g["trajectory"]["reverse_length"] == 0.0, body
        assert g["trajectory"]["length"] > allowed["trajectory"]["length"]


def test_park_and_point_goals_record_no_planning(svc: App):
    for mode in ("park", "point"):
        g, ref = _accepted(svc, {"pose": BEHIND, "mode": mode})
        assert ref.trajectory is None and g["trajectory"]["planning"] is None, g


DEAD_END = json.loads((ROOT / "examples/maps/dead-end.json").read_text())  # the planner tests' dead end


def test_forbidden_reversing_without_forward_path_is_no_path_found_saying_so(tmp_path: Path):
    with in_process(tmp_path, plan_time_budget=3.0) as app:
        c = app.client
        assert c.put("/v1/map", json={"format": "json", "map": DEAD_END}, headers=AUTH).status_code == 200
        app.transport.announce("b2", None, online=False)  # out of the way: only b1 is in the corridor
        # b1 faces the closed end; the goal is behind it, heading back: no forward-only way turns round
        app.transport.announce("b1", Pose(t=0.0, x=4.5, y=1.5, theta=0.0))
        goal = {"pose": [1.0, 1.5, math.pi]}
        r = c.post("/v1/robots/b1/goals", json={**goal, "reversing": "forbidden"}, headers=AUTH)
        assert r.status_code == 422, r.text
        d = r.json()
        assert d["code"] == "NO_PATH_FOUND" and "reversing is forbidden" in d["detail"], d
        assert app.total() == 0 and app.transport.sent == []  # nothing recorded, nothing sent
        # positive control: the default (quickest) finds no forward path either and takes the
        # penalised one
        r = c.post("/v1/robots/b1/goals", json=goal, headers=AUTH)
        assert r.status_code == 202, r.text
        tr = r.json()["trajectory"]
        assert tr["planning"]["reversing"] == "quickest"
        assert tr["reverse_length"] > 0.0 and tr["cusps"] >= 1


def test_the_figures_are_those_of_the_published_path_when_traffic_replans(tmp_path: Path):
    # an idle cart 0.73 m ahead (tests/service/test_traffic_admission.py): the goal is replanned around it
    # (today with a cusp and 0.24 m backwards, where the first plan drove straight through b1)
    with in_process(tmp_path) as app:
        app.transport.announce("b1", Pose(t=0.0, x=START[0] + 0.73, y=START[1], theta=0.0))
        goal = {"pose": [START[0] + 2.5, START[1], 0.0]}
        r = app.client.post("/v1/robots/b2/goals", json=goal, headers=AUTH)
        assert r.status_code == 202, r.text
        tr = r.json()["trajectory"]
        doc = _planned(app.transport.sent[-1][1].trajectory)
        rs = doc["reeds_shepp"]["segments"]
        assert doc["length"] > 2.55  # positive control: it went round b1, not through
        assert tr["length"] == pytest.approx(doc["length"]) and tr["cusps"] == len(doc["cusps"])
        assert tr["reverse_length"] == pytest.approx(sum(s["length"] for s in rs if s["direction"] < 0))


# ------------------------------------------------------------------------------------------ units


def test_the_service_names_are_the_planners():
    assert GoalIn.model_fields["timing"].annotation == PlannerTiming | None  # the planner's own enum
    assert PLAN_OPTIONS == ("timing", "reversing", "reverse_penalty", "cusp_penalty")
    body = GoalIn.model_validate({"pose": [2.0, 1.0, 0.5], "reversing": "forbidden", "timing": "rs_exact"})
    goal = checks.check_goal("b1", body, (0.05, 0.1))
    req = plan_request(goal, START, None, Settings())
    assert (req.timing, req.reversing, req.reverse_penalty, req.cusp_penalty) == ("rs_exact", "forbidden",
                                                                                    None, None)
    assert goal.planning.reversing is Reversing.FORBIDDEN


def test_openapi_documents_the_options(svc: App):
    doc = svc.client.get("/openapi.json").json()
    props = doc["components"]["schemas"]["GoalIn"]["properties"]
    assert set(PLAN_OPTIONS) <= set(props)
    schemas = doc["components"]["schemas"]
    assert schemas["Timing"]["enum"] == ["cc", "rs_exact"]
    assert schemas["Reversing"]["enum"] == ["allowed", "penalised", "forbidden", "forward_first", "quickest"]
    assert "pose" in props and "speed" not in props  # positive and negative control of the lookup
