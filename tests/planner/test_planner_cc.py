"""Cost-aware, curvature-continuous plans: cost model, reversing modes, continuity, bounds, JSON."""

import json
import math

import numpy as np
import pytest

from harness import ROOT
from planner.api import LATTICE_SHARE, plan
from planner.errors import InvalidInput, NoPathFound
from planner.geometry import Segment
from planner.limits import Limits
from planner.maps.map import map_from_dict
from planner.paths.cost import CostModel, cheapest_words, count_cusps, reverse_length
from planner.paths.rs import ReedsShepp
from planner.reference.cc import CCTrajectory
from planner.reference.codec import from_json as reference_from_json
from planner.reference.trajectory import ReferenceTrajectory
from planner.smoothing.clothoid import piece_starts

pytestmark = pytest.mark.process

#: The limits of the curvature-continuous tests [m/s, m/s^2, m/s^3, rad/s, rad/s^2].
LIMITS = Limits(v_max=1.0, a_max=0.5, j_max=1.0, omega_max=1.2, alpha_max=1.5)
#: Planning budget of the map plans [s]: a cap (they take tens of ms), generous for a loaded machine.
BUDGET = 3.0
#: Relative slack of the limit checks on samples.
RTOL = 1e-6


def _s_goal(y: float, length: float = 3.8):
    """Goal (x, y, 0) whose shortest Reeds-Shepp path from the origin is ``length`` [m] long."""
    from scipy.optimize import brentq

    rs = ReedsShepp(0.5)
    return (brentq(lambda x: rs.distance((0, 0, 0), (x, y, 0)) - length, 0.5, length), y, 0.0)


def _bound(length: float, lim: Limits = LIMITS) -> float:
    return 1.25 * (length / lim.v_max + lim.a_max / lim.j_max + lim.v_max / lim.a_max)


def _check_bounds_and_continuity(ref, lim: Limits) -> None:
    """Dense samples within the limits; v_r, omega_r continuous; alpha_r and a_r are their derivatives."""
    t = np.linspace(0.0, ref.duration, max(2000, int(ref.duration / 0.004)))
    s = ref.sample(t)
    assert np.max(np.abs(s.v)) <= lim.v_max * (1 + RTOL)
    assert np.max(np.abs(s.omega)) <= lim.omega_max * (1 + RTOL)
    assert np.max(np.abs(s.a)) <= lim.a_max * (1 + RTOL)
    assert np.max(np.abs(s.alpha)) <= lim.alpha_max * (1 + RTOL)
    dt = np.diff(t)
    assert np.all(np.abs(np.diff(s.v)) <= lim.a_max * dt * (1 + RTOL) + 1e-12)
    assert np.all(np.abs(np.diff(s.omega)) <= lim.alpha_max * dt * (1 + RTOL) + 1e-12)
    # the reported derivatives are the derivatives: trapezoid rule, whose error on a step is at most half
    # the step times the jump of the derivative across it (alpha_r may jump where the sharpness does) plus
    # a term for jumps inside a step; a wrong derivative would be off by ~ dt * limit = 4e-3
    for f, df in ((s.v, s.a), (s.omega, s.alpha)):
        err = np.abs(np.diff(f) - 0.5 * (df[1:] + df[:-1]) * dt)
        assert np.all(err <= 0.5 * dt * np.abs(np.diff(df)) + 1e-4)
    # the pose moves with the reported twist
    mid = s.theta[:-1] + 0.5 * np.angle(np.exp(1j * np.diff(s.theta)))  # across the wrap at +-pi too
    vm = 0.5 * (s.v[1:] + s.v[:-1])
    assert np.max(np.abs(np.diff(s.x) / dt - vm * np.cos(mid))) <= 2e-3
    assert np.max(np.abs(np.diff(s.y) / dt - vm * np.sin(mid))) <= 2e-3


