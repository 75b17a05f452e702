"""The pass through the doorway: its lane's geometry and the planner's phases after the swing."""

from dataclasses import replace

import numpy as np
import pytest

from pipeline.execution.passage import footprint_beyond_doorway
from pipeline.geometry.footprint import footprint_corners_W
from pipeline.execution.trial import TrialConfig, make_trial_case, trial_seed
from pipeline.geometry.se3 import invert
from pipeline.planning.door_plan import PHASES, PlanConfig, plan_door_opening
from pipeline.planning.pass_through import BODY_PUSH_STRATEGY, JOINT_MARGIN_RAD, PASS_PHASES, lane_pose_W, pass_lane_D
from pipeline.planning.pull_pass import PULL_PASS_STRATEGY
from pipeline.planning.scenarios import door_in_wall_map
from pipeline.robot.model import load_default_robot
from plan_helpers import make_door, start_in_front  # this folder

FOOTPRINT = (0.6, 0.5)


@pytest.fixture(scope="module")
def robot():
    return load_default_robot()


def _corners_D(door, base):
    X_DW = invert(door.X_WD)
    c = footprint_corners_W(base, FOOTPRINT)
    return c @ X_DW[:2, :2].T + X_DW[:2, 3]


def test_the_lane_keeps_the_flank_off_the_leaf_and_ends_past_wall_and_sweep():
    case = make_trial_case(8, trial_seed(1, 8))  # cw/+y: a push door from +y
    door = case.door
    lane = pass_lane_D(door, True, 1.0, FOOTPRINT, 0.10, 0.045, 0.15, handle_y_D_m=-0.8)
    assert lane.x_centre_m - FOOTPRINT[1] / 2 == pytest.approx(door.thickness / 2 + 0.045)
    assert lane.x_centre_m + FOOTPRINT[1] / 2 < door.width + 0.025  # inside the latch jamb
    end = lane_pose_W(door, lane, lane.goal_y_m)
    assert footprint_beyond_doorway(door, end, FOOTPRINT, 1.0, 0.05, margin_m=0.14)
    corners = _corners_D(door, end)
    assert np.all(np.linalg.norm(corners, axis=1) > door.width + 0.14)  # the closing leaf misses it
    # facing through: the heading in D points along -y
    heading_D = end[2] - np.arctan2(door.X_WD[1, 0], door.X_WD[0, 0])
    assert np.cos(heading_D) == pytest.approx(0.0, abs=1e-9) and np.sin(heading_D) == pytest.approx(-1.0)


def test_pull_doors_and_narrow_doorways_are_refused_with_the_reason():
    door = make_trial_case(8, trial_seed(1, 8)).door
    with pytest.raises(ValueError, match="pull door"):
        pass_lane_D(door, False, 1.0, FOOTPRINT, 0.10, 0.045, 0.15, -0.8)
    with pytest.raises(ValueError, match="does not fit"):
        pass_lane_D(replace(door, width=0.55), True, 1.0, FOOTPRINT, 0.10, 0.045, 0.15, -0.5)
    with pytest.raises(ValueError, match="side"):
        pass_lane_D(door, True, 0.5, FOOTPRINT, 0.10, 0.045, 0.15, -0.8)


def test_a_push_door_plan_holds_the_leaf_then_drives_through(robot):
    case = make_trial_case(8, trial_seed(1, 8))
    cfg = replace(TrialConfig().plan, pass_through=True, pass_body_push=False)
    plan = plan_door_opening(case.door, case.face, robot, case.occupancy, case.start_xytheta, robot.tuck_q, cfg)
    assert plan.ok and "then through the doorway" in plan.reason
    phases = [w.phase for w in plan.waypoints]
    order = list(dict.fromkeys(phases))
    assert order[-len(PASS_PHASES):] == list(PASS_PHASES)
    assert [p for p in PHASES if p in order] == order  # in PHASES' order
    held = [w for w in plan.waypoints if w.phase == "hold_open"]
    hands = np.array([w.X_WE[:3, 3] for w in held])
    assert np.max(np.linalg.norm(hands - hands[0], axis=1)) < 1e-3  # the hand keeps the handle still
    bases = np.array([w.base_xytheta for w in held])
    assert np.linalg.norm(bases[-1, :2] - bases[0, :2]) > 0.1  # while the base drives into the doorway
    assert min(w.door_angle_rad for w in held) >= np.deg2rad(85.0)
    last = plan.waypoints[-1]
    assert footprint_beyond_doorway(case.door, last.base_xytheta, FOOTPRINT, 1.0, 0.05)
    assert np.allclose(last.a, robot.pass_tuck_q)  # driven through tucked behind the base's front


