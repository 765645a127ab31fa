"""The traffic scenarios, shared by the tests and ``bench/traffic.py`` (pure planning code).

- :func:`crossing`: four carts at (0, 0), (0, 1), (0, 2), (0, 3) heading +x, goals (3, 3), (3, 2), (3, 1),
  (3, 0): every path crosses every other;
- :func:`corridor`: two 4 x 5 m rooms joined by a 1.5 m wide, 4 m long corridor, three carts in each room
  going to the other's corners;
- :func:`random_goals`: eight carts in an 8 x 8 m room, twenty seeded random goals (each goal at least
  :data:`GOAL_SPACING` from every start and every other goal).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.api import plan
from planner.maps.map import Map, map_from_dict

#: Planner used by the scenarios when obstacles block the direct path (fast, seeded).
SCENARIO_PLANNER = "RRTConnect"
#: Its time budget [s].
SCENARIO_BUDGET = 0.5
#: Least distance between two random goals, and between a goal and a start [m].
GOAL_SPACING = 0.9
#: Corridor width [m].
CORRIDOR_WIDTH = 1.5


@dataclass
class Scenario:
    """Starts {robot: pose}, jobs [(robot, goal pose)] in posting order, the map (None: free space)."""

    name: str
    starts: dict[str, tuple[float, float, float]]
    jobs: list[tuple[str, tuple[float, float, float]]]
    world: Map | None = None


def make_plan_fn(seed: int = 1, planner: str = SCENARIO_PLANNER, budget: float = SCENARIO_BUDGET):
    """``plan_fn(start, goal, map)`` for :func:`traffic.testing.sim.run_goals`: planner.api.plan, seeded."""

    def plan_fn(start, goal, world):
        return plan(start, goal, map=world, planner=planner, time_budget=budget, seed=seed)

    return plan_fn


def crossing() -> Scenario:
    """Four carts crossing: every path crosses every other."""
    starts = {f"cart{i + 1}": (0.0, float(i), 0.0) for i in range(4)}
    jobs = [(f"cart{i + 1}", (3.0, float(3 - i), 0.0)) for i in range(4)]
    return Scenario("crossing", starts, jobs)


def corridor_map() -> Map:
    """Rooms [0, 4] x [0, 5] and [8, 12] x [0, 5] joined by a corridor [4, 8] x [1.75, 3.25]."""
    lo, hi = 2.5 - 0.5 * CORRIDOR_WIDTH, 2.5 + 0.5 * CORRIDOR_WIDTH
    walls = [
        {"polygon": [[4.0, 0.0], [8.0, 0.0], [8.0, lo], [4.0, lo]]},
        {"polygon": [[4.0, hi], [8.0, hi], [8.0, 5.0], [4.0, 5.0]]},
    ]
    return map_from_dict(
        {"bounds": [0.0, 0.0, 12.0, 5.0], "obstacles": walls, "footprint": {"radius": 0.25, "margin": 0.05}}
    )


def corridor() -> Scenario:
    """Six carts swapping ends of the corridor: three leave each room for the other's corners, posted
    alternately (west 1, east 1, west 2, ...)."""
    west = [(0.6, 1.7, 0.0), (0.6, 2.5, 0.0), (0.6, 3.3, 0.0)]
    east = [(11.4, 1.7, math.pi), (11.4, 2.5, math.pi), (11.4, 3.3, math.pi)]
    west_goals = [(1.4, 0.5, math.pi), (1.4, 4.5, math.pi), (2.8, 0.5, math.pi)]  # for the east carts
    east_goals = [(10.6, 0.5, 0.0), (10.6, 4.5, 0.0), (9.2, 0.5, 0.0)]  # for the west carts
    starts = {}
    jobs = []
    for i in range(3):
        starts[f"w{i + 1}"] = west[i]
        starts[f"e{i + 1}"] = east[i]
    for i in range(3):
        jobs.append((f"w{i + 1}", east_goals[i]))
        jobs.append((f"e{i + 1}", west_goals[i]))
    return Scenario("corridor", starts, jobs, corridor_map())


def random_goals(seed: int = 7, n_carts: int = 8, n_goals: int = 20, size: float = 8.0) -> Scenario:
    """Eight carts on a row along the room's south wall, twenty seeded goals, dealt round-robin."""
    rng = np.random.default_rng(seed)
    starts = {
        f"cart{i + 1}": (0.8 + i * (size - 1.6) / (n_carts - 1), 0.8, math.pi / 2) for i in range(n_carts)
    }
    taken = [np.array(p[:2]) for p in starts.values()]
    jobs = []
    while len(jobs) < n_goals:
        p = rng.uniform(0.8, size - 0.8, size=2)
        if all(np.hypot(*(p - q)) >= GOAL_SPACING for q in taken):
            taken.append(p)
            robot = f"cart{len(jobs) % n_carts + 1}"
            jobs.append((robot, (float(p[0]), float(p[1]), float(rng.uniform(-math.pi, math.pi)))))
    world = map_from_dict(
        {"bounds": [0.0, 0.0, size, size], "obstacles": [], "footprint": {"radius": 0.25, "margin": 0.05}}
    )
    return Scenario("random", starts, jobs, world)


SCENARIOS = {"crossing": crossing, "corridor": corridor, "random": random_goals}
