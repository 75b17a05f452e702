"""``--modes nomap`` (issue 29): the robot put in front of a door it has no map entry for looks,
builds the door from what it saw, plans and opens it (pipeline.execution.nomap)."""

import numpy as np
import pytest

from pipeline.eval.sweep import load_detector
from pipeline.execution.nomap import NoMapConfig, place_in_front, survey_doubt
from pipeline.execution.trial import TrialConfig, make_trial_case, run_trial, trial_seed
from pipeline.execution.trials import SweepConfig, TrialVariant, parse_trial_variants
from pipeline.geometry.footprint import footprint_corners_W
from pipeline.io.ros_map import make_occupancy_map
from pipeline.physics.dynamics import mechanics_ranges
from pipeline.planning.look_approach import is_approach_only, plan_stand_still
from pipeline.robot.model import load_default_robot


@pytest.mark.parametrize("index", [0, 3, 5, 10])
def test_the_robot_is_put_facing_the_leaf_clear_of_the_walls(index):
    robot = load_default_robot()
    case = make_trial_case(index, trial_seed(0, index))
    rng = np.random.default_rng(index)
    base = place_in_front(case.door, case.face, case.occupancy, robot.base.footprint_m, rng)
    p_D = np.linalg.inv(case.door.X_WD) @ np.array([base[0], base[1], 0.0, 1.0])
    side = 1.0 if case.face == "+y" else -1.0
    assert 0.75 <= side * p_D[1] <= 1.75 and abs(p_D[0] - case.door.width / 2.0) <= 0.1 + 1e-9
    facing = np.array([np.cos(base[2]), np.sin(base[2])])
    into_leaf = -side * case.door.X_WD[:2, 1]
    assert facing @ into_leaf > np.cos(np.deg2rad(5.0)) - 1e-9
    corners = footprint_corners_W(base, robot.base.footprint_m)
    assert not case.occupancy.is_occupied_W(corners).any()


def test_the_placement_keeps_to_what_the_trial_calls_clear():
    robot = load_default_robot()
    case = make_trial_case(3, trial_seed(0, 3))
    X_DW = np.linalg.inv(case.door.X_WD)

    def near(base):  # only poses within 1.05 m of the leaf
        return abs((X_DW @ np.array([base[0], base[1], 0.0, 1.0]))[1]) <= 1.05

    base = place_in_front(case.door, case.face, case.occupancy, robot.base.footprint_m, np.random.default_rng(1),
                          clear=near)
    assert near(base)
    with pytest.raises(ValueError, match="placement"):
        place_in_front(case.door, case.face, case.occupancy, robot.base.footprint_m, np.random.default_rng(1),
                       clear=lambda b: False)


def test_no_room_in_front_is_refused():
    robot = load_default_robot()
    case = make_trial_case(0, trial_seed(0, 0))
    walled = make_occupancy_map(np.ones((40, 40)), 0.1, (-2.0, -2.0, 0.0))
    with pytest.raises(ValueError, match="placement"):
        place_in_front(case.door, case.face, walled, robot.base.footprint_m, np.random.default_rng(0))
    with pytest.raises(ValueError, match="face"):
        place_in_front(case.door, "+x", case.occupancy, robot.base.footprint_m, np.random.default_rng(0))


def test_a_survey_estimate_is_doubted_for_what_no_handle_is():
    from pipeline.perception.estimate import HandleEstimate

    def est(z, confidence):
        return HandleEstimate(found=True, reason="ok", method="test", p_WH=np.array([1.0, 0.0, z]), confidence=confidence)

    assert survey_doubt(est(1.02, 0.9)) == ""
    assert "confidence 0.20" in survey_doubt(est(1.02, 0.2))
    assert "0.45 m high" in survey_doubt(est(0.45, 0.9))  # a kick plate's edge
    assert "1.60 m high" in survey_doubt(est(1.60, 0.9))  # a sign at eye height
    assert survey_doubt(HandleEstimate.not_found("nothing boxed", "test")).startswith("no handle (nothing boxed")
    assert survey_doubt(est(0.45, 0.9), NoMapConfig(handle_height_m=(0.3, 1.3))) == ""


def test_standing_still_is_an_approach_only_plan():
    robot = load_default_robot()
    plan = plan_stand_still(robot, np.array([0.5, -0.2, 1.0]), robot.tuck_q)
    assert plan.ok and is_approach_only(plan)
    assert np.allclose(plan.waypoints[-1].base_xytheta, [0.5, -0.2, 1.0]) and np.allclose(plan.waypoints[-1].a, robot.tuck_q)


def test_nomap_runs_at_one_prior_scale_and_needs_the_learned_detector():
    variants = parse_trial_variants(["perception", "nomap"], prior_scales=[0.5, 1.0])
    assert [v.name for v in variants if v.mode == "nomap"] == ["nomap"]
    with pytest.raises(ValueError, match="nomap has no map"):
        SweepConfig(variants=(TrialVariant("nomap"),), detector="prior")


def test_a_door_with_no_map_entry_is_seen_built_and_opened():
    """Seed 0 door 3 (a push door with a lever, a 5 N·m closer): the survey finds the handle and
    both leaf edges; the door built from them is within a centimetre of the true width, on the
    right hinge, with the right handle type; the robot opens it."""
    index, seed = 3, trial_seed(0, 3)
    config = TrialConfig(mode="nomap", dynamics=mechanics_ranges("gentle"), record=True)
    result, record = run_trial(index, seed, config, detector=load_detector("learned"))
    assert result.map_error == "no map entry" and result.prior_error_mm is None
    seen = result.door_seen
    assert seen["made"] and seen["hinge_right"] and seen["handle_type_right"], seen
    assert abs(seen["width_error_mm"]) < 10.0
    assert result.opened, result.cause
    events = [text for _, text in record.events]
    assert any(text.startswith("survey: the door as seen: lever, leaf ") for text in events)
    stages = [e["stage"] for e in record.estimates]
    assert stages[0] == "survey" and "look" in stages  # the survey, then the close look on the door as seen
    # the close look on the door as seen is better than the survey from over a metre, within the
    # lever's grip (whose length the survey measured from its points)
    survey = next(e for e in record.estimates if e["stage"] == "survey")
    assert result.estimate_found and result.estimate_error_mm < min(30.0, survey["error_mm"])
    assert result.swing_by_touch in ("push", "pull")  # the probe runs: no map says the swing


def test_a_handle_type_misread_from_afar_is_read_again_closer():
    """Seed 0 door 10 (a push bar): the survey from 1.2 m reads a lever (the bar cut short by its
    box), the no-map look from the standoff in front of it a push bar; the door is rebuilt with
    it, its leaf as the survey measured it."""
    index, seed = 10, trial_seed(0, 10)
    config = TrialConfig(mode="nomap", dynamics=mechanics_ranges("gentle"), record=True)
    result, record = run_trial(index, seed, config, detector=load_detector("learned"))
    events = [text for _, text in record.events]
    assert any(text.startswith("survey: the door as seen: lever") for text in events)
    assert any(text.startswith("survey: the close look reads a push_bar where the survey read a lever") for text in events)
    seen = result.door_seen
    assert seen["handle_type"] == "push_bar" and seen["handle_type_right"]
    assert seen["hinge_right"] and abs(seen["width_error_mm"]) < 10.0
    assert "grasp missed" not in result.cause