# --------------------------------------------------------------------------------------------- cost
def test_cost_model_prices_reverse_metres_and_cusps():
    segs = [Segment(0.0, 1, 2.0), Segment(2.0, -1, 1.0), Segment(0.0, 1, 0.5)]
    assert count_cusps(segs) == 2 and reverse_length(segs) == 1.0
    assert CostModel.build("allowed").cost(segs) == pytest.approx(3.5)
    assert CostModel.build().cost(segs) == pytest.approx(2.5 + 2.0 * 1.0 + 2 * 1.0)
    assert CostModel.build(reverse_penalty=3.0, cusp_penalty=0.0).cost(segs) == pytest.approx(5.5)
    assert CostModel.build("forbidden").cost(segs) == math.inf
    assert CostModel.build("forbidden").cost(segs[:1]) == 2.0


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"reversing": "sometimes"}, "reversing"),
        ({"reverse_penalty": 0.5}, "reverse_penalty"),
        ({"reverse_penalty": float("nan")}, "reverse_penalty"),
        ({"reverse_penalty": True}, "reverse_penalty"),
        ({"cusp_penalty": -1.0}, "cusp_penalty"),
        ({"cusp_penalty": "1"}, "cusp_penalty"),
        ({"timing": "fast"}, "timing"),
        ({"planner": "AORRTC", "reversing": "forbidden"}, "planner"),
    ],
)
def test_bad_options_name_the_field(kwargs, field):
    with pytest.raises(InvalidInput) as e:
        plan((0, 0, 0), (2, 1, 0), **kwargs)
    assert e.value.field == field
    plan((0, 0, 0), (2, 1, 0))  # positive control: the defaults are accepted


def test_cheapest_words_match_ompl_distances():
    from ompl import base as ob

    rng = np.random.default_rng(3)
    spaces = {"allowed": ob.ReedsSheppStateSpace(0.5), "forbidden": ob.DubinsStateSpace(0.5)}
    for _ in range(300):
        p, q = rng.uniform([-3, -3, -math.pi], [3, 3, math.pi], size=(2, 3))
        for mode, space in spaces.items():
            a, b = space.allocState(), space.allocState()
            a.setXY(*p[:2])
            a.setYaw(p[2])
            b.setXY(*q[:2])
            b.setYaw(q[2])
            cost, segs = cheapest_words(p, q, 0.5, CostModel.build(mode), limit=1)[0]
            assert cost == pytest.approx(space.distance(a, b), rel=1e-9, abs=1e-9)
            if mode == "forbidden":
                assert all(s.direction == 1 for s in segs)


# --------------------------------------------------------------------------------------------- reversing
def test_goal_behind_reversing_modes():
    goal = (-1.0, 0.0, 0.0)  # 1 m straight behind
    allowed = plan((0, 0, 0), goal, reversing="allowed")
    assert reverse_length(allowed.segments) == pytest.approx(1.0)
    forbidden = plan((0, 0, 0), goal, reversing="forbidden")
    assert reverse_length(forbidden.segments) == 0.0 and forbidden.length > 3.0
    s = forbidden.sample(forbidden.duration)
    assert (s.x, s.y) == pytest.approx(goal[:2], abs=1e-12)
    # penalised: a 1 m reverse (cost 2) beats a forward loop; a 4x penalty no longer does
    assert reverse_length(plan((0, 0, 0), goal, reversing="penalised").segments) == pytest.approx(1.0)
    penalised_5 = plan((0, 0, 0), goal, reversing="penalised", reverse_penalty=5.0)
    assert reverse_length(penalised_5.segments) == 0.0
    # forward_first drives the forward loop, as forbidden does
    first = plan((0, 0, 0), goal, reversing="forward_first")
    assert reverse_length(first.segments) == 0.0 and first.length == pytest.approx(forbidden.length)
    assert first.to_json(dt=0.1)["plan"]["reversing"] == "forward_first"
    # the default (quickest) reverses: the loop takes longer than the reverse with its penalty
    default = plan((0, 0, 0), goal)
    assert reverse_length(default.segments) == pytest.approx(1.0)
    assert default.to_json(dt=0.1)["plan"]["reversing"] == "quickest"


@pytest.mark.parametrize("behind", [0.02, 0.1, 0.3])
def test_forward_first_does_not_back_up_to_a_goal_just_behind(behind):
    # free space always has a forward (Dubins) path: forward_first takes it, even for a goal a few cm
    # behind the start; control: explicit penalised backs up there (a cheaper cost than a forward loop),
    # and so does the default (quickest: the loop takes longer than the reverse with its penalty)
    goal = (-behind, 0.0, 0.0)
    penalised = plan((0, 0, 0), goal, reversing="penalised")
    assert reverse_length(penalised.segments) == pytest.approx(behind)
    quickest = plan((0, 0, 0), goal, limits=LIMITS)
    assert reverse_length(quickest.segments) == pytest.approx(behind)
    default = plan((0, 0, 0), goal, limits=LIMITS, reversing="forward_first")
    assert reverse_length(default.segments) == 0.0 and count_cusps(default.segments) == 0
    assert all(p.direction == 1 for p in default.pieces)  # the timed reference too
    end = default.sample(default.duration)
    assert (end.x, end.y) == pytest.approx(goal[:2], abs=1e-9)
    _check_bounds_and_continuity(default, LIMITS)


