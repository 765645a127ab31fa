"""traffic.envelope: the capsules hold every simulated position, runs converge, the law's own d is used."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.catalogue import DEFAULT_POINT_D
from traffic.envelope import SAMPLE_SLACK, cover, park_envelope, point_envelope
from traffic.geometry import point_segment_distance
from traffic.schedule import TrafficSchedule

pytestmark = pytest.mark.unit


def _outside(pts: np.ndarray, segs: np.ndarray, radii: np.ndarray) -> float:
    """[m] the largest distance of a point beyond every capsule (<= 0: each point inside one)."""
    d = np.stack([point_segment_distance(pts, s[0][None], s[1][None]) - r for s, r in zip(segs, radii,
                                                                                            strict=True)])
    return float(d.min(axis=0).max())


def test_cover_holds_every_position_of_every_run():
    rng = np.random.default_rng(5)
    for _ in range(20):
        k, n = int(rng.integers(1, 5)), int(rng.integers(2, 400))
        base = np.cumsum(rng.normal(0.0, 0.02, (n, 2)), axis=0)
        runs = np.stack([base + np.cumsum(rng.normal(0.0, 0.003, (n, 2)), axis=0) for _ in range(k)])
        segs, radii = cover(runs, 0.02)
        assert _outside(runs.reshape(-1, 2), segs, radii - SAMPLE_SLACK * 0.02) <= 1e-12
        assert segs.shape[0] < max(n // 2, 2)  # simplified: fewer capsules than positions


def test_the_reported_park_converges_and_holds_its_transient():
    env = park_envelope((0.0, 0.0, 0.0), (4.0, 0.8, math.pi), 0.3)
    assert env.converged and env.runs == 6 and 5.0 < env.sim_time < 30.0
    # the straight way from the origin to the goal is not what it reserves: the cart swings to y < -0.2
    low = min(float(s[:, 1].min() - r) for s, r in zip(env.segs, env.radii, strict=True))
    assert low < -0.2
    # the start and the whole swing are inside
    swing = np.array([[4.0 + a, 0.8] for a in np.linspace(-0.3, 0.3, 13)])
    assert _outside(np.vstack([[0.0, 0.0], swing]), env.segs, env.radii) <= 0.0


def test_a_point_goal_uses_the_laws_own_controlled_point():
    start, goal = (0.0, 0.0, 0.0), (-2.0, 0.0, 0.0)  # straight behind: M ends d beyond the goal
    env = point_envelope(start, goal)
    assert env.converged
    end = np.array([[goal[0] - DEFAULT_POINT_D + 0.01, 0.0]])
    assert _outside(end, env.segs, env.radii) <= 0.0
    near = point_envelope(start, goal, d=0.05)
    assert _outside(end, near.segs, near.radii) > 0.05  # positive control: a small d stops M near the goal


def test_a_retried_goal_reuses_its_envelope():
    sched = TrafficSchedule()
    a = sched.park_region("c", None, (0.0, 0.0, 0.0), (2.0, 1.0, 0.5), 0.3, 0.0)
    b = sched.park_region("c", "g", (0.0, 0.0, 0.0), (2.0, 1.0, 0.5), 0.3, 5.0)
    assert len(a.tracks) == len(b.tracks) and b.t_start == 5.0 and b.goal_id == "g"
    assert all(np.array_equal(p.head, q.head) for p, q in zip(a.tracks, b.tracks, strict=True))
    other = sched.park_region("c", None, (0.0, 0.0, 0.0), (2.0, 1.0, -0.5), 0.3, 0.0)
    assert not all(np.array_equal(p.head, q.head) for p, q in zip(a.tracks, other.tracks, strict=False))
