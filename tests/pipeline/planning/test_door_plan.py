"""Door-opening trajectories: phases, hinge arc, limits, collisions, refusals."""

import json

import numpy as np
import pytest

from pipeline.geometry.se3 import make_transform, rot_z
from pipeline.io.ros_map import make_occupancy_map
from pipeline.planning.door_plan import (PHASES, PlanConfig, PlanResult, handle_pose_D, passable_angle_rad,
                                         plan_door_opening)
from pipeline.planning.validate import validate_plan
from pipeline.planning.scenarios import COMBINATIONS, door_in_wall_map, make_case
from plan_helpers import make_door, ring_of_walls_D, start_in_front  # this folder


@pytest.fixture(scope="module")
def pull_lever(robot):
    door = make_door()
    occupancy = door_in_wall_map(door.X_WD, door.width)
    plan = plan_door_opening(door, "+y", robot, occupancy, start_in_front(door, "+y"))
    return door, occupancy, plan


def test_pull_lever_plan_runs_every_phase_in_order(pull_lever, robot):
    door, occupancy, plan = pull_lever
    assert plan.ok, plan.reason
    phases = [w.phase for w in plan.waypoints]
    seen = list(dict.fromkeys(phases))
    assert seen == ["approach", "pre_grasp", "grasp", "turn", "unlatch", "swing", "release", "retreat"]
    assert all(PHASES.index(a) <= PHASES.index(b) for a, b in zip(phases, phases[1:]))
    t = np.array([w.t for w in plan.waypoints])
    assert np.all(np.diff(t) > 0)
    for w in plan.waypoints:  # each waypoint's hand pose is the FK of its (M, a)
        np.testing.assert_allclose(w.X_WE, robot.ee_pose(w.base_xytheta, w.a), atol=1e-9)
        np.testing.assert_allclose(w.M[:2, 3], w.base_xytheta[:2], atol=1e-12)
    assert plan.waypoints[-1].door_angle_rad == pytest.approx(plan.opening_angle_rad)
    json.dumps(plan.to_json())


def test_swing_keeps_the_hand_on_the_hinge_arc(pull_lever):
    door, _, plan = pull_lever
    handle = door.handle_on("+y")
    swing = [w for w in plan.waypoints if w.phase == "swing"]
    assert len(swing) >= 5
    for w in swing:
        X_DH = handle_pose_D(handle, 0.0, 0.0)
        p_H = door.X_WD @ make_transform(rot_z(w.door_angle_rad)) @ X_DH
        assert np.linalg.norm(w.X_WE[:3, 3] - p_H[:3, 3]) < 2e-3
        # equivalently: constant radius about the hinge axis and constant height
        r = np.linalg.norm((np.linalg.inv(door.X_WD) @ np.r_[w.X_WE[:3, 3], 1.0])[:2])
        assert r == pytest.approx(np.linalg.norm(X_DH[:2, 3]), abs=2e-3)
    # the leaf reached the target: the gap lets the base (0.5 m wide) through
    assert plan.opening_angle_rad == pytest.approx(passable_angle_rad(door, 0.5 + 2 * 0.05), abs=1e-9)


