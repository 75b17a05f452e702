"""Jacobian-inverse IK (damped least squares, joint limits, null-space posture, whole body)."""

import numpy as np
import pytest

from pipeline.geometry.se3 import make_transform, rot_z
from pipeline.robot.kinematics import IKConfig, pose_error, solve_ik
from pipeline.robot.model import load_default_robot


@pytest.fixture(scope="module")
def robot():
    return load_default_robot()


def test_ik_reaches_random_reachable_targets(robot):
    rng = np.random.default_rng(0)
    lo, hi = np.maximum(robot.q_lower, -np.pi), np.minimum(robot.q_upper, np.pi)
    cfg = IKConfig(max_iters=200)
    for _ in range(40):
        q_true = np.clip(robot.posture_q + rng.uniform(-1.0, 1.0, 7), lo, hi)
        base = rng.uniform([-2, -2, -np.pi], [2, 2, np.pi])
        X = robot.ee_pose(base, q_true)
        res = solve_ik(robot, X, base, robot.posture_q, cfg)
        if not res.success:  # a local method: one restart from a perturbed seed
            res = solve_ik(robot, X, base, robot.posture_q + rng.uniform(-0.5, 0.5, 7), cfg)
        assert res.success
        dp, dr = pose_error(robot.ee_pose(base, res.q), X)
        assert dp < 1e-4 and dr < 1e-3
        np.testing.assert_allclose(res.base_xytheta, base, atol=1e-12)  # the base did not move
        assert robot.within_limits(res.q)


def test_ik_keeps_joint_limits_when_the_target_needs_more(robot):
    # the same hand pose as the posture but 0.9 m further: out of reach; the solver stops at the limits
    X = robot.ee_pose(np.zeros(3), robot.posture_q)
    X[0, 3] += 0.9
    res = solve_ik(robot, X, np.zeros(3), robot.posture_q, IKConfig(max_iters=100))
    assert not res.success
    assert robot.within_limits(res.q)


def test_whole_body_ik_moves_the_base_when_the_arm_cannot_reach(robot):
    X = robot.ee_pose(np.zeros(3), robot.posture_q)
    X_far = make_transform(rot_z(0.4) @ X[:3, :3], X[:3, 3] + [1.2, 0.5, 0.05])
    arm = solve_ik(robot, X_far, np.zeros(3), robot.posture_q, IKConfig(max_iters=100))
    assert not arm.success
    body = solve_ik(robot, X_far, np.zeros(3), robot.posture_q, IKConfig(max_iters=200, move_base=True))
    assert body.success
    dp, dr = pose_error(robot.ee_pose(body.base_xytheta, body.q), X_far)
    assert dp < 1e-4 and dr < 1e-3
    assert np.linalg.norm(body.base_xytheta[:2]) > 0.8


def test_null_space_posture_does_not_disturb_the_hand(robot):
    rng = np.random.default_rng(3)
    q_true = robot.posture_q + rng.uniform(-0.4, 0.4, 7)
    X = robot.ee_pose(np.zeros(3), q_true)
    a = solve_ik(robot, X, np.zeros(3), q_true + 0.05, IKConfig(posture_gain=0.0, tol_pos_m=1e-7, tol_rot_rad=1e-7))
    b = solve_ik(robot, X, np.zeros(3), q_true + 0.05, IKConfig(posture_gain=0.3, tol_pos_m=1e-7, tol_rot_rad=1e-7))
    assert a.success and b.success
    # both hit the target; the posture term pulls the redundant joint toward the posture
    assert np.linalg.norm(b.q - robot.posture_q) <= np.linalg.norm(a.q - robot.posture_q) + 1e-9
