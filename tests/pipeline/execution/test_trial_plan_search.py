"""The trial's planner settings in turn, and the replan's memory of what gave the plan in force."""

from pipeline.execution.trial import TrialConfig, _plan_configs, _PlanSearch
from pipeline.planning.door_plan import PlanResult


def test_settings_go_from_wide_margins_to_yawed_grasps_without_repeating_the_square_ones():
    config = TrialConfig()
    wide, tight, yawed = _plan_configs(config)
    assert wide.grasp_yaw_options_rad == () and tight.grasp_yaw_options_rad == ()
    assert wide.collision_margin_m > tight.collision_margin_m == yawed.collision_margin_m
    assert yawed.grasp_yaw_options_rad == config.plan.grasp_yaw_options_rad
    assert (wide.square_grasps, tight.square_grasps, yawed.square_grasps) == (True, True, False)


def test_a_replan_tries_the_settings_and_candidate_of_the_plan_in_force_first():
    search = _PlanSearch(TrialConfig())
    assert [k for k, _ in search.order()] == [0, 1, 2]
    assert all(c.prefer_candidate is None for _, c in search.order())
    search.note(2, PlanResult(ok=True, reason="", candidate=(3, 1)))
    order = search.order()
    assert [k for k, _ in order] == [2, 0, 1]
    assert order[0][1].prefer_candidate == (3, 1) and order[1][1].prefer_candidate is None
    search.note(0, PlanResult(ok=False, reason="refused"))  # a refusal changes nothing
    search.note(1, PlanResult(ok=True, reason="approach only"))  # nor a plan without a candidate
    assert search.order()[0] == order[0]


def test_settings_that_add_nothing_for_the_handle_are_left_out():
    from pipeline.planning.scenarios import COMBINATIONS, make_case

    search = _PlanSearch(TrialConfig())
    for seed in range(len(COMBINATIONS)):
        case = make_case(seed)
        htype = case.door.handle_on(case.face).type
        kept = [k for k, _ in search.order(case.door, case.face)]
        assert kept == ([0, 1] if htype == "push_bar" else [0, 1, 2]), htype
