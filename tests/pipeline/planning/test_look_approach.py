"""The approach-only plan a robot follows to look at a handle when the map gives no full plan."""

import numpy as np
import pytest

from pipeline.geometry.se3 import invert
from pipeline.planning.base_path import FootprintChecker
from pipeline.planning.door_plan import hand_pose_W, plan_door_opening
from pipeline.planning.look_approach import is_approach_only, plan_look_approach
from pipeline.planning.scenarios import door_in_wall_map
from pipeline.planning.world import PlanningWorld
from plan_helpers import make_door, ring_of_walls_D, start_in_front  # this folder


@pytest.mark.parametrize("face", ["+y", "-y"])
def test_look_approach_stops_short_of_the_grasp_placement_facing_the_handle(robot, face):
    door = make_door(face=face)
    occupancy = door_in_wall_map(door.X_WD, door.width)
    start = start_in_front(door, face, distance=2.4)
    look = plan_look_approach(door, face, robot, occupancy, start, standoffs_m=(0.3,))
    full = plan_door_opening(door, face, robot, occupancy, start)
    assert look.ok and full.ok, (look.reason, full.reason)
    assert is_approach_only(look) and not is_approach_only(full)
    assert np.allclose(look.waypoints[0].base_xytheta, start)
    times = [w.t for w in look.waypoints]
    assert all(b > a for a, b in zip(times, times[1:]))
    end = look.waypoints[-1]
    assert np.allclose(end.a, robot.tuck_q)
    grasp_base = [w for w in full.waypoints if w.phase == "approach"][-1].base_xytheta
    p_WH = hand_pose_W(door, door.handle_on(face), robot.X_HE, 0.0)[:3, 3]
    # 0.3 m further from the handle than the grasp placement, on the line to it
    gap_look = np.linalg.norm(end.base_xytheta[:2] - p_WH[:2])
    gap_grasp = np.linalg.norm(grasp_base[:2] - p_WH[:2])
    assert gap_look - gap_grasp == pytest.approx(0.3, abs=0.05)
    # the base faces the handle (within the ready posture's own lateral offset)
    p_M = invert(end.M) @ np.append(p_WH, 1.0)
    assert p_M[0] > 0.5 and abs(np.arctan2(p_M[1], p_M[0])) < np.deg2rad(25.0)
    # every waypoint's footprint is free of the walls and the closed leaf
    checker = FootprintChecker(PlanningWorld(door, occupancy, start[:2]), robot.base.footprint_m[0],
                               robot.base.footprint_m[1], 0.0)
    assert checker.valid(np.array([w.base_xytheta for w in look.waypoints])).all()


def test_walled_in_robot_gets_no_look_approach(robot):
    door = make_door()
    start = start_in_front(door, "+y", distance=2.8)
    # walls all round the start, clear of every standoff placement
    occupancy = door_in_wall_map(door.X_WD, door.width, boxes_D=ring_of_walls_D(2.0, 3.6))
    look = plan_look_approach(door, "+y", robot, occupancy, start)
    assert not look.ok and not is_approach_only(look)
    assert "approach only" in look.reason and "path" in look.reason


def test_look_approach_refuses_bad_input(robot):
    door = make_door()
    start = start_in_front(door, "+y")
    with pytest.raises(ValueError, match="standoffs_m"):
        plan_look_approach(door, "+y", robot, None, start, standoffs_m=(-0.1,))
    with pytest.raises(ValueError, match="standoffs_m"):
        plan_look_approach(door, "+y", robot, None, start, standoffs_m=())
    with pytest.raises(ValueError):
        plan_look_approach(door, "+y", robot, None, start[:2])
    assert not plan_look_approach(door, "-y", robot, None, start).ok  # no handle on that face


def test_look_approach_stands_closer_when_the_room_behind_the_grasp_placement_is_short(robot):
    door = make_door()
    occupancy_open = door_in_wall_map(door.X_WD, door.width)
    start = start_in_front(door, "+y", distance=1.2)
    full = plan_door_opening(door, "+y", robot, occupancy_open, start)
    assert full.ok, full.reason
    grasp_base = [w for w in full.waypoints if w.phase == "approach"][-1].base_xytheta
    y_grasp_D = (invert(door.X_WD) @ np.array([grasp_base[0], grasp_base[1], 0.0, 1.0]))[1]
    # a wall across the room behind the grasp placement: a base 0.10 m further back fits, 0.25 m not
    half_length = robot.base.footprint_m[0] / 2.0
    y_wall = y_grasp_D + half_length + 0.20
    occupancy = door_in_wall_map(door.X_WD, door.width, boxes_D=((-0.6, y_wall, 1.5, y_wall + 0.1),))
    # the robot comes in from the side, between the wall and the door
    side = door.X_WD @ np.array([2.4, y_grasp_D, 0.0, 1.0])
    beside = np.array([side[0], side[1], grasp_base[2]])
    assert not plan_look_approach(door, "+y", robot, occupancy, beside, standoffs_m=(0.25, 0.45)).ok
    look = plan_look_approach(door, "+y", robot, occupancy, beside)
    assert look.ok and is_approach_only(look), look.reason
    assert "0.10 m behind" in look.reason
