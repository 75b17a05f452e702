"""Replanning when the handle estimate moves by more than xi."""

import numpy as np
import pytest

from pipeline.geometry.se3 import make_transform, rot_z, se3_distance
from pipeline.planning.door_plan import plan_door_opening, validate_plan
from pipeline.planning.replan import corrected_door, replan_if_needed, state_at
from pipeline.planning.scenarios import door_in_wall_map
from plan_helpers import make_door, start_in_front  # this folder
from pipeline.robot.model import load_default_robot


@pytest.fixture(scope="module")
def setup():
    robot = load_default_robot()
    door = make_door()
    occupancy = door_in_wall_map(door.X_WD, door.width, room_half_m=5.0)
    plan = plan_door_opening(door, "+y", robot, occupancy, start_in_front(door, "+y", distance=2.5))
    assert plan.ok, plan.reason
    X_WH = door.X_WD @ door.handle_on("+y").X_DH
    return robot, door, occupancy, plan, X_WH


def test_small_moves_keep_the_plan(setup):
    robot, door, occupancy, plan, X_WH = setup
    X_new = X_WH.copy()
    X_new[0, 3] += 0.004
    assert replan_if_needed(plan, 1.0, X_WH, X_new, xi_m=0.01, door=door, robot=robot, occupancy=occupancy) is None


def test_large_move_rebuilds_from_the_current_state(setup):
    robot, door, occupancy, plan, X_WH = setup
    approach = [w for w in plan.waypoints if w.phase == "approach"]
    t_now = approach[len(approach) // 2].t
    now = state_at(plan, t_now)
    shift = make_transform(rot_z(0.03), [0.05, -0.03, 0.0])
    X_new = shift @ X_WH
    assert se3_distance(X_WH, X_new) > 0.02
    new = replan_if_needed(plan, t_now, X_WH, X_new, xi_m=0.02, door=door, robot=robot, occupancy=occupancy)
    assert new is not None and new.ok, new.reason if new else None
    np.testing.assert_allclose(new.waypoints[0].base_xytheta, now.base_xytheta, atol=1e-12)
    np.testing.assert_allclose(new.waypoints[0].a, now.a, atol=1e-12)
    moved = corrected_door(door, X_WH, X_new)
    np.testing.assert_allclose(moved.X_WD @ moved.handle_on("+y").X_DH, X_new, atol=1e-12)
    # the new plan grasps the moved handle and is sound in the same map
    grasp = [w for w in new.waypoints if w.phase == "grasp"][-1]
    assert np.linalg.norm(grasp.X_WE[:3, 3] - X_new[:3, 3]) < 1e-3
    assert validate_plan(new, moved, robot, occupancy) == []


def test_no_replan_once_the_hand_holds_the_handle(setup):
    robot, door, occupancy, plan, X_WH = setup
    t_swing = next(w.t for w in plan.waypoints if w.phase == "swing")
    X_new = make_transform(None, [0.1, 0, 0]) @ X_WH
    res = replan_if_needed(plan, t_swing, X_WH, X_new, xi_m=0.02, door=door, robot=robot, occupancy=occupancy)
    assert res is not None and not res.ok and "swing" in res.reason
