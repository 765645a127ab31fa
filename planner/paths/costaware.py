"""The cost-aware path and the options that choose it: timing, reversing mode and penalties.

:func:`cost_aware_path` is the default geometric step of :func:`planner.api.plan`: in free space the
cheapest exact word (Reeds-Shepp or Dubins, priced by :class:`planner.paths.cost.CostModel`); with a map, the
cheapest free exact word if there is one, else Hybrid-A* (:func:`planner.paths.lattice.lattice_path`).

Reversing ``forward_first`` plans with reversing forbidden first and falls back to ``penalised`` only
when that finds no path: in free space a forward (Dubins) word always exists, so it never reverses there
(the default, ``quickest``, times both candidates, :func:`candidate_paths`, and keeps the cheaper).
With a map the forward searches are capped in expansions and share of
the budget, and a short search from the goal's side tells a dead end (its open list runs dry) from a
hard query (:func:`_forward_first`), so that a goal with no forward path costs a bounded search before
the penalised one.
"""

from __future__ import annotations

import math
import time
from enum import StrEnum

from planner.errors import InvalidInput, NoPathFound
from planner.geometry import Segment
from planner.maps.map import Map
from planner.paths.cost import CostModel, Reversing, cheapest_words, reverse_length
from planner.paths.lattice import HybridAStar, lattice_path
from planner.paths.rs import ReedsShepp
from planner.smoothing.clothoid import pieces_are_free, segments_to_pieces

#: The cost-aware planner's name (``planner=`` of :func:`planner.api.plan`, ``--planner``).
LATTICE = "lattice"
#: Node expansions of the forward searches of ``forward_first`` (:func:`_forward_first`; measured on the
#: maps of bench/planner_cc.py: a forward path found took at most ~1600 expansions, most under 150; where
#: there is none, one end is in a pocket whose open list runs dry within ~40).
FORWARD_FIRST_EXPANSIONS = 100
FORWARD_EXPANSIONS = 1000
MIRRORED_EXPANSIONS = 150
PROBE_EXPANSIONS = 64
#: Exact words listed (cheapest first) in free space to find the cheapest one that reverses (quickest).
FREE_SPACE_WORDS = 12
#: Share of the budget the forward search of ``forward_first`` may use.
FORWARD_SHARE = 0.5
#: Least share of the budget the penalised candidate of ``quickest`` gets beside a forward path found
#: (should a loaded machine have slowed the forward searches).
FALLBACK_MIN_SHARE = 0.25


class Timing(StrEnum):
    """How the reference is timed along its path."""

    CC = "cc"  # curvature-continuous path, rests only at cusps and the goal (the default)
    RS_EXACT = "rs_exact"  # the exact Reeds-Shepp path, at rest at every change of curvature


def parse_timing(value) -> Timing:
    """A :class:`Timing` from its name (None: the default ``cc``).

    Raises
    ------
    InvalidInput
        An unknown name (field ``timing``).
    """
    if value is None:
        return Timing.CC
    try:
        return Timing(value)
    except ValueError:
        raise InvalidInput(
            f"timing must be one of {', '.join(t.value for t in Timing)}, got {value!r}", field="timing"
        ) from None


def cost_aware_path(
    start, goal, world: Map | None, rho: float, model: CostModel, time_budget: float
) -> tuple[list[Segment], dict]:
    """The cheapest collision-free path found, and figures of the search.

    With reversing ``forward_first`` the info has ``forward`` (True: the path is forward only) and
    ``forward_search_time`` [s] (the forward search, whether or not it found a path).

    Raises
    ------
    NoPathFound
        No path within the budget; when reversing is forbidden the message says so.
    """
    if model.reversing is Reversing.FORWARD_FIRST:
        return _forward_first(start, goal, world, rho, model, time_budget)
    if model.reversing is Reversing.QUICKEST:  # one path: the penalised search's (api.plan times both)
        model = model.with_reversing(Reversing.PENALISED)
    if world is None:
        if model.reversing is Reversing.ALLOWED:  # OMPL's own shortest word (its ties resolved as OMPL does)
            return ReedsShepp(rho).segments(start, goal), {"expansions": 0, "analytic_tries": 1}
        words = cheapest_words(start, goal, rho, model, limit=1)
        if not words:  # not expected: a Dubins word always exists
            raise NoPathFound("no exact path between the poses")
        return words[0][1], {"expansions": 0, "analytic_tries": 1}
    try:
        return lattice_path(world, start, goal, rho, model, time_budget)
    except NoPathFound as exc:
        if model.reversing is Reversing.FORBIDDEN:
            raise NoPathFound(f"{exc}; reversing is forbidden (no forward-only path was found)") from exc
        raise


def _flip(p) -> tuple[float, float, float]:
    """The pose turned around (x, y, theta + pi wrapped to (-pi, pi])."""
    th = math.remainder(float(p[2]) + math.pi, 2.0 * math.pi)
    return float(p[0]), float(p[1]), math.pi if th <= -math.pi else th


def _mirrored(segments: list[Segment]) -> list[Segment]:
    """A forward path from flip(goal) to flip(start) as the forward path from start to goal: the same
    points in the opposite order, heading + pi, so the segments run backwards with curvature negated."""
    return [Segment(-s.kappa, s.direction, s.length) for s in reversed(segments)]


def _forward_search(world: Map, start, goal, rho: float, model: CostModel, budget: float, cap: int):
    """``(segments, info)`` of a forward lattice search, or whether its open list ran dry (bool)."""
    try:
        return lattice_path(world, start, goal, rho, model, budget, cap)
    except NoPathFound as exc:
        return bool(getattr(exc, "exhausted", False))


