"""Each of the executor's safety stops made to fire in a physics trial, through the trial's
public pieces only (a case, the door the robot believes, a plan, the world's and the executor's
settings → the outcome and its cause), so they hold whatever the executor's inside becomes.
Door 0 (a lever on a pull door) with every error source off, planned on the true door: it opens
as it is (the control below), and each test changes one thing and names the stop it expects."""

import copy
from dataclasses import replace

import numpy as np
import pytest

from pipeline.execution.errors import ErrorConfig
from pipeline.execution.executor import ExecutorConfig
from pipeline.execution.trial import AFTER_OPEN_PHASES, TrialConfig, make_trial_case, run_trial, trial_seed
from pipeline.geometry.se3 import invert, make_transform
from pipeline.physics.robot_mjcf import RobotPhysicsConfig
from pipeline.physics.world import PhysicsConfig
from pipeline.planning.door_plan import plan_door_opening
from pipeline.robot.model import load_default_robot, planar_to_transform

EXACT = ErrorConfig(prior=False, localisation=False, arm_kinematics=False, camera_mount=False, door_dynamics=False)
ORACLE = TrialConfig(mode="oracle", errors=EXACT)
INDEX = 0  # ccw / +y / lever: a pull door, the base backs away ~0.8 m in the swing


@pytest.fixture(scope="module")
def robot():
    return load_default_robot()


@pytest.fixture(scope="module")
def case():
    return make_trial_case(INDEX, trial_seed(0, INDEX))


@pytest.fixture(scope="module")
def plan(robot, case):
    p = plan_door_opening(case.door, case.face, robot, case.occupancy, case.start_xytheta, robot.tuck_q)
    assert p.ok, p.reason
    return p


def _run(robot, case, config=ORACLE, **kwargs):
    result, record = run_trial(INDEX, trial_seed(0, INDEX), config, robot=robot, case=case, **kwargs)
    return result, record


def _door_moved_along_the_handle_normal(door, distance_m: float):
    """The whole door (leaf and handles) moved ``distance_m`` [m] along the opened handle's
    outward normal (negative: away from the robot, deeper into the wall)."""
    h = door.handles[0]
    n_W = (door.X_WD[:3, :3] @ np.asarray(h.X_DH)[:3, :3])[:, 2]
    return replace(door, X_WD=make_transform(None, distance_m * n_W) @ door.X_WD)


def test_the_control_trial_opens_the_door_without_a_stop(robot, case, plan):
    result, _ = _run(robot, case, plan=plan)
    assert result.success and not result.cause and not result.after_open, (result.cause, result.after_open)
    assert result.peak_force_n < 0.5 * ExecutorConfig().hand_force_limit_n


def test_a_map_20_cm_off_pushes_the_hand_into_the_leaf_the_force_limit_stops_it_on_its_50_ms_mean(robot, case):
    # the robot believes the door 20 cm deeper than it is: the pre-grasp runs the hand into the leaf
    config = replace(ORACLE, record=True, executor=ExecutorConfig(telemetry_every=1))
    result, record = _run(robot, case, config, planned_door=_door_moved_along_the_handle_normal(case.door, -0.20))
    assert not result.success
    assert result.cause.startswith("hand force over the limit"), result.cause
    assert result.stopped_phase == "pre_grasp"
    # every control period is recorded: the stop came on the first period whose 50 ms mean
    # (five periods) of the filtered hand force was over 80 N, and says that mean
    c = ExecutorConfig()
    f = np.linalg.norm(record.arrays["force_W"], axis=1)
    means = np.convolve(f, np.ones(5) / 5.0, mode="valid")
    assert means[-1] > c.hand_force_limit_n
    assert np.all(means[:-1] <= c.hand_force_limit_n)
    assert f"({means[-1]:.0f} N mean over 50 ms > 80 N)" in result.cause, result.cause
    assert f.max() > means[-1]  # a single period's peak alone would have stopped it earlier