def test_a_push_door_is_swung_past_the_passable_angle_where_the_arm_can(robot):
    door = make_door(swing="cw", face="+y", htype="pull_bar")  # it opens away from the robot
    occupancy = door_in_wall_map(door.X_WD, door.width)
    start = start_in_front(door, "+y")
    passable = passable_angle_rad(door, robot.base.footprint_m[1] + 2 * PlanConfig().passage_clearance_m)
    plain = plan_door_opening(door, "+y", robot, occupancy, start, config=PlanConfig(push_overswing_rad=0.0))
    further = plan_door_opening(door, "+y", robot, occupancy, start)
    assert plain.ok and further.ok, (plain.reason, further.reason)
    assert plain.opening_angle_rad == pytest.approx(passable, abs=1e-9)
    assert passable < further.opening_angle_rad <= passable + PlanConfig().push_overswing_rad + 1e-9
    swing = [w.door_angle_rad for w in further.waypoints if w.phase == "swing"]
    assert swing[-1] == pytest.approx(further.opening_angle_rad) and np.all(np.diff(swing) > 0)
    assert validate_plan(further, door, robot, occupancy) == []
    assert further.aim_angle_rad == pytest.approx(passable, abs=1e-9)  # what an executor may stop at
    assert PlanResult.from_json(json.loads(json.dumps(further.to_json()))).aim_angle_rad == further.aim_angle_rad
    # a pull door is not swung further (the leaf comes towards the robot)
    pull = make_door(swing="ccw", face="+y", htype="pull_bar")
    pulled = plan_door_opening(pull, "+y", robot, door_in_wall_map(pull.X_WD, pull.width), start_in_front(pull, "+y"))
    assert pulled.ok and pulled.opening_angle_rad == pytest.approx(
        passable_angle_rad(pull, robot.base.footprint_m[1] + 2 * PlanConfig().passage_clearance_m), abs=1e-9)


def test_returned_plans_pass_limit_and_collision_checks_for_every_combination(robot):
    ok = 0
    for seed in range(len(COMBINATIONS)):
        case = make_case(seed)
        plan = plan_door_opening(case.door, case.face, robot, case.occupancy, case.base_start_xytheta)
        if not plan.ok:
            assert plan.reason
            continue
        ok += 1
        assert validate_plan(plan, case.door, robot, case.occupancy) == [], case.label
        for a, b in zip(plan.waypoints, plan.waypoints[1:]):
            dt = b.t - a.t
            assert np.all(np.abs(b.a - a.a) / dt <= robot.v_max + 1e-9)
            assert np.linalg.norm(b.base_xytheta[:2] - a.base_xytheta[:2]) / dt <= robot.base.max_linear_speed_mps + 1e-9
    assert ok >= 13  # of 16: push doors with a lever next to the jamb may be refused


def test_validate_plan_catches_a_collision(pull_lever, robot):
    door, occupancy, plan = pull_lever
    # the same trajectory in a world with a wall across the approach path must fail the check
    blocked = door_in_wall_map(door.X_WD, door.width, boxes_D=((-0.5, 0.9, 1.4, 1.1),))
    problems = validate_plan(plan, door, robot, blocked)
    assert any("collision" in p for p in problems)


def test_unreachable_handle_is_refused(robot):
    door = make_door(handle_height=2.3, door_height=2.6)
    plan = plan_door_opening(door, "+y", robot, None, start_in_front(door, "+y"))
    assert not plan.ok
    assert "reach" in plan.reason


def test_walled_in_robot_is_refused(robot):
    door = make_door()
    start = start_in_front(door, "+y", distance=2.2)
    occupancy = door_in_wall_map(door.X_WD, door.width, boxes_D=ring_of_walls_D(1.4, 3.0))  # around the start
    plan = plan_door_opening(door, "+y", robot, occupancy, start)
    assert not plan.ok
    assert "base path" in plan.reason


def test_blocked_door_front_names_the_colliding_part(robot):
    door = make_door()
    occupancy = door_in_wall_map(door.X_WD, door.width, boxes_D=((0.3, 0.25, 1.2, 0.6),))
    plan = plan_door_opening(door, "+y", robot, occupancy, start_in_front(door, "+y"))
    assert not plan.ok
    assert plan.colliding_part is not None and "walls" in plan.colliding_part


def test_base_goes_around_an_obstacle_with_ompl(robot):
    door = make_door(face="+y")
    occupancy = door_in_wall_map(door.X_WD, door.width, boxes_D=((-0.2, 1.3, 1.1, 1.7),))
    plan = plan_door_opening(door, "+y", robot, occupancy, start_in_front(door, "+y", distance=2.6))
    assert plan.ok, plan.reason
    assert "ompl" in plan.reason
    assert validate_plan(plan, door, robot, occupancy) == []


