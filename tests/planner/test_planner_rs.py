"""Reeds-Shepp words derived in numpy reproduce OMPL's own shortest paths."""

import math

import numpy as np
import pytest

from control.kinematics import wrap_angle
from planner.geometry import end_poses
from planner.paths.rs import ReedsShepp, poses_at_fractions, rs_candidates, word_length

pytestmark = pytest.mark.unit

N_PAIRS = 2500


def _random_pairs(rng, n):
    p = rng.uniform([-6, -6, -math.pi], [6, 6, math.pi], size=(n, 3))
    q = rng.uniform([-6, -6, -math.pi], [6, 6, math.pi], size=(n, 3))
    near = rng.random(n) < 0.25  # many short, manoeuvre-heavy queries
    q[near, :2] = p[near, :2] + rng.normal(0.0, 0.4, size=(near.sum(), 2))
    return p, q


@pytest.mark.parametrize("rho", [0.5, 1.3])
def test_words_match_ompl_on_random_pairs(rho):
    rs = ReedsShepp(rho)
    rng = np.random.default_rng(7)
    p, q = _random_pairs(rng, N_PAIRS)
    fr = np.linspace(0.0, 1.0, 21)
    worst_len = worst_end = worst_interp = 0.0
    for a, b in zip(p, q, strict=True):
        segs = rs.segments(a, b)
        dist = rs.distance(a, b)
        total = sum(s.length for s in segs)
        worst_len = max(worst_len, abs(total - dist) / max(dist, 1e-12))
        end = end_poses(a, segs)[-1]
        worst_end = max(worst_end, math.hypot(end[0] - b[0], end[1] - b[1]), abs(wrap_angle(end[2] - b[2])))
        mine = poses_at_fractions(a, segs, fr)
        ref = rs.interpolate(a, b, fr)
        err = max(
            np.hypot(*(mine[:, :2] - ref[:, :2]).T).max(), np.abs(wrap_angle(mine[:, 2] - ref[:, 2])).max()
        )
        worst_interp = max(worst_interp, err)
        for s in segs:
            assert s.length > 0 and s.direction in (-1, 1)
            assert s.kappa in (0.0, 1.0 / rho, -1.0 / rho)
    assert worst_len <= 1e-9
    assert worst_end <= 1e-6
    assert worst_interp <= 1e-6


def test_exact_ties_follow_ompl():
    # symmetric queries have several shortest words of equal length: OMPL's choice is reproduced
    rs = ReedsShepp(1.0)
    fr = np.linspace(0.0, 1.0, 41)
    for p, q in [
        ((0, 0, 0), (0, 0, math.pi)),
        ((0, 0, 0), (0, 1.0, 0)),
        ((0, 0, 0), (0, -1.0, 0)),
        ((0, 0, 0), (-1.0, 0, 0.0)),
        ((0, 0, 0), (0.0, 0, math.pi / 2)),
        ((1, 1, 1), (1, 1, -2.0)),
    ]:
        segs = rs.segments(p, q)
        mine = poses_at_fractions(p, segs, fr)
        ref = rs.interpolate(p, q, fr)
        assert np.hypot(*(mine[:, :2] - ref[:, :2]).T).max() <= 1e-6
        assert np.abs(wrap_angle(mine[:, 2] - ref[:, 2])).max() <= 1e-6


def test_special_cases():
    rs = ReedsShepp(1.0)
    # straight ahead and straight back: one segment each
    (seg,) = rs.segments((0, 0, 0), (2.5, 0, 0))
    assert (seg.kappa, seg.direction) == (0.0, 1) and seg.length == pytest.approx(2.5, abs=1e-12)
    (seg,) = rs.segments((1, 1, 0.3), (1 - 2 * math.cos(0.3), 1 - 2 * math.sin(0.3), 0.3))
    assert seg.direction == -1 and seg.length == pytest.approx(2.0, abs=1e-9)
    # identical poses: empty path
    assert rs.segments((1, 2, 3), (1, 2, 3)) == []
    # quarter circle to the left
    (seg,) = rs.segments((0, 0, 0), (1, 1, math.pi / 2))
    assert seg.kappa == 1.0 and seg.length == pytest.approx(math.pi / 2, abs=1e-9)
    # pure rotation in place needs a manoeuvre with cusps
    segs = rs.segments((0, 0, 0), (0, 0, math.pi / 2))
    assert len({s.direction for s in segs}) == 2


def test_candidates_cover_all_families():
    rng = np.random.default_rng(3)
    lengths = set()
    for _ in range(200):
        x, y, phi = rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-math.pi, math.pi)
        words = rs_candidates(x, y, phi)
        assert words, "at least the CSC words always exist"
        lengths.update(len(w) for w in words)
        assert min(word_length(w) for w in words) > 0
    assert lengths == {3, 4, 5}


def test_invalid_radius():
    from planner.errors import InvalidInput

    with pytest.raises(InvalidInput):
        ReedsShepp(0.0)
    with pytest.raises(InvalidInput):
        ReedsShepp(float("nan"))
