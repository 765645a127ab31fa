"""harness.tracks on crafted tracks: the least distance and the overlap episodes the lifelong test and
benchmark count (their positive control), and bench.lifelong's decision latency on crafted records."""

from __future__ import annotations

import numpy as np
import pytest

from bench import lifelong
from harness.recorders import Sample
from harness.tracks import close_episodes, least_distance

pytestmark = pytest.mark.unit


def _line(t: np.ndarray, x0: float, vx: float, y: float) -> np.ndarray:
    return np.column_stack([t, x0 + vx * t, np.full_like(t, y)])


def test_two_carts_meeting_head_on_make_one_episode_per_meeting():
    t = np.arange(0.0, 10.0, 0.05)
    tracks = {"a": _line(t, 0.0, 1.0, 0.0), "b": _line(t, 10.0, -1.0, 0.2), "c": _line(t, 0.0, 0.0, 5.0)}
    least, pair, when = least_distance(tracks, 0.0, 10.0)
    assert pair == "a-b" and least == pytest.approx(0.2, abs=1e-6) and when == pytest.approx(5.0, abs=0.02)
    hits = close_episodes(tracks, 0.0, 10.0, 0.5)
    assert [h["robots"] for h in hits] == [["a", "b"]]
    # closer than 0.5 m while |10 - 2 t| < sqrt(0.25 - 0.04): about 0.46 s around t = 5 s
    assert hits[0]["duration"] == pytest.approx(np.sqrt(0.21), abs=0.03)
    assert hits[0]["distance"] == pytest.approx(0.2, abs=1e-6)
    # the same carts 0.6 m apart never overlap (the negative of the same check)
    tracks["b"] = _line(t, 10.0, -1.0, 0.6)
    assert close_episodes(tracks, 0.0, 10.0, 0.5) == []


def test_two_separate_meetings_are_two_episodes():
    t = np.arange(0.0, 20.0, 0.05)
    still = _line(t, 5.0, 0.0, 0.0)
    x = 5.0 + 3.0 * np.cos(2 * np.pi * t / 10.0)  # passes the still cart at t = 2.5 s and 7.5 s...
    swing = np.column_stack([t, x, np.full_like(t, 0.1)])
    hits = close_episodes({"s": still, "w": swing}, 0.0, 10.0, 0.5)
    assert len(hits) == 2 and hits[0]["t"] < 5.0 < hits[1]["t"]


def test_decision_latency_is_post_to_the_first_command_of_the_goals_tick():
    posts = {"g1": {"robot": "cart1", "t_post": 100.0, "t_answer": 100.1},
             "g2": {"robot": "cart2", "t_post": 100.0, "t_answer": 100.1}}
    statuses = [Sample(100.35, "refcart/cart1/status", {"goal_id": "g1", "t": 100.3, "state": "executing"}),
                Sample(109.0, "refcart/cart1/status", {"goal_id": "g1", "t": 108.9, "state": "succeeded"})]
    # cart1: the previous goal's stop-hold commands, then the tick of g1's acceptance at t = 100.3
    cmds = {"cart1": np.array([[99.9, 99.91], [100.28, 100.29], [100.3, 100.32], [100.32, 100.33]]),
            "cart2": np.array([[100.5, 100.51]])}
    lat, never = lifelong.decision_latencies(posts, statuses, cmds)
    assert lat == [pytest.approx(0.32)] and never == 1  # g2 was never reported by a tracker


def test_a_goals_own_motion_is_its_reference_less_the_holds_written_into_it():
    assert lifelong.own_motion({"trajectory": {"duration": 100.0, "delay": 30.0}}) == 70.0
    assert lifelong.own_motion({"trajectory": {"duration": 12.5, "delay": None}}) == 12.5
    assert lifelong.own_motion({"trajectory": {"kind": "park", "duration": None}}) == 0.0  # periodic
    assert lifelong.own_motion({"trajectory": None}) == 0.0
