"""Cartesian steps that make the joints jump are halved before they count as an IK branch flip:
a coarse step across a fast-changing stretch of the arm's IK is not a flip."""

import numpy as np

from pipeline.planning.door_plan import PlanConfig, plan_door_opening
from pipeline.planning.scenarios import door_in_wall_map
from plan_helpers import make_door, start_in_front  # this folder


def _largest_cartesian_joint_step(plan) -> float:
    steps = [np.max(np.abs(np.asarray(b.a) - np.asarray(a.a)))
             for a, b in zip(plan.waypoints, plan.waypoints[1:]) if a.phase == b.phase and b.phase in ("turn", "swing")]
    return float(max(steps))


def test_a_jump_limit_the_plain_steps_break_is_met_by_halved_steps(robot):
    door = make_door()
    occupancy = door_in_wall_map(door.X_WD, door.width)
    start = start_in_front(door, "+y")
    plain = plan_door_opening(door, "+y", robot, occupancy, start)
    assert plain.ok, plain.reason
    coarse = _largest_cartesian_joint_step(plain)
    # a limit under the plain plan's largest step: refused without halving, planned with it
    limit = 0.6 * coarse
    refused = plan_door_opening(door, "+y", robot, occupancy, start,
                                config=PlanConfig(max_joint_jump_rad=limit, max_step_halvings=0))
    assert not refused.ok and "flip" in refused.reason, refused.reason
    halved = plan_door_opening(door, "+y", robot, occupancy, start,
                               config=PlanConfig(max_joint_jump_rad=limit, max_step_halvings=3))
    assert halved.ok, halved.reason
    assert _largest_cartesian_joint_step(halved) <= limit + 1e-9
    assert len(halved.waypoints) > len(plain.waypoints)
    assert halved.opening_angle_rad == plain.opening_angle_rad
