"""The wait-for graph of the traffic schedule: which cart's waiting goal waits for which carts.

Pure (no I/O, no clock, no service): the service updates it whenever a goal starts waiting, its
blockers change or it stops waiting, and asks it for cycles.

- A *node* is a cart with a goal waiting for traffic, labelled with that goal's id.
- An *edge* u -> v says that u's waiting goal is blocked by v's reservation (v's footprint where it
  stands, or its motion).  A blocker that has no waiting goal of its own has no edges out: it moves on
  (a motion ends) or stands for good (an idle cart, which waiting cannot free), so no cycle passes
  through it.
- A *cycle* u1 -> u2 -> ... -> u1 is a deadlock: every member waits for the next one's place and none
  will ever move by itself.

Detection is incremental: a cycle can only form through the node whose edges just changed, so
:meth:`WaitForGraph.wait` searches from that node only (a depth-first search over the nodes it reaches)
and returns the cycle it closed.  :meth:`WaitForGraph.cycles` finds every cycle of the whole graph
(the graph's strongly connected components), for a check from scratch.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components


@dataclass(frozen=True)
class Edge:
    """``robot``'s waiting goal ``goal_id`` waits for ``blocker``'s reservation."""

    robot: str
    goal_id: str
    blocker: str


class WaitForGraph:
    """Carts with waiting goals and the carts each waits for (see the module docstring)."""

    def __init__(self) -> None:
        self._out: dict[str, tuple[str, ...]] = {}  # robot -> the robots its waiting goal waits for
        self._goal: dict[str, str] = {}  # robot -> id of its waiting goal

    def __len__(self) -> int:
        return len(self._out)

    def __contains__(self, robot: object) -> bool:
        return robot in self._out

    def wait(self, robot: str, goal_id: str, blockers: Iterable[str]) -> tuple[str, ...] | None:
        """``robot``'s goal ``goal_id`` waits for ``blockers`` (replacing what it waited for before).

        Returns
        -------
        tuple of str or None
            The cycle this closed, ``(robot, b1, ..., bk)`` in wait order (``robot`` waits for ``b1``,
            ..., ``bk`` waits for ``robot``), or None when ``robot`` lies on no cycle.
        """
        self._out[robot] = tuple(dict.fromkeys(b for b in blockers if b != robot))
        self._goal[robot] = goal_id
        return self.cycle_through(robot)

    def done(self, robot: str, goal_id: str | None = None) -> bool:
        """``robot`` no longer waits (its goal was scheduled or ended); with ``goal_id``, only if that is
        still the goal it waits with.  True when a node was removed (removing never closes a cycle)."""
        if robot not in self._out or (goal_id is not None and self._goal.get(robot) != goal_id):
            return False
        del self._out[robot]
        del self._goal[robot]
        return True

    def blockers(self, robot: str) -> tuple[str, ...]:
        """The robots ``robot``'s waiting goal waits for (empty when it does not wait)."""
        return self._out.get(robot, ())

    def goal(self, robot: str) -> str | None:
        """The id of ``robot``'s waiting goal, or None."""
        return self._goal.get(robot)

    def edges(self) -> Iterator[Edge]:
        """Every edge, by robot then in the order its blockers were given."""
        for robot in sorted(self._out):
            for b in self._out[robot]:
                yield Edge(robot, self._goal[robot], b)

    def cycle_through(self, robot: str) -> tuple[str, ...] | None:
        """The shortest-found cycle through ``robot`` (depth-first, blockers in their order), or None."""
        if robot not in self._out:
            return None
        path = [robot]
        on_path = {robot}
        seen: set[str] = set()
        iters = [iter(self._out[robot])]
        while iters:
            nxt = next(iters[-1], None)
            if nxt is None:
                iters.pop()
                on_path.discard(path.pop())
                continue
            if nxt == robot:
                return tuple(path)
            if nxt in on_path or nxt in seen or nxt not in self._out:
                continue
            seen.add(nxt)
            path.append(nxt)
            on_path.add(nxt)
            iters.append(iter(self._out[nxt]))
        return None

    def cycles(self) -> list[tuple[str, ...]]:
        """One cycle per strongly connected component of more than one node (:func:`strong_components`),
        each starting at its least robot id; sorted."""
        out = []
        for comp in strong_components(self._out):
            cyc = self.cycle_through(comp[0])
            if cyc is not None:
                out.append(cyc)
        return sorted(out)

    def to_json(self) -> list[dict]:
        """The edges as ``[{"robot", "goal_id", "waits_for"}]``."""
        return [{"robot": e.robot, "goal_id": e.goal_id, "waits_for": e.blocker} for e in self.edges()]


def strong_components(graph: Mapping[str, Iterable[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node of the directed graph ``graph`` (node ->
    the nodes its edges lead to; a node only led to is a node too), by
    :func:`scipy.sparse.csgraph.connected_components`: each sorted, the list sorted."""
    nodes = sorted(set(graph) | {m for targets in graph.values() for m in targets})
    at = {m: k for k, m in enumerate(nodes)}
    pairs = [(at[a], at[b]) for a, targets in graph.items() for b in targets]
    if not pairs:
        return []
    rows, cols = zip(*pairs, strict=True)
    adj = csr_matrix((np.ones(len(pairs)), (rows, cols)), shape=(len(nodes), len(nodes)))
    _, labels = connected_components(adj, directed=True, connection="strong")
    sizes = np.bincount(labels)
    return sorted([nodes[k] for k in np.flatnonzero(labels == comp)] for comp in np.flatnonzero(sizes > 1))
