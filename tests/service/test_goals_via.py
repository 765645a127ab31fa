"""Through-pose goals (``via``) in process: the real app and planner behind
``app.dependency_overrides[get_runtime]``, as in test_api_validation.

Refused vias are 422 naming the field (``via``, ``via.<k>``, ``via.<k>.pose``) with nothing recorded or sent,
each with an accepted twin one edit away; an accepted goal's reference passes every via at speed and its
record says where (``trajectory.via``); the progress counts the vias passed.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import numpy as np
import pytest
from test_api_validation import AUTH, START, App, in_process, refused_body, refused_text
from test_goals_plan_options import _accepted

from planner.reference.codec import from_json
from planner.via import MAX_VIAS
from service.goals.progress import with_via_passed
from wire.payloads import Pose

pytestmark = pytest.mark.unit

GOAL = [START[0] + 6.0, START[1], 0.0]  # [m, m, rad] 6 m ahead of b2
VIAS = [[START[0] + 2.0, START[1] + 1.0, 0.5], [START[0] + 4.0, START[1] + 1.5],
        {"pose": [START[0] + 5.0, START[1] + 0.5, -0.5], "tolerance": [0.1, 0.2]}]
#: A map with a wall across y = 6 .. 7: a via inside it is in collision, one beyond it is out of bounds.
WALLED = {"bounds": [-5.0, -5.0, 15.0, 10.0],
          "obstacles": [{"polygon": [[-5.0, 6.0], [15.0, 6.0], [15.0, 7.0], [-5.0, 7.0]]}]}


@pytest.fixture(scope="module")
def svc(tmp_path_factory) -> Iterator[App]:
    with in_process(tmp_path_factory.mktemp("via")) as app:
        app.transport.announce("b1", Pose(t=0.0, x=-3.0, y=-3.0, theta=0.0))  # out of b2's way
        yield app


BAD = [
    # (body, field named in the 422)
    ({"pose": GOAL, "via": [[1.0, 2.0, 0.0]] * (MAX_VIAS + 1)}, "via"),  # too many
    ({"pose": GOAL, "via": {"pose": [1.0, 2.0]}}, "via"),  # not a list
    ({"pose": GOAL, "via": [[1.0]]}, "via.0.pose"),  # too short
    ({"pose": GOAL, "via": [[2.0, 2.0, 0.0], [1.0, 2.0, 0.0, 1.0]]}, "via.1.pose"),  # too long
    ({"pose": GOAL, "via": [["1", 2.0]]}, "via.0.pose"),  # a string for a number
    ({"pose": GOAL, "via": [[1.0, 2e6]]}, "via.0.pose"),  # absurd
    ({"pose": GOAL, "via": [{"pose": [2.0, 2.0], "tolerance": [0.0]}]}, "via.0.tolerance"),
    ({"pose": GOAL, "via": [{"pose": [2.0, 2.0], "tolerance": [0.1, 4.0]}]}, "via.0.tolerance"),
    ({"pose": GOAL, "via": [{"pose": [2.0, 2.0], "speed": 1.0}]}, "via.0.speed"),  # unknown key
    ({"pose": GOAL, "mode": "park", "via": [[2.0, 2.0]]}, "via"),  # park and point goals plan no path
    # speed caps per leg: one more than the vias, each a speed within the schema's range, path goals only
    ({"pose": GOAL, "via": VIAS, "leg_v_max": [0.3, 0.3, 0.3]}, "leg_v_max"),  # three for four legs
    ({"pose": GOAL, "leg_v_max": [0.3, 0.3]}, "leg_v_max"),  # two for one leg
    ({"pose": GOAL, "leg_v_max": []}, "leg_v_max"),
    ({"pose": GOAL, "via": VIAS[:1], "leg_v_max": [None, 0.001]}, "leg_v_max.1"),  # below the floor
    ({"pose": GOAL, "via": VIAS[:1], "leg_v_max": [None, "0.3"]}, "leg_v_max.1"),
    ({"pose": GOAL, "via": VIAS[:1], "leg_v_max": [None, 1e9]}, "leg_v_max.1"),
    ({"pose": GOAL, "mode": "point", "leg_v_max": [0.3]}, "leg_v_max"),
]
RAW_BAD = [
    ('{"pose": [7.0, 1.0, 0.0], "via": [[3.0, NaN, 0.0]]}', "via.0.pose"),
    ('{"pose": [7.0, 1.0, 0.0], "leg_v_max": [NaN]}', "leg_v_max.0"),
    ('{"pose": [7.0, 1.0, 0.0], "via": [[3.0, 1.0, Infinity]]}', "via.0.pose"),
]


@pytest.mark.parametrize("body,field", BAD, ids=[f"{f}-{i}" for i, (_, f) in enumerate(BAD)])
def test_bad_via_is_422_naming_the_field_and_records_nothing(svc: App, body: dict, field: str):
    refused_body(svc, body, field)


@pytest.mark.parametrize("text,field", RAW_BAD, ids=[f"{f}-{i}" for i, (_, f) in enumerate(RAW_BAD)])
def test_non_finite_via_is_422_naming_the_field(svc: App, text: str, field: str):
    refused_text(svc, text, field)


def _accept(svc: App, body: dict) -> tuple[dict, object]:
    """The accepted goal (one reference sent, its record as answered, canceled after) and the planner's
    reference it was sent with."""
    g, msg = _accepted(svc, body)
    return g, from_json(msg.trajectory)


def test_a_goal_through_three_vias_passes_each_at_speed_and_records_where(svc: App):
    g, ref = _accept(svc, {"pose": GOAL, "via": VIAS})
    via = g["trajectory"]["via"]
    assert [v["pose"] for v in via] == [VIAS[0], VIAS[1], VIAS[2]["pose"]]  # [x, y]: position only
    assert [v["tolerance"] for v in via] == [[0.05, pytest.approx(math.radians(5))], [0.05], [0.1, 0.2]]
    assert all(0 < a["t"] < b["t"] for a, b in zip(via[:-1], via[1:], strict=True))
    # the reference itself (the one sent to the tracker) passes each via, in order, moving
    t = np.linspace(0.0, float(ref.duration), 20001)
    smp = ref.sample(t)
    for v in via:
        k = int(np.argmin(np.abs(t - v["t"])))
        assert math.hypot(smp.x[k] - v["pose"][0], smp.y[k] - v["pose"][1]) <= v["tolerance"][0]
        if len(v["pose"]) == 3:
            d = math.remainder(float(smp.theta[k]) - v["pose"][2], 2 * math.pi)
            assert abs(d) <= v["tolerance"][1]
        assert abs(smp.v[k]) > 0.05  # [m/s] at speed: no stop at a via
    inner = (t > 0.5) & (t < float(ref.duration) - 0.5)
    assert np.abs(smp.v[inner]).min() > 0.0 and not ref.cusps  # never at rest between start and goal
    # positive control: the same goal without vias misses them
    g0, ref0 = _accept(svc, {"pose": GOAL})
    p0 = ref0.sample(np.linspace(0.0, float(ref0.duration), 2001))
    assert min(np.hypot(p0.x - VIAS[1][0], p0.y - VIAS[1][1])) > 0.5
    assert g0["trajectory"]["via"] is None


def test_an_unreachable_via_is_a_422_naming_it(tmp_path):
    with in_process(tmp_path) as svc:
        r = svc.client.put("/v1/map", json={"format": "json", "map": WALLED}, headers=AUTH)
        assert r.status_code == 200, r.text
        first = [3.0, 2.0, 0.0]
        _refused_by_planner(svc, [first, [4.0, 6.5, 0.0]], "via.1", "GOAL_IN_COLLISION")  # in the wall
        _refused_by_planner(svc, [first, [4.0, 12.0, 0.0]], "via.1", "OUT_OF_BOUNDS")
        _refused_by_planner(svc, [first, [4.0, 8.5, 0.0]], "via.1", "NO_PATH_FOUND")  # beyond the wall
        # positive control: the via moved to the near side of the wall
        r = svc.client.post("/v1/robots/b2/goals", json={"pose": GOAL, "via": [first, [4.0, 4.5, 0.0]]},
                            headers=AUTH)
        assert r.status_code == 202, r.text


def _refused_by_planner(svc: App, via: list, field: str, code: str) -> None:
    before = svc.total()
    r = svc.client.post("/v1/robots/b2/goals", json={"pose": GOAL, "via": via}, headers=AUTH)
    assert r.status_code == 422, r.text
    d = r.json()
    assert d["code"] == code and [e["field"] for e in d["errors"]] == [field], d
    assert svc.total() == before


def test_progress_counts_the_vias_the_reference_has_passed():
    summary = {"length": 10.0, "via": [{"s": 2.0}, {"s": 5.0}, {"s": 8.0}]}
    assert with_via_passed({"distance_left": 10.0}, summary)["via_passed"] == 0
    assert with_via_passed({"distance_left": 7.99}, summary)["via_passed"] == 1
    assert with_via_passed({"distance_left": 2.5}, summary)["via_passed"] == 2
    assert with_via_passed({"distance_left": 0.0}, summary)["via_passed"] == 3
    assert "via_passed" not in with_via_passed({"distance_left": 1.0}, {"length": 10.0, "via": None})


def test_a_position_only_via_is_kept_through_a_replan_around_a_standing_cart(tmp_path):
    """b1 stands on the straight way to the goal: the plan is replanned around it (its keepout on a local
    map that keeps every via's footprint free, a position-only one at its bisector heading)."""
    with in_process(tmp_path) as svc:
        svc.transport.announce("b1", Pose(t=time.time(), x=START[0] + 3.0, y=START[1], theta=0.0))
        via = [[START[0] + 1.5, START[1]]]
        r = svc.client.post("/v1/robots/b2/goals", json={"pose": GOAL, "via": via}, headers=AUTH)
        assert r.status_code == 202, r.text
        tr = r.json()["trajectory"]
        assert [v["pose"] for v in tr["via"]] == via
        doc = svc.client.get(f"/v1/goals/{r.json()['id']}/trajectory", params={"dt": 0.05},
                             headers=AUTH).json()
        # positive control of the replan: the path keeps clear of b1 (two footprints, 0.5 m)
        assert np.hypot(np.array(doc["x"]) - (START[0] + 3.0), np.array(doc["y"]) - START[1]).min() > 0.5


def test_each_leg_keeps_its_own_speed_cap(svc: App):
    """The legs' caps reach the planner: the reference sent is slow on the capped leg only."""
    vias = VIAS[:1]  # two legs: to via 0 (x < b2 + 2), then to the goal
    g, ref = _accept(svc, {"pose": GOAL, "via": vias, "leg_v_max": [0.2, None]})
    t = np.linspace(0.0, float(ref.duration), 20001)
    smp = ref.sample(t)
    t_via = g["trajectory"]["via"][0]["t"]
    assert g["trajectory"]["leg_v_max"] == [0.2, 0.5]  # the record: each leg's cap (v_max 0.5 by default)
    assert float(np.abs(smp.v[t < t_via]).max()) <= 0.2 * (1.0 + 1e-3)
    assert float(np.abs(smp.v[t > t_via]).max()) > 0.35  # the second leg is not held to the first's cap
    # positive control: without the caps the first leg is faster
    g0, ref0 = _accept(svc, {"pose": GOAL, "via": vias})
    t0 = np.linspace(0.0, float(ref0.duration), 20001)
    first = np.abs(ref0.sample(t0).v)[t0 < g0["trajectory"]["via"][0]["t"]]
    assert float(first.max()) > 0.35
    assert g0["trajectory"]["leg_v_max"] is None

