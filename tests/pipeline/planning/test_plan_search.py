"""The planner's search order: a plan names the candidate (stance and grasp, swing strategy) it
came from, a replan may try that one first, and the square grasps can be left out."""

import json

import numpy as np
import pytest

from pipeline.planning.door_plan import PlanConfig, PlanResult, plan_door_opening
from pipeline.planning.scenarios import door_in_wall_map
from plan_helpers import make_door, start_in_front  # this folder


@pytest.fixture(scope="module")
def lever(robot):
    door = make_door()
    occupancy = door_in_wall_map(door.X_WD, door.width)
    start = start_in_front(door, "+y")
    plan = plan_door_opening(door, "+y", robot, occupancy, start)
    assert plan.ok, plan.reason
    return door, occupancy, start, plan


def _joints(plan: PlanResult) -> np.ndarray:
    return np.array([w.a for w in plan.waypoints])


def test_a_plan_names_its_candidate_and_preferring_it_rebuilds_the_same_plan(robot, lever):
    door, occupancy, start, plan = lever
    k, s = plan.candidate
    assert k >= 0 and s >= 0
    again = plan_door_opening(door, "+y", robot, occupancy, start, config=PlanConfig(prefer_candidate=plan.candidate))
    assert again.ok and again.candidate == plan.candidate
    assert np.array_equal(_joints(again), _joints(plan))  # the planner is deterministic
    assert PlanResult.from_json(json.loads(json.dumps(plan.to_json()))).candidate == plan.candidate
    refused = plan_door_opening(door, "+y", robot, occupancy, start + np.array([9.0, 0.0, 0.0]))
    assert refused.candidate is None


def test_a_preferred_candidate_that_works_is_taken_else_the_usual_order_decides(robot, lever):
    door, occupancy, start, plan = lever
    taken = 0
    for k in range(6):
        res = plan_door_opening(door, "+y", robot, occupancy, start, config=PlanConfig(prefer_candidate=(k, 0)))
        assert res.ok, res.reason
        if res.candidate[0] == k:
            taken += 1
        else:  # k gave no plan: the rest in the usual order, which is where the plain search ended
            assert res.candidate == plan.candidate and np.array_equal(_joints(res), _joints(plan))
    assert taken >= 2  # several stances work on this open door: the preference is honoured
    out_of_range = plan_door_opening(door, "+y", robot, occupancy, start, config=PlanConfig(prefer_candidate=(999, 0)))
    assert out_of_range.candidate == plan.candidate


def test_without_square_grasps_only_the_yawed_ones_are_tried(robot, lever):
    door, occupancy, start, plan = lever
    yawed = plan_door_opening(door, "+y", robot, occupancy, start, config=PlanConfig(square_grasps=False))
    assert yawed.ok, yawed.reason

    def approach_axis(p: PlanResult) -> np.ndarray:
        grasp = [w for w in p.waypoints if w.phase == "grasp"][-1]
        return grasp.X_WE[:3, 2]

    tilt = np.degrees(np.arccos(np.clip(approach_axis(yawed) @ approach_axis(plan), -1.0, 1.0)))
    assert tilt == pytest.approx(30.0, abs=1.0)  # PlanConfig.grasp_yaw_options_rad: ±30°
    bar = make_door(swing="cw", htype="push_bar")
    bar_occupancy = door_in_wall_map(bar.X_WD, bar.width)
    refused = plan_door_opening(bar, "+y", robot, bar_occupancy, start_in_front(bar, "+y"),
                                config=PlanConfig(square_grasps=False))
    assert not refused.ok and "no grasp to try" in refused.reason  # a push bar has no yawed grasps
