"""Invariants of planned reference trajectories on 1000 random free-space plans (and maps)."""

import json
import math

import numpy as np
import pytest

from control.kinematics import wrap_angle
from planner.api import plan
from planner.limits import Limits
from planner.paths.rs import ReedsShepp
from planner.reference.codec import from_json as reference_from_json

pytestmark = pytest.mark.unit

N_PLANS = 1000
BOUND_TOL = 1e-6
PATH_TOL = 1e-3  # [m]


def _random_query(rng):
    start = rng.uniform([-5, -5, -math.pi], [5, 5, math.pi])
    goal = rng.uniform([-5, -5, -math.pi], [5, 5, math.pi])
    if rng.random() < 0.3:
        goal[:2] = start[:2] + rng.normal(0, 0.5, 2)
    limits = Limits(
        v_max=rng.uniform(0.2, 2.0),
        a_max=rng.uniform(0.2, 2.0),
        j_max=rng.uniform(0.5, 5.0),
        omega_max=rng.uniform(0.3, 3.0),
        alpha_max=rng.uniform(0.3, 3.0),
    )
    return start, goal, limits, float(rng.uniform(0.3, 2.0))


def _check_reference(ref, start, goal, limits, rs):
    # dense times plus every knot (and just either side of every segment boundary)
    t = np.unique(np.concatenate([np.linspace(0.0, ref.duration, 1500), ref._knot_t, ref.segment_times]))
    s = ref.sample(t)
    v, om, a, al = (np.asarray(z) for z in (s.v, s.omega, s.a, s.alpha))
    for arr in (s.x, s.y, s.theta, v, om, a, al):
        assert np.all(np.isfinite(arr))
    assert np.abs(v).max() <= limits.v_max + BOUND_TOL
    assert np.abs(a).max() <= limits.a_max + BOUND_TOL
    assert np.abs(om).max() <= limits.omega_max + BOUND_TOL
    assert np.abs(al).max() <= limits.alpha_max + BOUND_TOL
    assert np.all(np.abs(s.theta) <= math.pi)
    # continuity of v_r and omega_r: increments bounded by the derivative bounds
    dt = np.diff(t)
    assert np.all(np.abs(np.diff(v)) <= limits.a_max * dt + 1e-9)
    assert np.all(np.abs(np.diff(om)) <= limits.alpha_max * dt + 1e-9)
    # rest at every change of curvature or direction, and no stop inside a segment's neighbour of equal kind
    for k in range(1, len(ref.segments)):
        prev, nxt = ref.segments[k - 1], ref.segments[k]
        assert (prev.kappa, prev.direction) != (nxt.kappa, nxt.direction)
        tb = ref.segment_times[k]
        left, right = ref.sample(np.array([tb - 1e-9, tb, tb + 1e-9]))[3], None
        assert np.abs(left).max() < 1e-6 and right is None
    # exact endpoints
    s0, s1 = ref.sample(0.0), ref.sample(ref.duration)
    assert (s0.x, s0.y, s0.theta) == (start[0], start[1], wrap_angle(start[2]))
    assert (s1.x, s1.y, s1.theta) == (goal[0], goal[1], wrap_angle(goal[2]))
    assert s0.v == s1.v == s0.omega == s1.omega == 0.0
    # the reference pose lies on OMPL's own geometric path (within 1 mm)
    tt = np.linspace(0.0, ref.duration, 60)
    frac = ref.arc_length(tt) / ref.length if ref.length > 0 else np.zeros_like(tt)
    # (the planner's own wrapped poses: exact ties between mirror words are resolved on these bits)
    ompl_pose = rs.interpolate(ref.start, ref.goal, frac)
    ss = ref.sample(tt)
    assert np.hypot(ss.x - ompl_pose[:, 0], ss.y - ompl_pose[:, 1]).max() <= PATH_TOL
    assert np.abs(wrap_angle(ss.theta - ompl_pose[:, 2])).max() <= PATH_TOL


def test_invariants_on_random_free_space_plans():
    rng = np.random.default_rng(2026)
    spaces: dict[float, ReedsShepp] = {}
    for _ in range(N_PLANS):
        start, goal, limits, rho = _random_query(rng)
        ref = plan(start, goal, limits=limits, turning_radius=rho, timing="rs_exact", reversing="allowed")
        rs = spaces.setdefault(rho, ReedsShepp(rho))
        assert ref.length == pytest.approx(rs.distance(start, goal), rel=1e-9, abs=1e-12)
        _check_reference(ref, start, goal, limits, rs)


def test_json_roundtrip_is_exact():
    rng = np.random.default_rng(5)
    for _ in range(20):
        start, goal, limits, rho = _random_query(rng)
        ref = plan(start, goal, limits=limits, turning_radius=rho)
        doc = json.loads(json.dumps(ref.to_json(dt=0.05)))
        assert doc["kind"] == "trajectory"
        assert set(doc["samples"]) == {"t", "x", "y", "theta", "v", "omega", "a", "alpha"}
        assert doc["samples"]["t"][-1] == ref.duration
        assert {"kappa", "direction", "length"} <= set(doc["segments"][0])
        again = reference_from_json(doc)
        t = np.linspace(-1.0, ref.duration + 1.0, 777)
        for x, y in zip(ref.sample(t), again.sample(t), strict=True):
            assert np.array_equal(x, y)
        assert again.duration == ref.duration and again.segments == ref.segments


def test_scalar_and_array_sampling_agree():
    ref = plan((0, 0, 0), (-1, 2, 2.0))
    t = np.linspace(0, ref.duration, 50)
    arr = ref.sample(t)
    for i, ti in enumerate(t):
        sc = ref.sample(float(ti))
        assert isinstance(sc.x, float)
        assert sc.x == arr.x[i] and sc.v == arr.v[i] and sc.theta == arr.theta[i]
    assert ref.sample(-5.0) == ref.sample(0.0)
    assert ref.sample(ref.duration + 5.0) == ref.sample(ref.duration)


def test_no_stop_between_equal_curvature_segments():
    # straight ahead: one segment, one rest-to-rest profile, never stops in between
    ref = plan((0, 0, 0), (6, 0, 0))
    assert len(ref.segments) == 1
    v = np.asarray(ref.sample(np.linspace(0, ref.duration, 1001)).v)
    assert np.all(v[1:-1] > 0)


def test_same_pose_gives_empty_trajectory():
    ref = plan((1, 2, 0.5), (1, 2, 0.5))
    assert ref.duration == 0.0 and ref.segments == [] and ref.sample(0.3).x == 1.0