def test_a_pull_door_plan_leaves_the_leaf_open_and_drives_round_its_edge_and_through(robot):
    case = make_trial_case(0, trial_seed(1, 0))  # ccw/+y: a pull door, the robot on D's +y side
    door = case.door
    cfg = replace(TrialConfig().plan, pass_through=True)
    plan = plan_door_opening(door, case.face, robot, case.occupancy, case.start_xytheta, robot.tuck_q, cfg)
    assert plan.ok and PULL_PASS_STRATEGY in plan.reason, plan.reason
    order = list(dict.fromkeys(w.phase for w in plan.waypoints))
    assert order[-3:] == ["release", "retreat", "pass"] and "hold_open" not in order
    swing_end = [w for w in plan.waypoints if w.phase == "swing"][-1].door_angle_rad
    assert swing_end >= np.deg2rad(85.0)
    passing = [w for w in plan.waypoints if w.phase == "pass"]
    assert all(w.door_angle_rad == swing_end for w in passing)  # the leaf stands where it was let go
    # the open leaf (along D's +y at 90°) is never inside the base's footprint on the way round
    leaf_D = np.stack([np.zeros(50), np.linspace(0.0, door.width, 50)], axis=1)
    for w in passing:
        X_MD = invert(w.M) @ door.X_WD
        p_M = leaf_D @ X_MD[:2, :2].T + X_MD[:2, 3]
        inside = (np.abs(p_M[:, 0]) < FOOTPRINT[0] / 2) & (np.abs(p_M[:, 1]) < FOOTPRINT[1] / 2)
        assert not inside.any()
    corners = np.array([_corners_D(door, w.base_xytheta) for w in passing])
    assert corners[:, :, 1].max() > door.width  # round behind the leaf's edge
    last = plan.waypoints[-1]
    assert footprint_beyond_doorway(door, last.base_xytheta, FOOTPRINT, 1.0, 0.05)
    assert np.allclose(last.a, robot.pass_tuck_q)


def test_without_the_pull_pass_a_pull_door_plan_opens_and_says_why_it_does_not_pass(robot):
    case = make_trial_case(0, trial_seed(1, 0))
    cfg = replace(TrialConfig().plan, pass_through=True, pass_pull=False)
    plan = plan_door_opening(case.door, case.face, robot, case.occupancy, case.start_xytheta, robot.tuck_q, cfg)
    assert plan.ok and "no pass through: pass: a pull door" in plan.reason
    assert not {"hold_open", "pass"} & {w.phase for w in plan.waypoints}


@pytest.mark.parametrize("field", ["pass_flank_gap_m", "pass_beyond_m", "pass_wall_depth_m"])
def test_pass_settings_out_of_range_are_refused(field):
    with pytest.raises(ValueError, match=field):
        PlanConfig(**{field: -0.1})


def test_the_pushed_angle_is_the_largest_corner_angle_within_the_leafs_reach():
    door = make_trial_case(8, trial_seed(1, 8)).door  # cw: the leaf sweeps D's -y
    X_WD = door.X_WD
    yaw_WD = np.arctan2(X_WD[1, 0], X_WD[0, 0])

    def base(x_D, y_D):  # facing through (-y_D)
        p = X_WD @ np.array([x_D, y_D, 0.0, 1.0])
        return np.array([p[0], p[1], yaw_WD - np.pi / 2])

    from pipeline.planning.pass_through import pushed_angle_rad
    # in front of the wall: no corner on the swing side, the leaf stays where it is
    assert pushed_angle_rad(door, base(0.5, 0.5), FOOTPRINT, 0.3, 0.0) == pytest.approx(0.3)
    # front corners at y = -0.2: the hinge-side one (x = 0.25) is the steepest, atan2(0.2, 0.25)
    assert pushed_angle_rad(door, base(0.5, 0.1), FOOTPRINT, 0.3, 0.0) == pytest.approx(np.arctan2(0.2, 0.25))
    # beyond the leaf's reach (every corner farther than its width from the hinge): nothing to push
    far = base(0.5, -(door.width + 0.5))
    assert pushed_angle_rad(door, far, FOOTPRINT, 0.3, 0.0) == pytest.approx(0.3)