def test_face_without_handle_and_bad_input(robot):
    door = make_door(face="+y")
    plan = plan_door_opening(door, "-y", robot, None, start_in_front(door, "-y"))
    assert not plan.ok and "no handle" in plan.reason
    with pytest.raises(ValueError, match="base_xytheta"):
        plan_door_opening(door, "+y", robot, None, np.zeros(2))
    with pytest.raises(ValueError, match="face"):
        plan_door_opening(door, "up", robot, None, np.zeros(3))


def test_plan_without_a_map_and_with_the_face_chosen_from_the_robot_side(robot):
    door = make_door(swing="cw", face="-y", htype="knob")
    plan = plan_door_opening(door, None, robot, None, start_in_front(door, "-y"), config=PlanConfig(seed=3))
    assert plan.ok, plan.reason
    assert plan.face == "-y" and plan.handle_type == "knob"


def test_occupancy_built_in_the_test_is_honoured(robot):
    # a tiny hand-made map: a wall row at y = 2 m with a doorway, the door in it
    occ = np.zeros((80, 80))
    occ[39:41, :] = 1.0
    occupancy = make_occupancy_map(occ, 0.05, (0.0, 0.0, 0.0))
    X_WD = make_transform(np.eye(3), [1.5, 2.0, 0.0])
    door = make_door(origin=(1.5, 2.0), yaw=0.0)
    assert np.allclose(door.X_WD, X_WD)
    plan = plan_door_opening(door, "+y", robot, occupancy, np.array([2.0, 3.4, -1.2]))
    assert plan.ok, plan.reason
    assert validate_plan(plan, door, robot, occupancy) == []


def test_handle_too_thick_for_the_gripper_is_refused(robot):
    door = make_door(htype="knob")
    fat = door.handles[0].__class__(**{**door.handles[0].__dict__, "radius": 0.05})
    door = door.__class__(**{**door.__dict__, "handles": (fat,)})
    plan = plan_door_opening(door, "+y", robot, None, start_in_front(door, "+y"))
    assert not plan.ok and "gripper" in plan.reason


def test_plans_keep_the_acceleration_limits_and_stop_between_phases(pull_lever, robot):
    import dataclasses

    from pipeline.planning.door_plan import acceleration_limits, trajectory_coordinates
    from pipeline.planning.timing import waypoint_accelerations

    door, occupancy, plan = pull_lever
    wps = plan.waypoints
    coords = trajectory_coordinates(np.array([w.base_xytheta for w in wps]), np.array([w.a for w in wps]))
    dt = np.diff([w.t for w in wps])
    stops = np.array([a.phase != b.phase for a, b in zip(wps[:-1], wps[1:])] + [True])
    stops[0] = True
    acc = waypoint_accelerations(coords, dt, stops)
    a_max = np.asarray(acceleration_limits(robot, PlanConfig().accel_fraction).a_max)
    assert np.all(np.abs(acc) <= a_max * (1 + 1e-6))
    # at each phase boundary the robot can stop: every coordinate reaches it within a_max dt / 2
    v_in = np.abs(np.diff(coords, axis=0)) / dt[:, None]
    assert np.all(v_in[stops[1:]] <= a_max * dt[stops[1:], None] / 2 * (1 + 1e-6))
    # the same path three times faster breaks the limits, and the check says so
    fast = dataclasses.replace(plan, waypoints=tuple(dataclasses.replace(w, t=w.t / 3.0) for w in wps))
    assert any("acceleration above the limit" in p for p in validate_plan(fast, door, robot, occupancy))
    # without the acceleration pass the same plan is shorter (speed limits only)
    quick = plan_door_opening(door, "+y", robot, occupancy, start_in_front(door, "+y"),
                              config=PlanConfig(accel_fraction=0.0))
    assert quick.ok and quick.waypoints[-1].t < wps[-1].t
