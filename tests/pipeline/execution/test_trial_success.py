"""Trial success and the prior mode, checked against what is computed here independently: the
success angle by hand and by rotating the leaf (leaf_passage.py), the verdict on a MuJoCo leaf
set to either side of that angle, and prior mode's plan against the map error redrawn here from
the trial's seed."""

from dataclasses import replace

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from leaf_passage import passage_angle_rad  # this folder
from pipeline.execution.errors import ErrorConfig
from pipeline.execution.executor import ExecutorConfig
from pipeline.execution.trial import (TrialConfig, judge_opening, make_trial_case, run_trial, success_angle_rad,
                                      trial_seed)
from pipeline.geometry.se3 import invert, make_transform, rot_z
from pipeline.io.door_spec import DoorSpec, HandleSpec, make_X_DH
from pipeline.physics.door_mjcf import HINGE
from pipeline.physics.dynamics import nominal_door_dynamics
from pipeline.physics.world import build_world
from pipeline.planning.door_plan import PlanConfig, PlanResult, plan_door_opening
from pipeline.robot.model import load_default_robot


@pytest.fixture(scope="module")
def robot():
    return load_default_robot()


def _door(width=0.9, thickness=0.04, swing="ccw", standoff=0.06, radius=0.01, far_standoff=0.20) -> DoorSpec:
    """A lever on each face: ``standoff`` on the face that turns toward the passage (−y for a ccw
    swing, +y for cw), ``far_standoff`` on the other, which must not count."""
    near = "-y" if swing == "ccw" else "+y"
    handles = []
    for face in ("+y", "-y"):
        s = standoff if face == near else far_standoff
        X_DH = make_X_DH(width=width, thickness=thickness, face=face, handle_type="lever", height=1.0,
                         latch_offset=0.07, standoff=s, length=0.13)
        handles.append(HandleSpec(face=face, type="lever", X_DH=X_DH, length=0.13, radius=radius, standoff=s))
    return DoorSpec(name="t", width=width, height=2.1, thickness=thickness, swing=swing,
                    X_WD=make_transform(rot_z(0.3), [1.0, 0.5, 0.0]), handles=tuple(handles))


def test_the_success_angle_is_the_hand_computed_gap_angle(robot):
    # the base is 0.5 m wide, 2 cm clearance each side: the gap must be 0.54 m from the latch
    # jamb's edge to the leaf's surface, which is 0.02 m (half the leaf) + 0.07 m (the lever's
    # standoff and radius) off the leaf's mid-plane: 0.9 m · sin φ = 0.63 m, φ = asin(0.7)
    assert robot.base.footprint_m[1] == 0.5 and TrialConfig().success_clearance_m == 0.02
    hand = np.deg2rad(44.427004)  # asin(0.7)
    for swing in ("ccw", "cw"):
        door = _door(swing=swing)
        assert success_angle_rad(door, robot, TrialConfig()) == pytest.approx(hand, abs=1e-8)
        assert passage_angle_rad(door, 0.54) == pytest.approx(hand, abs=1e-8)
    # 5 cm each side: 0.9 sin φ = 0.69
    wider = success_angle_rad(_door(), robot, TrialConfig(success_clearance_m=0.05))
    assert wider == pytest.approx(np.arcsin(0.69 / 0.9), abs=1e-12)
    # capped at 80°: a leaf whose gap angle is 82.8° (0.63 / 0.635), and one too narrow for any
    assert np.rad2deg(passage_angle_rad(_door(width=0.635), 0.54)) == pytest.approx(82.8, abs=0.05)
    for width in (0.635, 0.6):
        assert success_angle_rad(_door(width=width), robot, TrialConfig()) == pytest.approx(np.deg2rad(80.0))
    assert passage_angle_rad(_door(width=0.6), 0.54) is None


@pytest.mark.parametrize("index", [0, 3, 6, 9])  # pull lever, push lever, push bar, push knob
def test_the_success_angle_of_trial_doors_matches_the_rotated_leaf(index, robot):
    door = make_trial_case(index, trial_seed(0, index)).door
    independent = passage_angle_rad(door, robot.base.footprint_m[1] + 2 * TrialConfig().success_clearance_m)
    assert success_angle_rad(door, robot, TrialConfig()) == pytest.approx(min(independent, np.deg2rad(80.0)),
                                                                          abs=1e-9)