def test_without_the_hold_the_base_pushes_the_leaf_on_as_it_drives_through(robot):
    case = make_trial_case(3, trial_seed(1, 3))  # ccw/-y lever: a push door from D's -y side
    cfg = replace(TrialConfig().plan, pass_through=True, pass_hold_open=False, pass_body_push=False)
    plan = plan_door_opening(case.door, case.face, robot, case.occupancy, case.start_xytheta, robot.tuck_q, cfg)
    assert plan.ok and "the base pushing the leaf on" in plan.reason
    assert list(dict.fromkeys(w.phase for w in plan.waypoints))[-4:] == list(PASS_PHASES)
    swing_end = [w for w in plan.waypoints if w.phase == "swing"][-1].door_angle_rad
    assert swing_end < np.deg2rad(80.0)  # only as far as the gap lets the base through
    leaf = np.array([w.door_angle_rad for w in plan.waypoints if w.phase == "pass"])
    assert np.all(np.diff(leaf) >= -1e-12) and leaf[0] >= swing_end - 1e-9 and leaf[-1] > swing_end + 0.1
    assert footprint_beyond_doorway(case.door, plan.waypoints[-1].base_xytheta, FOOTPRINT, -1.0, 0.05)


def test_a_heavy_push_door_is_opened_by_the_base_from_closed(robot):
    case = make_trial_case(3, trial_seed(1, 3))  # ccw/-y lever: a push door from D's -y side
    cfg = replace(TrialConfig().plan, pass_through=True)
    plan = plan_door_opening(case.door, case.face, robot, case.occupancy, case.start_xytheta, robot.tuck_q, cfg)
    assert plan.ok and plan.base_pushes and plan.strategy == BODY_PUSH_STRATEGY, plan.reason
    order = list(dict.fromkeys(w.phase for w in plan.waypoints))
    assert order == ["approach", "pre_grasp", "grasp", "turn", "unlatch", "swing", "release", "retreat", "pass"]
    by_phase = {ph: [w for w in plan.waypoints if w.phase == ph] for ph in order}
    # the leaf stays closed until the base leans on it, then only opens
    assert all(w.door_angle_rad == 0.0 for ph in ("approach", "pre_grasp", "grasp", "turn") for w in by_phase[ph])
    pushed = np.array([w.door_angle_rad for ph in ("unlatch", "swing", "pass") for w in by_phase[ph]])
    assert np.all(np.diff(pushed) >= -1e-12) and pushed[-1] > np.deg2rad(60.0)
    # the hand holds the turned handle while the base, not the arm, moves the leaf
    grasped = by_phase["grasp"][-1].base_xytheta
    assert np.linalg.norm(by_phase["swing"][-1].base_xytheta[:2] - grasped[:2]) > 0.05
    hands = np.array([w.X_WE[:3, 3] for ph in ("unlatch", "swing") for w in by_phase[ph]])
    hinge = case.door.X_WD[:3, 3]
    radii = np.linalg.norm((hands - hinge)[:, :2], axis=1)  # the handle turns about the hinge with the leaf
    assert np.ptp(radii) < 0.01
    # the folded arm keeps off its joint stops from the pre-grasp to the release
    q = np.array([w.a for ph in ("pre_grasp", "grasp", "turn", "unlatch", "swing", "release") for w in by_phase[ph]])
    assert np.all(q > robot.q_lower + JOINT_MARGIN_RAD - 1e-9) and np.all(q < robot.q_upper - JOINT_MARGIN_RAD + 1e-9)
    assert np.allclose(by_phase["pass"][-1].a, robot.pass_tuck_q)
    assert footprint_beyond_doorway(case.door, plan.waypoints[-1].base_xytheta, FOOTPRINT, -1.0, 0.05)
    # a replan for the same door (perception's) starts from this plan's place in the search
    from pipeline.execution.trial import _PlanSearch

    search = _PlanSearch(TrialConfig(pass_through=True))
    search.note(0, plan)
    assert search.order(case.door, case.face)
    # without it, the hand swings the leaf as before
    plain = plan_door_opening(case.door, case.face, robot, case.occupancy, case.start_xytheta, robot.tuck_q,
                              replace(cfg, pass_body_push=False))
    assert plain.ok and not plain.base_pushes and plain.strategy != BODY_PUSH_STRATEGY


