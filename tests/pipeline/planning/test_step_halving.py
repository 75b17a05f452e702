"""Cartesian steps that make the joints jump are halved before they count as an IK branch flip:
a coarse step across a fast-changing stretch of the arm's IK is not a flip."""

import numpy as np
import pytest

from pipeline.geometry.se3 import make_transform
from pipeline.planning.door_plan import PlanConfig, _Planner, _Refusal, _Sample, plan_door_opening
from pipeline.planning.scenarios import door_in_wall_map
from pipeline.planning.world import PlanningWorld
from plan_helpers import make_door, start_in_front  # this folder


def _largest_cartesian_joint_step(plan) -> float:
    steps = [np.max(np.abs(np.asarray(b.a) - np.asarray(a.a)))
             for a, b in zip(plan.waypoints, plan.waypoints[1:]) if a.phase == b.phase and b.phase in ("turn", "swing")]
    return float(max(steps))


def _case(face):
    door = make_door(face=face)
    return door, door_in_wall_map(door.X_WD, door.width), start_in_front(door, face)


def test_a_jump_limit_the_plain_steps_break_is_met_by_halved_steps(robot):
    door, occupancy, start = _case("+y")
    plain = plan_door_opening(door, "+y", robot, occupancy, start)
    assert plain.ok, plain.reason
    # a limit under the plain plan's largest step: refused without halving, planned with it
    limit = 0.6 * _largest_cartesian_joint_step(plain)
    refused = plan_door_opening(door, "+y", robot, occupancy, start,
                                config=PlanConfig(max_joint_jump_rad=limit, max_step_halvings=0))
    assert not refused.ok and "flip" in refused.reason, refused.reason
    halved = plan_door_opening(door, "+y", robot, occupancy, start,
                               config=PlanConfig(max_joint_jump_rad=limit, max_step_halvings=3))
    assert halved.ok, halved.reason
    assert _largest_cartesian_joint_step(halved) <= limit + 1e-9
    assert len(halved.waypoints) > len(plain.waypoints)
    assert halved.opening_angle_rad == pytest.approx(plain.opening_angle_rad)


def test_a_halved_push_swing_still_reaches_its_aim(robot):
    # a push door's swing may stop past its aim where the arm runs out, never before it: the poses
    # followed count there, not the samples the halving adds
    door, occupancy, start = _case("-y")
    plain = plan_door_opening(door, "-y", robot, occupancy, start)
    assert plain.ok and plain.aim_angle_rad is not None, plain.reason
    limit = 0.6 * _largest_cartesian_joint_step(plain)
    halved = plan_door_opening(door, "-y", robot, occupancy, start,
                               config=PlanConfig(max_joint_jump_rad=limit, max_step_halvings=3))
    assert halved.ok, halved.reason
    assert len(halved.waypoints) > len(plain.waypoints)
    assert _largest_cartesian_joint_step(halved) <= limit + 1e-9
    assert halved.opening_angle_rad >= halved.aim_angle_rad - 1e-9


def test_enough_counts_the_poses_followed_not_the_halved_samples(robot):
    # a line of hand poses whose last ones are out of reach: with halved steps there are more
    # samples than poses, and a partial result is taken only when ``enough`` poses were reached
    door, occupancy, start = _case("+y")
    q0 = robot.posture_q.copy()
    X0 = robot.ee_pose(start, q0)
    poses = [(X0 @ make_transform(None, [0.0, 0.0, 0.02 * (k + 1)]), 0.0, 0.0) for k in range(3)]
    poses += [(X0 @ make_transform(None, [0.0, 0.0, 3.0 + k]), 0.0, 0.0) for k in range(3)]  # unreachable
    world = PlanningWorld(door, occupancy, start[:2])
    plain = _Planner(door, door.handles[0], robot, world, PlanConfig())
    first = plain.cartesian([_Sample("grasp", start, q0)], poses[:1], "grasp", allow_base=False)
    limit = 0.7 * float(np.max(np.abs(first[0].q - q0)))  # one halving is enough for a 2 cm step
    planner = _Planner(door, door.handles[0], robot, world, PlanConfig(max_joint_jump_rad=limit))
    reached = planner.cartesian([_Sample("grasp", start, q0)], poses, "grasp", allow_base=False, enough=3)
    assert len(reached) > 3  # three poses, each reached in halved steps
    with pytest.raises(_Refusal, match="cannot follow"):
        planner.cartesian([_Sample("grasp", start, q0)], poses, "grasp", allow_base=False, enough=4)