def test_a_plan_opens_to_the_rotated_leaf_s_angle_for_the_planner_s_clearance(robot):
    case = make_trial_case(0, trial_seed(0, 0))  # a pull door: the swing ends at the passable angle
    plan = plan_door_opening(case.door, case.face, robot, case.occupancy, case.start_xytheta, robot.tuck_q)
    assert plan.ok, plan.reason
    independent = passage_angle_rad(case.door, robot.base.footprint_m[1] + 2 * PlanConfig().passage_clearance_m)
    assert plan.opening_angle_rad == pytest.approx(independent, abs=1e-9)
    swing = [w.door_angle_rad for w in plan.waypoints if w.phase == "swing"]
    assert swing[-1] == pytest.approx(independent, abs=1e-9)


def _leaf_angle_from_geometry(world, door: DoorSpec) -> float:
    """The leaf's opening [rad] from where MuJoCo puts the leaf panel's centre (on the leaf's
    mid-plane, half a width from the hinge), in the door frame."""
    m, d = world.model, world.data
    g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "leaf_panel")
    p_D = invert(door.X_WD) @ np.r_[d.geom_xpos[g], 1.0]
    return float(np.arctan2(abs(p_D[1]), p_D[0]))


@pytest.mark.parametrize("index", [0, 3])  # a ccw and a cw swing
def test_success_is_judged_on_the_leaf_angle_at_either_side_of_the_success_angle(index, robot):
    case = make_trial_case(index, trial_seed(0, index))
    door = case.door
    target = success_angle_rad(door, robot, TrialConfig())
    world = build_world(robot, door, nominal_door_dynamics(door, door.handle_on(case.face).type), None,
                        case.start_xytheta[:2], face=case.face)
    world.reset(case.start_xytheta, robot.tuck_q)
    hinge = world.model.jnt_qposadr[mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_JOINT, HINGE)]
    t = np.array([0.0, 1.0])
    for offset, opened in ((-1e-6, False), (0.0, True), (1e-6, True)):
        world.data.qpos[hinge] = target + offset
        mujoco.mj_forward(world.model, world.data)
        assert _leaf_angle_from_geometry(world, door) == pytest.approx(target + offset, abs=1e-9)
        leaf = np.array([0.0, world.leaf_angle()])
        verdict = judge_opening(leaf, t, target, "", "")
        assert verdict.success is opened, (offset, verdict)
        if opened:
            assert verdict.cause == "" and verdict.time_to_open_s == 1.0
        else:
            assert verdict.cause == f"the leaf reached only {np.rad2deg(target + offset):.0f}°"
            assert verdict.time_to_open_s is None


def test_a_stop_before_letting_go_fails_the_opening_one_after_it_is_reported_beside_it():
    leaf, t, target = np.array([0.0, 0.5, 0.8]), np.array([0.0, 1.0, 2.0]), 0.7
    swing_stop = judge_opening(leaf, t, target, "robot touched the wall (link3)", "swing")
    assert not swing_stop.success and swing_stop.cause == "robot touched the wall (link3)"
    assert swing_stop.after_open == "" and swing_stop.time_to_open_s == 2.0
    for phase in ("release", "retreat"):
        late = judge_opening(leaf, t, target, "hand force over the limit (81 N mean over 50 ms > 80 N)", phase)
        assert late.success and late.cause == "" and late.after_open.startswith("hand force over the limit")
    short = judge_opening(leaf, t, 0.9, "torque limit (joint4)", "retreat")
    assert not short.success and short.cause == "the leaf reached only 46°"
    assert short.after_open == "torque limit (joint4)"
    with pytest.raises(ValueError, match="same shape"):
        judge_opening(leaf, t[:2], target, "", "")


def _small_transform(rng: np.random.Generator, max_pos_m: float, max_rot_rad: float) -> np.ndarray:
    """One of the prior's draws: a direction, an axis, an angle up to ``max_rot_rad``, a length up
    to ``max_pos_m`` (in that order)."""
    direction, axis = rng.normal(size=3), rng.normal(size=3)
    angle = rng.uniform(0.0, max_rot_rad)
    length = rng.uniform(0.0, max_pos_m)
    X = np.eye(4)
    X[:3, :3] = Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()
    X[:3, 3] = direction / np.linalg.norm(direction) * length
    return X