def test_a_pillar_in_the_base_s_path_in_the_swing_stops_it_on_the_wall(robot, case, plan):
    # a 10 cm pillar the map did not have, where the plan's base ends its swing, well clear of
    # every base pose before the swing
    end_of_swing = [w for w in plan.waypoints if w.phase == "swing"][-1].base_xytheta[:2]
    length, width = robot.base.footprint_m
    for w in plan.waypoints:
        if w.phase in ("approach", "pre_grasp", "grasp", "turn", "unlatch"):
            p_M = (invert(planar_to_transform(w.base_xytheta)) @ [*end_of_swing, 0.0, 1.0])[:2]
            assert np.any(np.abs(p_M) > np.array([length, width]) / 2.0 + 0.2), (w.phase, p_M)
    occupancy = case.occupancy.occupancy.copy()
    row, col = case.occupancy.world_to_grid(end_of_swing[None])[0]
    occupancy[row - 1:row + 1, col - 1:col + 1] = 1.0  # 2 × 2 cells of 5 cm
    blocked = replace(case, occupancy=replace(case.occupancy, occupancy=occupancy))
    result, _ = _run(robot, blocked, plan=plan)
    assert not result.success
    assert result.cause == "robot touched the wall (base_link)", result.cause
    assert result.stopped_phase == "swing"


def test_a_map_35_cm_off_drives_the_base_onto_the_leaf_a_robot_part_on_the_door_stops_it(robot, case):
    # deeper still, the approach ends with the base's front past the leaf's plane
    result, _ = _run(robot, case, planned_door=_door_moved_along_the_handle_normal(case.door, -0.35))
    assert not result.success
    assert result.cause == "collision with the door (base_link on the leaf)", result.cause
    assert result.stopped_phase == "approach"


def test_a_wrist_joint_weaker_than_the_pre_grasp_move_needs_stops_on_its_torque_limit(robot, case, plan):
    # joint 7 given 1 N·m (the xArm's is 20): saturated for 0.2 s as the arm unfolds to the handle
    limits = (50.0, 50.0, 30.0, 30.0, 30.0, 20.0, 1.0)
    config = replace(ORACLE, physics=PhysicsConfig(robot=RobotPhysicsConfig(arm_torque_limit_nm=limits)))
    result, _ = _run(robot, case, config, plan=plan)
    assert not result.success
    assert result.cause == "torque limit (joint7)", result.cause
    assert result.stopped_phase == "pre_grasp"


def test_a_plan_past_the_arm_s_soft_limit_stops_at_the_joint_limit(robot, case, plan):
    # the same plan on an arm whose joint 2 stops 0.2 rad past its tuck value: the pre-grasp
    # lifts it by 0.59 rad
    tuck, pre_grasp = robot.tuck_q, [w for w in plan.waypoints if w.phase == "pre_grasp"][-1].a
    assert pre_grasp[1] > tuck[1] + 0.4
    narrow = copy.copy(robot)
    narrow.q_upper = robot.q_upper.copy()
    narrow.q_upper[1] = tuck[1] + 0.2
    result, _ = _run(narrow, case, plan=plan)
    assert not result.success
    assert result.cause == "joint limit (joint2)", result.cause
    assert result.stopped_phase == "pre_grasp", result.stopped_phase


def test_the_time_limit_stops_the_robot_where_it_is_when_it_runs_out(robot, case, plan):
    # a time limit of 11 s (no share of the plan's duration): the leaf is in its swing then
    config = replace(ORACLE, executor=ExecutorConfig(time_limit_factor=0.0, time_limit_extra_s=11.0))
    result, _ = _run(robot, case, config, plan=plan)
    assert not result.success
    assert result.cause == "time limit"
    assert result.stopped_phase == "swing" and result.stopped_phase not in AFTER_OPEN_PHASES
    # it stops on the first period past 11 s, then stands for the safe stop's half second
    assert 11.0 + 0.5 - 1e-6 <= result.sim_time_s <= 11.0 + 0.5 + ExecutorConfig().dt_s + 1e-6, result.sim_time_s