def _forward_only(
    start, goal, world: Map | None, rho: float, model: CostModel, time_budget: float
) -> tuple[list[Segment], dict] | None:
    """The forward searches of ``forward_first`` (below): ``(segments, info)`` of the forward path found,
    or None.  ``info`` has ``forward_search_time`` [s]."""
    t0 = time.perf_counter()
    forward = model.with_reversing(Reversing.FORBIDDEN)
    if world is None:  # a forward Dubins word always exists
        segs, info = cost_aware_path(start, goal, None, rho, forward, time_budget)
        return segs, {**info, "forward": True, "forward_search_time": time.perf_counter() - t0}
    share = FORWARD_SHARE * time_budget
    res = _forward_search(world, start, goal, rho, forward, share, FORWARD_FIRST_EXPANSIONS)
    mirrored = False
    if res is True:
        mirrored = True
        res = _forward_search(world, _flip(goal), _flip(start), rho, forward, share, MIRRORED_EXPANSIONS)
        if not isinstance(res, bool):
            segs = _mirrored(res[0])
            # certified again in the start's frame: the footprint turned around need not be the same
            res = (segs, res[1]) if pieces_are_free(world, start, segments_to_pieces(segs)) else False
    elif res is False:
        try:
            HybridAStar(world, rho, forward).search(_flip(goal), _flip(start), share, PROBE_EXPANSIONS)
            dead_end = False
        except NoPathFound as exc:
            dead_end = bool(getattr(exc, "exhausted", False))
        if not dead_end:
            res = _forward_search(world, start, goal, rho, forward, share, FORWARD_EXPANSIONS)
    t_forward = time.perf_counter() - t0
    if isinstance(res, bool):
        return None
    info = {**res[1], "forward": True, "forward_search_time": t_forward}
    return res[0], {**info, "mirrored": True} if mirrored else info


def _forward_first(
    start, goal, world: Map | None, rho: float, model: CostModel, time_budget: float
) -> tuple[list[Segment], dict]:
    """Reversing forbidden first, then penalised (the same penalties) if no forward path was found.

    With a map, forward searches (each within :data:`FORWARD_SHARE` of the budget):

    1. from the start, at most :data:`FORWARD_FIRST_EXPANSIONS` (most forward paths are found so);
    2. if its open list ran dry, the lattice is stuck near the start (a pocket it cannot turn in, or a
       start so close to a wall that its primitives miss the way out): the same forward problem from the
       goal turned around to the start turned around (:func:`_mirrored`), at most
       :data:`MIRRORED_EXPANSIONS`;
    3. if it ran out of expansions instead: a probe from the goal turned around (at most
       :data:`PROBE_EXPANSIONS`, the margin alone); if its open list runs dry the goal can only be
       reached backwards (a dead end); otherwise the search from the start again, at most
       :data:`FORWARD_EXPANSIONS`;

    then the penalised search, with the whole budget (it is the only way left: a hard query must not fail
    for the time the forward searches took; the plan may take their time longer than the budget).  The
    info has ``fallback_budget`` [s], the budget the penalised search got.
    """
    t0 = time.perf_counter()
    found = _forward_only(start, goal, world, rho, model, time_budget)
    if found is not None:
        return found
    t_forward = time.perf_counter() - t0
    penalised = model.with_reversing(Reversing.PENALISED)
    segs, info = cost_aware_path(start, goal, world, rho, penalised, time_budget)
    return segs, {**info, "forward": False, "forward_search_time": t_forward, "fallback_budget": time_budget}


def candidate_paths(
    start, goal, world: Map | None, rho: float, model: CostModel, time_budget: float
) -> list[tuple[list[Segment], dict]]:
    """The paths reversing ``quickest`` chooses among: the best forward path found (the forward searches
    of ``forward_first``) and the cheapest penalised one (the same penalties), the latter left out when it
    is the forward one.  At least one.

    In free space the penalised candidate is the cheapest exact word that reverses (priced penalised): the
    cheapest word overall may be a forward loop, whose time the forward candidate has already.

    Raises
    ------
    NoPathFound
        Neither search found a path within the budget.
    """
    t0 = time.perf_counter()
    out: list[tuple[list[Segment], dict]] = []
    found = _forward_only(start, goal, world, rho, model, time_budget)
    if found is not None:
        out.append(found)
    t_forward = time.perf_counter() - t0
    # the penalised candidate: what is left of the budget beside a forward path (at least a share of it),
    # the whole budget when there is none (it is then the only way)
    remaining = time_budget
    if found is not None:
        remaining = max(time_budget - t_forward, FALLBACK_MIN_SHARE * time_budget)
    if world is None:
        words = cheapest_words(start, goal, rho, model.with_reversing(Reversing.PENALISED),
                               limit=FREE_SPACE_WORDS)
        reversing = [w for _, w in words if reverse_length(w) > 0.0]
        if reversing:
            out.append((reversing[0], {"expansions": 0, "analytic_tries": 1, "forward": False}))
        return out
    try:
        segs, info = cost_aware_path(start, goal, world, rho, model.with_reversing(Reversing.PENALISED),
                                     remaining)
    except NoPathFound:
        if not out:
            raise
        return out
    if not out or reverse_length(segs) > 0.0:
        out.append((segs, {**info, "forward": reverse_length(segs) == 0.0}))
    return out