def _redrawn_map_door(seed: int, door: DoorSpec, errors: ErrorConfig) -> DoorSpec:
    """The map's door prior mode must plan on, redrawn from the trial's seed as documented: a seed
    sequence of (seed, the config's seed 0) gives the dynamics', the errors' and the sensors'
    streams; the errors' stream draws the prior first, X_WD's error applied about the door's
    middle, then each handle's X_DH error about its grasp point."""
    streams = np.random.default_rng(np.random.SeedSequence([seed, 0])).integers(0, 2**63 - 1, 3)
    rng = np.random.default_rng(streams[1])
    pivot = make_transform(None, [door.width / 2, 0.0, door.height / 2])
    X_WD = door.X_WD @ pivot @ _small_transform(rng, errors.prior_pos_m, errors.prior_rot_rad) @ invert(pivot)
    handles = tuple(replace(h, X_DH=h.X_DH @ _small_transform(rng, errors.prior_pos_m, errors.prior_rot_rad))
                    for h in door.handles)
    return replace(door, X_WD=X_WD, handles=handles)


def test_prior_mode_plans_on_the_map_s_door_off_the_truth_by_the_drawn_error(robot):
    index = 0
    seed = trial_seed(0, index)
    errors = ErrorConfig()
    # a time limit of 0.3 s: the plan is what is looked at
    config = TrialConfig(mode="prior", errors=errors, record=True,
                         executor=ExecutorConfig(time_limit_factor=0.0, time_limit_extra_s=0.3))
    result, record = run_trial(index, seed, config, robot=robot)
    assert result.cause == "time limit"
    case = make_trial_case(index, seed)
    truth = case.door
    map_door = _redrawn_map_door(seed, truth, errors)
    # the prior's error the trial reports is the redrawn map's handle against the true one
    face = case.face
    p_map = (map_door.X_WD @ map_door.handle_on(face).X_DH)[:3, 3]
    p_true = (truth.X_WD @ truth.handle_on(face).X_DH)[:3, 3]
    assert result.prior_error_mm == pytest.approx(np.linalg.norm(p_map - p_true) * 1e3, abs=1e-9)
    assert result.prior_error_mm > 5.0  # large enough here to tell the two doors apart
    # the executed plan swings the hand about the map's hinge: its motion from the swing's first
    # to its last waypoint is X_WD Rz(Δφ) X_WD⁻¹ for the map's X_WD (to 10 µm), and misses the
    # truth's by what the map error makes of that motion
    plan = PlanResult.from_json(record.meta["plan"])
    swing = [w for w in plan.waypoints if w.phase == "swing"]
    turned = swing[-1].door_angle_rad - swing[0].door_angle_rad
    assert turned > np.deg2rad(30.0)
    motion = swing[-1].X_WE @ invert(swing[0].X_WE)
    sign = 1.0 if truth.swing == "ccw" else -1.0

    def about(X_WD):
        return X_WD @ make_transform(rot_z(sign * turned)) @ invert(X_WD)

    expected_miss = np.linalg.norm((about(map_door.X_WD) - about(truth.X_WD))[:3, 3])
    assert expected_miss > 0.003
    assert np.linalg.norm((motion - about(map_door.X_WD))[:3, 3]) < 1e-5
    assert np.linalg.norm((motion - about(truth.X_WD))[:3, 3]) == pytest.approx(expected_miss, abs=1e-5)
    # and it is exactly the planner's plan on the redrawn map door, from where the robot believed
    # it started, with the trial's first settings (square grasps, the trial's wall margins)
    start = np.asarray(record.meta["result"]["errors"]["start_guess_xytheta"])
    first_settings = replace(config.plan, grasp_yaw_options_rad=(), seed=int(seed % (2**31)))
    again = plan_door_opening(map_door, face, robot, case.occupancy, start, robot.tuck_q, first_settings)
    assert again.ok, again.reason
    np.testing.assert_allclose(np.array([w.X_WE for w in again.waypoints]),
                               np.array([w.X_WE for w in plan.waypoints]), atol=1e-9)
    on_truth = plan_door_opening(truth, face, robot, case.occupancy, start, robot.tuck_q, first_settings)
    grasp_map = [w for w in plan.waypoints if w.phase == "grasp"][-1].X_WE
    grasp_truth = [w for w in on_truth.waypoints if w.phase == "grasp"][-1].X_WE
    # the grasp a plan on the true door would take is off the map's by the handle's map error
    assert np.linalg.norm(grasp_map[:3, 3] - grasp_truth[:3, 3]) == pytest.approx(result.prior_error_mm / 1e3,
                                                                                  abs=1e-3)
