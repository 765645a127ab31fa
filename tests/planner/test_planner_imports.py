"""The planner's modules import each other without a cycle, counting imports inside functions too."""

from __future__ import annotations

import pytest

from harness.imports import cycles, graph

pytestmark = pytest.mark.unit


def test_cycle_finder_sees_the_planners_edges_and_a_lazy_cycle():
    # positive control: the graph sees the edges the modules have, and a two-module cycle is found
    g = graph(packages=["planner"], depth="any")
    assert "planner.reference.parking" in g["planner.reference.codec"]
    assert "planner.reference.sampling" in g["planner.reference.parking"]
    sampling = "planner.reference.sampling"
    assert cycles({**g, sampling: g[sampling] | {"planner.reference.codec"}})
    assert cycles({"a": {"b"}, "b": {"a"}}) == [["a", "b"]]


def test_planner_modules_import_without_a_cycle():
    assert not cycles(graph(packages=["planner"], depth="any"))