def test_forward_first_free_space_never_reverses_where_penalised_does():
    # the bench's free-space queries that penalised drove backwards (goals near the start): none left
    rng = np.random.default_rng(140)
    starts = rng.uniform([-10, -10, -math.pi], [10, 10, math.pi], size=(200, 3))
    goals = starts + np.column_stack([rng.normal(0, 1.0, (200, 2)), rng.uniform(-math.pi, math.pi, 200)])
    reversed_by_penalised = 0
    for p, q in zip(starts, goals, strict=True):
        words = cheapest_words(p, q, 0.5, CostModel.build("penalised"), limit=1)
        reversed_by_penalised += reverse_length(words[0][1]) > 0.0
        ref = plan(p, q, limits=LIMITS, timing="rs_exact", reversing="forward_first")
        assert reverse_length(ref.segments) == 0.0
    assert reversed_by_penalised >= 20  # control: these goals are ones where penalised reverses


def test_default_plans_forward_where_a_forward_path_exists():
    # the README's example: AORRTC with reversing free (timing rs_exact) drives most of it backwards
    ref = plan(
        (1, 1, 0), (10, 6, 1.57), map="examples/maps/warehouse.json", limits=LIMITS, time_budget=BUDGET
    )
    assert reverse_length(ref.segments) == 0.0 and count_cusps(ref.segments) == 0
    # free space: goals beside the start, heading back; the shortest path (reversing free) reverses,
    # the default takes the forward path
    for goal in ((1.5, 2.0, math.pi), (0.5, 1.0, math.pi), (1.0, 0.0, math.pi)):
        assert reverse_length(plan((0, 0, 0), goal, reversing="allowed").segments) > 0.5
        assert reverse_length(plan((0, 0, 0), goal).segments) == 0.0


DEAD_END = json.loads((ROOT / "examples/maps/dead-end.json").read_text())  # 1.2 m wide, closed at x = 5.2 m


def test_forbidden_reversing_without_forward_path_says_so():
    world = map_from_dict(DEAD_END)
    start, goal = (4.5, 1.5, 0.0), (1.0, 1.5, math.pi)  # facing the end of a 1.2 m wide corridor
    with pytest.raises(NoPathFound) as e:
        plan(start, goal, map=world, reversing="forbidden", time_budget=0.5)
    assert "reversing is forbidden" in str(e.value)
    ref = plan(start, goal, map=world, time_budget=BUDGET)  # positive control: reversing penalised finds one
    assert reverse_length(ref.segments) > 0.0
    assert ref.sample(ref.duration).x == pytest.approx(goal[0])


def test_default_falls_back_to_reversing_in_a_dead_end():
    # facing the closed end of a 1.2 m corridor (no room to turn): no forward path, so the default
    # reverses (penalised, the same path), while forbidden fails NO_PATH_FOUND saying why
    world = map_from_dict(DEAD_END)
    start, goal = (4.5, 1.5, 0.0), (1.0, 1.5, math.pi)
    with pytest.raises(NoPathFound) as e:
        plan(start, goal, map=world, reversing="forbidden", time_budget=BUDGET)
    assert e.value.code == "NO_PATH_FOUND" and "reversing is forbidden" in str(e.value)
    default = plan(start, goal, map=world, limits=LIMITS, time_budget=BUDGET)
    assert reverse_length(default.segments) > 0.0 and default.to_json(dt=0.1)["plan"]["forward"] is False
    # forward_first falls back the same way, the penalised search given the lattice's whole budget (the
    # forward searches' time is not taken from it)
    first = plan(start, goal, map=world, limits=LIMITS, time_budget=BUDGET, reversing="forward_first")
    info = first.to_json(dt=0.1)["plan"]
    assert info["forward"] is False and reverse_length(first.segments) > 0.0
    assert info["forward_search_time"] > 0.0
    assert info["fallback_budget"] == pytest.approx(LATTICE_SHARE * BUDGET, rel=1e-12)
    penalised = plan(start, goal, map=world, limits=LIMITS, reversing="penalised", time_budget=BUDGET)
    assert reverse_length(default.segments) == pytest.approx(reverse_length(penalised.segments), abs=0.05)
    end = default.sample(default.duration)
    assert (end.x, end.y) == pytest.approx(goal[:2], abs=1e-9)
    # positive control: the same corridor with the goal facing its open end has a forward path
    ahead = plan((1.0, 1.5, 0.0), (4.5, 1.5, 0.0), map=world, limits=LIMITS, time_budget=BUDGET)
    assert reverse_length(ahead.segments) == 0.0


