"""A start or goal heading exactly pi (inside our (-pi, pi] wrap) reaches OMPL's sampling planners."""

import math

import pytest

from planner.api import plan
from planner.maps.map import map_from_dict

pytestmark = pytest.mark.unit

# a wall between start and goal, so the sampling planner (not the exact direct path) must answer
WALL = {"bounds": [0, 0, 6, 4], "obstacles": [{"polygon": [[2.8, 0.0], [3.2, 0.0], [3.2, 2.6], [2.8, 2.6]]}]}


@pytest.mark.parametrize("theta", [math.pi, -math.pi, 3.14])
def test_sampling_planner_accepts_heading_pi(theta):
    world = map_from_dict(WALL)
    ref = plan((5.0, 1.0, theta), (1.0, 1.0, theta), map=world, planner="RRTConnect", time_budget=1.0, seed=3)
    end = ref.sample(ref.duration)
    assert math.hypot(end.x - 1.0, end.y - 1.0) < 1e-6
    assert ref.path_poses()[:, 1].max() > 2.6  # round the wall
