"""The wait-for graph (traffic.waitfor): edges, incremental cycle detection, the full check."""

from __future__ import annotations

import random

import pytest

from traffic.waitfor import Edge, WaitForGraph

pytestmark = pytest.mark.unit


def _rotations(cyc: tuple[str, ...]) -> set[tuple[str, ...]]:
    return {cyc[i:] + cyc[:i] for i in range(len(cyc))}


def test_a_swap_closes_a_cycle_when_the_second_goal_waits():
    g = WaitForGraph()
    assert g.wait("a", "ga", ["b"]) is None  # a waits for b, who waits for nobody: no cycle
    assert list(g.edges()) == [Edge("a", "ga", "b")]
    assert g.wait("b", "gb", ["a"]) == ("b", "a")  # b waits for a: the cycle closes through b
    assert g.cycles() == [("a", "b")]
    assert g.to_json() == [{"robot": "a", "goal_id": "ga", "waits_for": "b"},
                           {"robot": "b", "goal_id": "gb", "waits_for": "a"}]


def test_a_ring_of_four_is_found_only_once_it_closes():
    g = WaitForGraph()
    ring = ["c1", "c2", "c3", "c4"]
    for i, r in enumerate(ring[:-1]):
        assert g.wait(r, f"g{r}", [ring[i + 1]]) is None
    assert g.cycles() == []
    cyc = g.wait("c4", "gc4", ["c1"])
    assert cyc == ("c4", "c1", "c2", "c3")
    assert g.cycles() == [("c1", "c2", "c3", "c4")]


def test_updates_open_and_close_cycles():
    g = WaitForGraph()
    g.wait("a", "ga", ["b"])
    assert g.wait("b", "gb", ["c", "a"]) == ("b", "a")  # found past a blocker that leads nowhere
    assert g.wait("b", "gb", ["c"]) is None  # its blockers changed: the cycle is gone
    assert g.cycles() == []
    assert g.wait("c", "gc", ["a"]) == ("c", "a", "b")
    assert g.done("b", "another goal") is False  # a goal b no longer waits with changes nothing
    assert g.cycles() == [("a", "b", "c")]
    assert g.done("b", "gb") is True and "b" not in g and g.blockers("b") == ()
    assert g.cycles() == [] and g.cycle_through("a") is None
    assert g.done("b") is False


def test_self_edges_are_dropped_and_a_blocker_without_a_goal_ends_a_path():
    g = WaitForGraph()
    assert g.wait("a", "ga", ["a", "x"]) is None
    assert g.blockers("a") == ("x",) and g.goal("a") == "ga" and g.goal("x") is None
    assert len(g) == 1


def test_incremental_detection_agrees_with_the_full_check_on_random_graphs():
    rng = random.Random(7)
    robots = [f"r{i}" for i in range(9)]
    found_some = 0
    for _ in range(300):
        g = WaitForGraph()
        for _ in range(rng.randint(1, 14)):
            r = rng.choice(robots)
            if rng.random() < 0.2:
                g.done(r)
                assert g.cycles() == [] or all(r not in c for c in g.cycles())
                continue
            before = g.cycles()
            cyc = g.wait(r, "g" + r, rng.sample(robots, rng.randint(0, 2)))
            after = g.cycles()
            # the cycle found is one: each member waits for the next
            if cyc is not None:
                found_some += 1
                assert cyc[0] == r
                for u, v in zip(cyc, cyc[1:] + cyc[:1], strict=True):
                    assert v in g.blockers(u)
            # r lies on a cycle exactly when a strongly connected component holds it
            on_cycle = any(r in _members(g, c) for c in after)
            assert (cyc is not None) == on_cycle, (before, after, cyc)
    assert found_some > 20  # positive control: the random graphs do close cycles


def _members(g: WaitForGraph, cyc: tuple[str, ...]) -> set[str]:
    """Every node of the strongly connected component holding ``cyc``."""
    def reach(u: str) -> set[str]:
        seen, todo = {u}, [u]
        while todo:
            for v in g.blockers(todo.pop()):
                if v in g and v not in seen:
                    seen.add(v)
                    todo.append(v)
        return seen
    root = cyc[0]
    return {v for v in reach(root) if root in reach(v)}
