"""The base's approach path (planning.base_path): around an obstacle with OMPL, from any yaw."""

import numpy as np
import pytest

from pipeline.planning.base_path import FootprintChecker, plan_base_path
from pipeline.planning.scenarios import door_in_wall_map
from pipeline.planning.world import PlanningWorld
from plan_helpers import make_door  # this folder


@pytest.mark.parametrize("start_yaw", [np.pi - 0.03, np.pi + 0.03, -np.pi - 0.03, 3 * np.pi + 0.03])
def test_a_path_round_a_cabinet_from_a_start_yaw_past_pi(start_yaw):
    door = make_door(yaw=0.0, origin=(0.0, 0.0))
    # a cabinet straight between the start and the goal, in front of the +y face
    occupancy = door_in_wall_map(door.X_WD, door.width, boxes_D=((0.0, 1.2, 0.9, 1.6),))
    start = np.array([0.45, 2.4, start_yaw])
    goal = np.array([0.45, 0.8, np.pi / 2])
    checker = FootprintChecker(PlanningWorld(door, occupancy, start[:2]), 0.6, 0.5, 0.05)
    path, how = plan_base_path(checker, start, goal, time_limit_s=1.0, step_m=0.1, step_rad=0.2, seed=3)
    assert path is not None, how
    assert how == "ompl"  # the straight line is blocked
    np.testing.assert_allclose(path[0, :2], start[:2])
    assert np.cos(path[0, 2] - start_yaw) == pytest.approx(1.0)
    np.testing.assert_allclose(path[-1], goal, atol=1e-9)
    assert checker.valid(path).all()
    steps = np.abs((np.diff(path[:, 2]) + np.pi) % (2 * np.pi) - np.pi)
    assert np.all(steps <= 0.2 + 1e-9) and np.all(np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1) <= 0.1 + 1e-9)
