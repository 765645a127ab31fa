"""Through-pose plans (:mod:`planner.via`): every via passed in order, exactly and at speed, on one
reference within the limits; refusals name the via."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from harness import ROOT
from planner.api import plan
from planner.errors import GoalInCollision, InvalidInput, NoPathFound, OutOfBounds
from planner.limits import Limits
from planner.smoothing.certified import verify
from planner.via import MAX_VIAS, Via, parse_vias, with_headings

pytestmark = pytest.mark.unit

LIMITS = Limits(v_max=1.0, a_max=0.5, j_max=1.0, omega_max=1.2, alpha_max=1.5)
OBSTACLES = json.loads((ROOT / "examples/maps/obstacles-16x12.json").read_text())
#: Three vias weaving between the obstacles of obstacles-16x12 (walls at x = 4.0-4.6 and 8.5-9.1).
WEAVE = [[3.0, 9.0, 0.0], [6.5, 2.0, -math.pi / 2], [10.5, 9.0, 0.0]]


def _dense(ref, n: int = 20001):
    t = np.linspace(0.0, float(ref.duration), n)
    return t, ref.sample(t)


def _assert_passes(ref, vias: list, tol: float = 0.01) -> None:
    """Each via passed in order within ``tol`` [m] (and 1 deg when it has a heading), moving."""
    t, smp = _dense(ref)
    i0 = 0
    for v in vias:
        d = np.hypot(smp.x[i0:] - v[0], smp.y[i0:] - v[1])
        j = i0 + int(np.argmax(d <= tol))
        assert d[j - i0] <= tol, (v, float(d.min()))
        if len(v) == 3:
            assert abs(math.remainder(float(smp.theta[j]) - v[2], 2 * math.pi)) < math.radians(1.0)
        assert abs(float(smp.v[j])) > 0.1 * LIMITS.v_max, (v, float(smp.v[j]))
        i0 = j


@pytest.mark.parametrize("timing", ["cc", "rs_exact"])
def test_three_vias_on_a_map_are_passed_in_order_at_speed(timing: str):
    ref = plan((1.0, 1.0, 0.0), (15.0, 11.0, 0.0), map=OBSTACLES, limits=LIMITS, via=WEAVE, timing=timing,
               time_budget=3.0)
    _assert_passes(ref, WEAVE)
    info = ref.info["via"]
    assert [p["pose"] for p in info] == WEAVE and all(p["error"] < 0.01 for p in info)
    assert all(a["t"] < b["t"] and a["s"] < b["s"] for a, b in zip(info[:-1], info[1:], strict=True))
    if timing == "cc":
        verify(ref, LIMITS)  # every bound on the samples, continuity included
        assert not ref.cusps  # no rest between the start and the goal
        _, smp = _dense(ref)
        assert np.abs(smp.v[200:-200]).min() > 0.0
    # positive control: the plan to the same goal without the vias passes none of them
    t, smp = _dense(plan((1.0, 1.0, 0.0), (15.0, 11.0, 0.0), map=OBSTACLES, limits=LIMITS, time_budget=3.0))
    assert all(np.hypot(smp.x - v[0], smp.y - v[1]).min() > 0.5 for v in WEAVE)


def test_a_position_only_via_is_passed_on_the_bisector_of_its_way_in_and_out():
    vias = with_headings((0.0, 0.0, 0.0), parse_vias([[2.0, 2.0]]), (4.0, 0.0, 0.0))
    assert vias[0].theta == pytest.approx(0.0) and vias[0].position_only  # in at +45 deg, out at -45 deg
    ref = plan((0.0, 0.0, 0.0), (4.0, 0.0, 0.0), limits=LIMITS, via=[[2.0, 2.0]])
    _assert_passes(ref, [[2.0, 2.0, 0.0]])
    assert ref.info["via"][0]["pose"] == [2.0, 2.0] and ref.info["via"][0]["heading"] == pytest.approx(0.0)


def test_a_via_that_doubles_back_is_passed_without_a_cusp_in_free_space():
    vias = [[3.0, 0.0, 0.0], [1.0, 2.0, math.pi]]  # out and back: loops, forward
    ref = plan((0.0, 0.0, 0.0), (-2.0, 2.0, math.pi), limits=LIMITS, via=vias, reversing="forbidden")
    _assert_passes(ref, vias)
    assert not ref.cusps


@pytest.mark.parametrize("via,field,error", [
    ([[3.0, 9.0, 0.0], [4.3, 3.0, 0.0]], "via.1", GoalInCollision),  # inside the wall
    ([[3.0, 9.0, 0.0], [20.0, 3.0, 0.0]], "via.1", OutOfBounds),
    ([[3.0, 9.0, 0.0], [12.75, 2.6, 0.0]], "via.1", GoalInCollision),  # inside the block
    ([[3.0, float("nan"), 0.0]], "via.0", InvalidInput),
    ([[3.0, 9.0, 0.0]] * (MAX_VIAS + 1), "via", InvalidInput),
    ([{"pose": [3.0, 9.0], "tolerance": [0.0]}], "via.0.tolerance", InvalidInput),
    ([{"pose": [3.0, 9.0], "speed": 1.0}], "via.0", InvalidInput),
])
def test_a_bad_via_is_refused_naming_it(via, field, error):
    with pytest.raises(error) as exc:
        plan((1.0, 1.0, 0.0), (15.0, 11.0, 0.0), map=OBSTACLES, limits=LIMITS, via=via)
    assert exc.value.field == field, exc.value


def test_a_via_closed_in_is_no_path_found_naming_it():
    walls = [[[7, 2], [11, 2], [11, 2.3], [7, 2.3]], [[7, 5.7], [11, 5.7], [11, 6], [7, 6]],
             [[7, 2], [7.3, 2], [7.3, 6], [7, 6]], [[10.7, 2], [11, 2], [11, 6], [10.7, 6]]]
    boxed = {"bounds": [0.0, 0.0, 12.0, 8.0], "obstacles": [{"polygon": w} for w in walls]}
    start, goal = (1.0, 1.0, 0.0), (4.0, 7.0, 0.0)
    with pytest.raises(NoPathFound) as exc:
        plan(start, goal, map=boxed, limits=LIMITS, via=[[3.0, 4.0, 0.0], [9.0, 4.0, 0.0]], time_budget=0.5)
    assert exc.value.field == "via.1"
    # positive control: the second via outside the box
    ref = plan(start, goal, map=boxed, limits=LIMITS, via=[[3.0, 4.0, 0.0], [5.0, 4.0, 0.0]])
    _assert_passes(ref, [[3.0, 4.0, 0.0], [5.0, 4.0, 0.0]])


def test_parse_vias_fills_the_default_tolerance_and_wraps_headings():
    v = parse_vias([[1.0, 2.0, 3 * math.pi], {"pose": [1.0, 2.0], "tolerance": [0.2]}])
    assert v[0] == Via(1.0, 2.0, pytest.approx(math.pi), 0.05, pytest.approx(math.radians(5.0)))
    assert v[1].theta is None and v[1].tol_xy == 0.2 and v[1].position_only
    assert parse_vias(None) == []
