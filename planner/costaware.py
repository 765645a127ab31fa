"""The cost-aware path and the options that choose it: timing, reversing mode and penalties.

:func:`cost_aware_path` is the default geometric step of :func:`planner.api.plan`: in free space the
cheapest exact word (Reeds-Shepp or Dubins, priced by :class:`planner.cost.CostModel`); with a map, the
cheapest free exact word if there is one, else Hybrid-A* (:func:`planner.lattice.lattice_path`).

Reversing ``forward_first`` (the default) plans with reversing forbidden first and falls back to
``penalised`` only when that finds no path: in free space a forward (Dubins) word always exists, so the
default never reverses there; with a map the forward search is capped (:data:`FORWARD_EXPANSIONS`
expansions, :data:`FORWARD_SHARE` of the budget) so that a goal with no forward path (a dead end) costs
a bounded search before the penalised one.  A forward search that proves there is no forward path (its
open list ran dry) falls back at once.
"""

from __future__ import annotations

import math
import time
from enum import StrEnum

from planner.clothoid import pieces_are_free, segments_to_pieces
from planner.cost import CostModel, Reversing, cheapest_words
from planner.errors import InvalidInput, NoPathFound
from planner.geometry import Segment
from planner.lattice import lattice_path
from planner.maps import Map
from planner.rs import ReedsShepp

#: The cost-aware planner's name (``planner=`` of :func:`planner.api.plan`, ``--planner``).
LATTICE = "lattice"
#: Most node expansions of the forward search of ``forward_first`` (bench/planner_cc.py: a found forward
#: path took at most ~1600, most under 600; a dead end runs to the cap).
FORWARD_EXPANSIONS = 1000
#: Share of the budget the forward search of ``forward_first`` may use.
FORWARD_SHARE = 0.5
#: Least share of the budget the penalised search after it gets (should a loaded machine have slowed it).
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


def _forward_first(
    start, goal, world: Map | None, rho: float, model: CostModel, time_budget: float
) -> tuple[list[Segment], dict]:
    """Reversing forbidden first, then penalised (the same penalties) if no forward path was found.

    With a map: the forward search from the start (at most :data:`FORWARD_EXPANSIONS`); if its open list
    ran dry (the lattice is stuck near the start: a pocket it cannot turn in, or a start so close to a
    wall that its primitives miss the way out) the same forward problem is searched from the goal turned
    around to the start turned around (:func:`_mirrored`); then the penalised search.
    """
    t0 = time.perf_counter()
    forward = model.with_reversing(Reversing.FORBIDDEN)
    if world is None:  # a forward Dubins word always exists
        segs, info = cost_aware_path(start, goal, None, rho, forward, time_budget)
        return segs, {**info, "forward": True, "forward_search_time": time.perf_counter() - t0}
    share = FORWARD_SHARE * time_budget
    try:
        segs, info = lattice_path(world, start, goal, rho, forward, share, FORWARD_EXPANSIONS)
        return segs, {**info, "forward": True, "forward_search_time": time.perf_counter() - t0}
    except NoPathFound as exc:
        stuck = getattr(exc, "exhausted", False)
    if stuck:
        try:
            segs, info = lattice_path(
                world, _flip(goal), _flip(start), rho, forward, share, FORWARD_EXPANSIONS
            )
            segs = _mirrored(segs)
            # certified again in the start's frame: the footprint turned around need not be the same
            if pieces_are_free(world, start, segments_to_pieces(segs)):
                t_forward = time.perf_counter() - t0
                return segs, {**info, "forward": True, "mirrored": True, "forward_search_time": t_forward}
        except NoPathFound:
            pass
    t_forward = time.perf_counter() - t0
    remaining = max(time_budget - t_forward, FALLBACK_MIN_SHARE * time_budget)
    segs, info = lattice_path(world, start, goal, rho, model.with_reversing(Reversing.PENALISED), remaining)
    return segs, {**info, "forward": False, "forward_search_time": t_forward}
