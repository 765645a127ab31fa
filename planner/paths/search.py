"""Obstacle-aware Reeds-Shepp planning with an OMPL sampling planner, then simplification.

Validity of a state is one lookup per footprint circle in the map's clearance field.  OMPL
checks motions at discrete points ``check_step`` apart; the checker therefore demands an
extra margin covering how far the footprint can move between two checked points, and the
final path is re-checked densely by the caller.
"""

from __future__ import annotations

import math

import numpy as np

from planner.errors import NoPathFound
from planner.maps.map import Map
from planner.paths.rs import ReedsShepp

#: Planners that can be selected by name (the default is chosen from bench/planner.py data).
PLANNERS = ("RRTConnect", "AORRTC", "BITstar", "RRTstar", "InformedRRTstar", "PRMstar", "KPIECE1", "RRT")
#: Chosen by bench/planner.py (3 maps x 8 fixed queries x 2 runs, 1 s budget, shortcutting and the
#: certified swept check on): AORRTC had the highest success rate (98 %; KPIECE1 96 %, RRTConnect and
#: PRMstar 94 %, BITstar and RRTstar 92 %) and the best arrival time (planning latency + trajectory
#: duration), on average 7.6 % above the per-query best (RRTstar 8.2 %, BITstar 8.5 %, PRMstar 9.0 %,
#: KPIECE1 10.1 %, RRTConnect 13.3 %).  Being anytime, it uses its whole budget share.
DEFAULT_PLANNER = "AORRTC"
#: Spacing of OMPL's motion checks as a fraction of the map resolution.
CHECK_STEP_FACTOR = 2.0

_log_quiet = False
_seeded = False


def _quiet_ompl() -> None:
    global _log_quiet
    if not _log_quiet:
        from ompl import util as ou

        ou.setLogLevel(ou.LOG_NONE)  # failures are reported by our own exceptions
        _log_quiet = True


def _make_planner(name: str, si):
    from ompl import geometric as og

    if name not in PLANNERS:
        raise ValueError(f"unknown planner {name!r} (choose from {', '.join(PLANNERS)})")
    return getattr(og, name)(si)


def _ompl_yaw(theta: float) -> float:
    """theta [rad] in OMPL's SO(2) bounds [-pi, pi): pi (allowed by our (-pi, pi] wrap) fails its
    satisfiesBounds, so a start or goal heading exactly pi made every sampling planner give up at once."""
    theta = float(theta)
    return -math.pi if theta >= math.pi else theta


def plan_states(
    world: Map,
    rs: ReedsShepp,
    start,
    goal,
    time_budget: float,
    planner: str = DEFAULT_PLANNER,
    seed: int | None = None,
    simplify: bool = True,
) -> np.ndarray:
    """Waypoints (n, 3) of a collision-free Reeds-Shepp path from ``start`` to ``goal``.

    Raises
    ------
    NoPathFound
        If the planner finds no exact solution within ``time_budget`` [s].
    """
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    _quiet_ompl()
    global _seeded
    if seed is not None and not _seeded:
        # OMPL accepts a seed only before its first random draw in the process.
        ou.RNG.setSeed(int(seed))
        _seeded = True
    space = ob.ReedsSheppStateSpace(rs.rho)
    bounds = ob.RealVectorBounds(2)
    xmin, ymin, xmax, ymax = world.bounds
    bounds.setLow(0, xmin)
    bounds.setLow(1, ymin)
    bounds.setHigh(0, xmax)
    bounds.setHigh(1, ymax)
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    offsets, radius = world.footprint.circles()
    reach = float(np.max(np.abs(offsets))) if offsets.size else 0.0
    check_step = CHECK_STEP_FACTOR * world.resolution  # [m] arc length between checked states
    # A point of the footprint at distance <= reach + radius from M moves at most
    # (1 + (reach + radius)/rho) per metre of arc: half a step of that is the extra margin.
    extra = 0.5 * check_step * (1.0 + (reach + radius) / rs.rho)
    # ... but never more than the start and goal themselves have (the final dense check decides).
    slack = world.footprint_clearance(
        np.array([start[0], goal[0]]), np.array([start[1], goal[1]]), np.array([start[2], goal[2]])
    )
    extra = max(0.0, min(extra, float(slack.min())))
    clear = world.clearance
    ny, nx = clear.shape
    ox, oy = world.grid_origin
    inv_res = 1.0 / world.resolution
    need = radius + world.footprint.margin + extra
    offs = [float(o) for o in offsets]

    def is_valid(state) -> bool:
        x, y, th = state.getX(), state.getY(), state.getYaw()
        c, s = math.cos(th), math.sin(th)
        for o in offs:
            # int() truncates towards 0: a point just outside the grid lands in its occupied outer ring
            ix = int((x + c * o - ox) * inv_res)
            iy = int((y + s * o - oy) * inv_res)
            if ix < 0 or iy < 0 or ix >= nx or iy >= ny or clear[iy, ix] < need:
                return False
        return True

    ss.setStateValidityChecker(is_valid)
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(min(0.5, check_step / max(space.getMaximumExtent(), 1e-9)))
    a = space.allocState()
    b = space.allocState()
    a.setXY(float(start[0]), float(start[1]))
    a.setYaw(_ompl_yaw(start[2]))
    b.setXY(float(goal[0]), float(goal[1]))
    b.setYaw(_ompl_yaw(goal[2]))
    ss.setStartAndGoalStates(a, b)
    ss.setPlanner(_make_planner(planner, si))
    ss.solve(float(time_budget))
    if not (ss.haveSolutionPath() and ss.haveExactSolutionPath()):
        ss.clear()
        raise NoPathFound(f"no collision-free path found within {time_budget:g} s ({planner})")
    if simplify:
        ss.simplifySolution(max(0.05, 0.2 * float(time_budget)))
    path = ss.getSolutionPath()
    pts = np.array([(s.getX(), s.getY(), s.getYaw()) for s in path.getStates()], dtype=float)
    ss.clear()
    pts[0] = start
    pts[-1] = goal
    return pts
