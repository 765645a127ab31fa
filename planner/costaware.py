"""The cost-aware path and the options that choose it: timing, reversing mode and penalties.

:func:`cost_aware_path` is the default geometric step of :func:`planner.api.plan`: in free space the
cheapest exact word (Reeds-Shepp or Dubins, priced by :class:`planner.cost.CostModel`); with a map, the
cheapest free exact word if there is one, else Hybrid-A* (:func:`planner.lattice.lattice_path`).
"""

from __future__ import annotations

from enum import StrEnum

from planner.cost import CostModel, Reversing, cheapest_words
from planner.errors import InvalidInput, NoPathFound
from planner.geometry import Segment
from planner.lattice import lattice_path
from planner.maps import Map
from planner.rs import ReedsShepp

#: The cost-aware planner's name (``planner=`` of :func:`planner.api.plan`, ``--planner``).
LATTICE = "lattice"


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

    Raises
    ------
    NoPathFound
        No path within the budget; when reversing is forbidden the message says so.
    """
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