def test_the_pass_tuck_keeps_the_arm_behind_the_bases_front(robot):
    import pinocchio as pin

    qp = robot.to_pin(np.zeros(3), robot.pass_tuck_q)
    pin.framesForwardKinematics(robot.model, robot.data, qp)
    names = [f.name for f in robot.model.frames]
    xs = [robot.data.oMf[names.index(n)].translation[0] for n in ("link3", "link4", "link5", "link7", "tcp")]
    assert max(xs) < FOOTPRINT[0] / 2 - 0.1
    assert robot.within_limits(robot.pass_tuck_q)


def _grasp_approach_off_the_leaf_deg(plan, door) -> float:
    """The angle [deg] between the grasp's approach axis (E's z) and the closed leaf's plane."""
    X_WE = [w for w in plan.waypoints if w.phase == "grasp"][-1].X_WE
    normal_W = np.asarray(door.X_WD)[:3, 1]
    return float(np.rad2deg(np.arcsin(abs(float(X_WE[:3, 2] @ normal_W)))))


def test_a_pull_bar_on_a_pull_door_is_hooked_from_the_side(robot):
    case = make_trial_case(16, trial_seed(0, 16))  # ccw/+y pull bar, a pull door, 67 mm off the leaf
    cfg = replace(TrialConfig().plan, pass_through=True)
    hooked = plan_door_opening(case.door, case.face, robot, case.occupancy, case.start_xytheta, robot.tuck_q, cfg)
    square = plan_door_opening(case.door, case.face, robot, case.occupancy, case.start_xytheta, robot.tuck_q,
                               replace(cfg, pull_bar_hook=False))
    assert hooked.ok and square.ok
    # hooked: the hand comes along the leaf, its fingers closing across the bar near the leaf's
    # normal (within 30° of it); square: straight at the leaf
    assert _grasp_approach_off_the_leaf_deg(hooked, case.door) < 30.0 + 1e-6
    assert _grasp_approach_off_the_leaf_deg(square, case.door) > 85.0


def _corridor_pull_door(back_wall_y_m: float | None):
    """A 0.9 m pull door (ccw, robot on +y) in a room or, with ``back_wall_y_m``, a corridor whose
    far wall stands that far [m] in front of the door's wall; the robot 1 m in front, facing it."""
    door = make_door(swing="ccw", face="+y", htype="lever")
    boxes = () if back_wall_y_m is None else ((-3.0, back_wall_y_m, 4.0, back_wall_y_m + 0.1),)
    occupancy = door_in_wall_map(np.asarray(door.X_WD), 0.9, boxes_D=boxes)
    yaw_WD = float(np.arctan2(door.X_WD[1][0], door.X_WD[0][0]))
    return door, occupancy, start_in_front(door, "+y", 1.0, yaw_WD - np.pi / 2), yaw_WD


@pytest.mark.parametrize("back_wall_y_m, heading_deg", [(None, -90.0), (1.55, 0.0)])
def test_a_pull_door_pass_turns_to_face_through_or_strafes_side_on_where_no_turn_fits(robot, back_wall_y_m,
                                                                                        heading_deg):
    door, occupancy, start, yaw_WD = _corridor_pull_door(back_wall_y_m)
    cfg = replace(TrialConfig().plan, pass_through=True)
    plan = plan_door_opening(door, "+y", robot, occupancy, start, robot.tuck_q, cfg)
    assert plan.ok and PULL_PASS_STRATEGY in plan.reason, plan.reason
    X_DW = invert(np.asarray(door.X_WD))
    in_doorway = [w for w in plan.waypoints
                  if w.phase == "pass" and abs((X_DW @ np.r_[w.base_xytheta[:2], 0.0, 1.0])[1]) < 0.1]
    assert in_doorway
    for w in in_doorway:  # facing through in a room; side-on (a mecanum strafe) in the corridor
        assert np.cos(w.base_xytheta[2] - yaw_WD - np.deg2rad(heading_deg)) > np.cos(np.deg2rad(1.0))
    assert footprint_beyond_doorway(door, plan.waypoints[-1].base_xytheta, FOOTPRINT, 1.0, 0.05)


def test_a_pull_door_in_a_corridor_too_shallow_to_go_round_the_leaf_is_opened_and_says_why(robot):
    door, occupancy, start, _ = _corridor_pull_door(1.45)  # 0.9 m leaf + the 0.5 m base + margins > 1.45 m
    plan = plan_door_opening(door, "+y", robot, occupancy, start, robot.tuck_q,
                             replace(TrialConfig().plan, pass_through=True))
    assert plan.ok and "no pass through: pass: collision" in plan.reason and "round the open pull door" in plan.reason
    assert "pass" not in {w.phase for w in plan.waypoints}