MAZE = json.loads((ROOT / "examples/maps/maze.json").read_text())  # bench/planner_cc.py's maze


@pytest.mark.parametrize(
    "start, goal, mirrored",
    [
        ((8.61, 2.47, -2.25), (6.7, 7.15, -2.09), False),
        # a start so close to a wall that the forward search from it is stuck: found from the goal side
        ((5.78, 6.02, 2.91), (0.72, 5.0, 1.53), True),
    ],
)
def test_forward_first_takes_a_forward_path_where_penalised_reverses_on_a_map(start, goal, mirrored):
    # maze queries of bench/planner_cc.py whose penalised plan backs up though a forward path exists
    world = map_from_dict(MAZE)
    penalised = plan(start, goal, map=world, limits=LIMITS, reversing="penalised", time_budget=BUDGET)
    assert reverse_length(penalised.segments) > 0.3
    default = plan(start, goal, map=world, limits=LIMITS, time_budget=BUDGET, reversing="forward_first")
    assert reverse_length(default.segments) == 0.0 and all(p.direction == 1 for p in default.pieces)
    info = default.to_json(dt=0.1)["plan"]
    assert info["forward"] is True and info.get("mirrored", False) is mirrored
    end = default.sample(default.duration)
    assert (end.x, end.y) == pytest.approx(goal[:2], abs=1e-9)
    _check_bounds_and_continuity(default, LIMITS)


# --------------------------------------------------------------------------------------------- continuity
def _runs_never_rest(ref: CCTrajectory) -> None:
    """Curvature continuous inside each run; |v_r| > 0 strictly between the rests (cusps only)."""
    for a, b in zip(ref.pieces[:-1], ref.pieces[1:], strict=True):
        if a.direction == b.direction:
            assert b.kappa == pytest.approx(a.kappa_end, abs=1e-9)
    assert len(ref.stops) == len(ref.cusps)
    rests = [0.0, *(c[0] for c in ref.cusps), ref.duration]
    for t0, t1 in zip(rests[:-1], rests[1:], strict=True):
        t = np.linspace(t0, t1, 2001)[1:-1]
        assert np.all(np.abs(ref.sample(t).v) > 0.0)


def test_s_curve_does_not_stop_and_meets_the_duration_bound():
    goal = _s_goal(1.0)
    ref = plan((0, 0, 0), goal, limits=LIMITS)
    assert isinstance(ref, CCTrajectory)
    assert ref.cusps == [] and ref.stops == []
    _runs_never_rest(ref)
    _check_bounds_and_continuity(ref, LIMITS)
    assert ref.duration <= _bound(3.8)
    # positive control: the exact Reeds-Shepp timing rests at both junctions and misses the bound
    exact = plan((0, 0, 0), goal, limits=LIMITS, timing="rs_exact")
    assert isinstance(exact, ReferenceTrajectory) and len(exact.segments) == 3
    v = np.asarray(exact.sample(exact.segment_times[1:-1]).v)
    assert np.all(v == 0.0) and exact.duration > _bound(3.8)


def test_random_free_space_plans_rest_only_at_cusps_within_bounds():
    rng = np.random.default_rng(14)
    for _ in range(60):
        p, q = rng.uniform([-4, -4, -math.pi], [4, 4, math.pi], size=(2, 3))
        ref = plan(p, q, limits=LIMITS)
        _runs_never_rest(ref)
        _check_bounds_and_continuity(ref, LIMITS)
        # the pieces themselves end at the goal (sample(duration) is the goal by construction)
        end = piece_starts(ref.start, ref.pieces)[-1]
        assert math.hypot(end[0] - q[0], end[1] - q[1]) <= 1e-9
        assert abs(math.remainder(end[2] - q[2], 2 * math.pi)) <= 1e-9
        near = ref.sample(ref.duration - 1e-6)
        assert math.hypot(near.x - q[0], near.y - q[1]) <= 1e-6
        assert ref.rs_deviation <= 0.3


