"""The planner's modules import each other without a cycle, counting imports inside functions too."""

from __future__ import annotations

import ast
from pathlib import Path

import planner

PKG = Path(planner.__file__).parent


def import_graph(pkg: Path, name: str) -> dict[str, set[str]]:
    """``module -> {modules of the package it imports}``, from every import statement at any depth."""
    graph: dict[str, set[str]] = {}
    for path in sorted(pkg.glob("*.py")):
        mod = f"{name}.{path.stem}"
        deps = graph.setdefault(mod, set())
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            for t in targets:
                head, _, leaf = t.partition(".")
                if head == name and leaf and "." not in leaf and (pkg / f"{leaf}.py").exists():
                    deps.add(t)
        deps.discard(mod)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle ``[a, b, ..., a]`` of ``graph``, or None."""
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                return stack[stack.index(d):] + [d]
            if d not in state and (c := visit(d)):
                return c
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (c := visit(m)):
            return c
    return None


def test_cycle_finder_finds_a_lazy_import_cycle():
    # positive control: the graph sees the edges the modules have, and a two-module cycle is found
    g = import_graph(PKG, "planner")
    assert "planner.reference.parking" in g["planner.reference.trajectory"]
    assert "planner.reference.sampling" in g["planner.reference.parking"]
    sampling = "planner.reference.sampling"
    assert find_cycle({**g, sampling: g[sampling] | {"planner.reference.trajectory"}})
    assert find_cycle({"a": {"b"}, "b": {"a"}}) == ["a", "b", "a"]


def test_planner_modules_import_without_a_cycle():
    assert find_cycle(import_graph(PKG, "planner")) is None
