"""Goals on a shared floor: pick one clear of the other carts (the traffic schedule refuses the rest)."""

from __future__ import annotations

from typing import Any

#: [m] a goal this far from every other cart never lies in its reserved footprint (0.25 m + 0.10 m margin,
#: twice: the traffic schedule answers 409 GOAL_OCCUPIED closer than about 0.7 m)
GOAL_CLEARANCE = 0.8


def clear_goal(api: Any, robot: str, offsets, theta: float = 0.0) -> tuple[float, float, float]:
    """The first ``robot``-relative goal (offsets [m] from its current position) clear of the other carts.

    The carts of this folder share one floor and move from test to test, so a goal written as a fixed
    point may land in the footprint another test left a cart in."""
    here = api.robot(robot).pose
    others = [r.pose for r in api.robots() if r.id != robot and r.pose is not None]
    for dx, dy in offsets:
        x, y = here[0] + dx, here[1] + dy
        if all((x - o[0]) ** 2 + (y - o[1]) ** 2 > GOAL_CLEARANCE ** 2 for o in others):
            return (x, y, theta)
    raise AssertionError(f"no goal clear of the other carts around {robot} at {here}: {others}")