def test_json_round_trip_is_exact_and_carries_the_deviation():
    ref = plan(
        (1, 1, 0), (10, 6, 1.57), map="examples/maps/warehouse.json", limits=LIMITS, time_budget=BUDGET
    )
    doc = json.loads(json.dumps(ref.to_json(dt=0.05)))
    assert doc["kind"] == "trajectory" and doc["timing"] == "cc"
    assert {"kappa", "sharpness", "direction", "length", "profile"} <= set(doc["segments"][0])
    rs = doc["reeds_shepp"]
    assert rs["deviation"] == ref.rs_deviation and rs["segments"]
    again = reference_from_json(doc)
    assert isinstance(again, CCTrajectory)
    t = np.linspace(-1.0, ref.duration + 1.0, 999)
    for x, y in zip(ref.sample(t), again.sample(t), strict=True):
        assert np.array_equal(x, y)
    # the reported deviation bounds the distance from the samples to the Reeds-Shepp path
    from planner.geometry import sample_path

    geo = sample_path(ref.start, ref.rs_segments, 0.01)[:, :2]
    s = ref.sample(np.linspace(0, ref.duration, 1500))
    d = np.hypot(s.x[:, None] - geo[None, :, 0], s.y[:, None] - geo[None, :, 1]).min(axis=1)
    assert d.max() <= ref.rs_deviation + 0.01
    # an exact-timing document is still read as one
    exact = plan((0, 0, 0), (2, 1, 0), timing="rs_exact").to_json(dt=0.1)
    assert isinstance(reference_from_json(exact), ReferenceTrajectory)


def _refcart_plan(*args):
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    env = {**os.environ, "PYTHONPATH": str(root)}
    env.pop("REFCART_DEBUG", None)
    return subprocess.run(
        [sys.executable, "-m", "refcart.main", "plan", *args],
        capture_output=True,
        text=True,
        cwd=root,
        env=env,
        timeout=120,
    )


def test_refcart_plan_flags(tmp_path):
    out = tmp_path / "t.json"
    r = _refcart_plan("--start", "0,0,0", "--goal", "-1,0,0", "--reverse", "forbidden", "--out", str(out))
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    assert doc["timing"] == "cc" and doc["plan"]["reversing"] == "forbidden"
    assert all(s["direction"] == 1 for s in doc["segments"])
    r = _refcart_plan(
        "--start",
        "0,0,0",
        "--goal",
        "-1,0,0",
        "--timing",
        "rs_exact",
        "--reverse",
        "penalised",
        "--reverse-penalty",
        "1.5",
        "--out",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    assert doc["timing"] == "rs_exact" and [s["direction"] for s in doc["segments"]] == [-1]
    for flag, value, field in (
        ("--reverse", "sometimes", "reversing"),
        ("--cusp-penalty", "-2", "cusp_penalty"),
    ):
        r = _refcart_plan("--start", "0,0,0", "--goal", "1,0,0", flag, value, "--out", str(out))
        assert r.returncode == 1 and field in r.stderr, r.stderr


def test_clothoid_integration_matches_fresnel_and_quadrature():
    from scipy.integrate import quad
    from scipy.special import fresnel

    from planner.smoothing.clothoid import advance

    for sharp in (0.5, 2.0, 8.0):
        s = np.linspace(0.0, math.sqrt(4.0 * math.pi / sharp), 50)  # heading up to 2 pi
        x, y, th = advance(0.0, 0.0, 0.0, 0.0, sharp, 1, s)
        fs, fc = fresnel(s * math.sqrt(sharp / math.pi))
        scale = math.sqrt(math.pi / sharp)
        assert np.max(np.hypot(x - scale * fc, y - scale * fs)) <= 1e-12
        assert np.allclose(th, 0.5 * sharp * s * s, rtol=0, atol=1e-14)
    # any start curvature, in reverse, from any pose: against adaptive quadrature
    x0 = 1.0
    y0 = -2.0
    th0 = 0.7
    k0 = -1.3
    sharp = 3.0
    d = -1
    length = 1.1
    x, y, th = advance(x0, y0, th0, k0, sharp, d, length)

    def heading(u: float) -> float:
        return th0 + d * (k0 * u + 0.5 * sharp * u * u)

    ex = x0 + d * quad(lambda u: math.cos(heading(u)), 0, length, epsabs=1e-14)[0]
    ey = y0 + d * quad(lambda u: math.sin(heading(u)), 0, length, epsabs=1e-14)[0]
    assert abs(x[0] - ex) <= 1e-12 and abs(y[0] - ey) <= 1e-12 and th[0] == pytest.approx(heading(length))
