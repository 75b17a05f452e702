"""The URDF agrees with UFactory's modified-DH table; the robot is data (any URDF + YAML loads)."""

from pathlib import Path

import numpy as np
import pytest

from pipeline.geometry.se3 import invert
from pipeline.robot.model import RobotModel, load_default_robot, planar_to_transform

# UFactory xArm 7, modified D-H (Craig): per joint i, (alpha_{i-1} [rad], a_{i-1} [m], d_i [m]); offsets 0
XARM7_MDH = [(0.0, 0.0, 0.267), (-np.pi / 2, 0.0, 0.0), (np.pi / 2, 0.0, 0.293), (np.pi / 2, 0.0525, 0.0),
             (np.pi / 2, 0.0775, 0.3425), (np.pi / 2, 0.0, 0.0), (-np.pi / 2, 0.076, 0.097)]


def mdh_fk(q: np.ndarray) -> np.ndarray:
    """Reference FK: T_i = Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(theta_i) Tz(d_i), arm base -> flange."""
    X = np.eye(4)
    for (alpha, a, d), theta in zip(XARM7_MDH, q):
        ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
        X = X @ np.array([[ct, -st, 0, a],
                          [st * ca, ct * ca, -sa, -sa * d],
                          [st * sa, ct * sa, ca, ca * d],
                          [0, 0, 0, 1]])
    return X


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return load_default_robot()


def test_zero_pose_flange_matches_published_position(robot):
    frames = robot.fk(np.zeros(3), np.zeros(7))
    X_BF = invert(frames["link_base"]) @ frames["link7"]
    np.testing.assert_allclose(X_BF[:3, 3], [0.206, 0.0, 0.1205], atol=1e-6)


def test_fk_matches_dh_table_at_random_configurations(robot):
    rng = np.random.default_rng(0)
    for _ in range(25):
        q = rng.uniform(robot.q_lower, robot.q_upper)
        base = rng.uniform([-3, -3, -np.pi], [3, 3, np.pi])
        frames = robot.fk(base, q)
        X_BF = invert(frames["link_base"]) @ frames["link7"]
        np.testing.assert_allclose(X_BF, mdh_fk(q), atol=1e-9)
        # the arm base rides on the base pose
        np.testing.assert_allclose(frames["base_footprint"], planar_to_transform(base), atol=1e-12)


def test_joint_limits_and_speeds_as_published(robot):
    deg = np.rad2deg
    np.testing.assert_allclose(deg(robot.q_lower[[1, 3, 5]]), [-118, -11, -97], atol=0.1)
    np.testing.assert_allclose(deg(robot.q_upper[[1, 3, 5]]), [120, 225, 180], atol=0.1)
    assert np.all(robot.v_max <= np.deg2rad(180.0) + 1e-9)


def test_camera_rides_on_the_last_link_looking_along_the_tool(robot):
    rng = np.random.default_rng(1)
    q = rng.uniform(-1, 1, 7)
    X_WC = robot.camera_pose([1.0, 2.0, 0.3], q)
    X_W7 = robot.frame_pose([1.0, 2.0, 0.3], q, "link7")
    np.testing.assert_allclose(X_WC[:3, :3].T @ X_WC[:3, :3], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(X_WC[:3, 2], X_W7[:3, 2], atol=1e-9)  # optical +z = tool axis
    # fixed mount: X_7C does not depend on q
    X_7C = invert(X_W7) @ X_WC
    q2 = rng.uniform(-1, 1, 7)
    np.testing.assert_allclose(invert(robot.frame_pose([0, 0, 0], q2, "link7")) @ robot.camera_pose([0, 0, 0], q2),
                               X_7C, atol=1e-9)


def test_frame_jacobian_matches_finite_differences(robot):
    rng = np.random.default_rng(2)
    base, q = np.array([0.5, -0.2, 0.7]), rng.uniform(-1, 1, 7)
    J = robot.frame_jacobian(base, q, reference="world_aligned")
    p0 = robot.ee_pose(base, q)[:3, 3]
    h = 1e-6
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = h
        np.testing.assert_allclose((robot.ee_pose(base, q + dq)[:3, 3] - p0) / h, J[:3, 3 + j], atol=1e-5)
    # base columns: (vx, vy) in M, then the yaw rate
    R = planar_to_transform(base)[:3, :3]
    for k, d in enumerate([R[:, 0] * h, R[:, 1] * h]):
        np.testing.assert_allclose((robot.ee_pose(base + np.r_[d[:2], 0], q)[:3, 3] - p0) / h, J[:3, k], atol=1e-5)
    np.testing.assert_allclose((robot.ee_pose(base + [0, 0, h], q)[:3, 3] - p0) / h, J[:3, 2], atol=1e-5)


def test_bad_inputs_raise_value_errors(robot):
    with pytest.raises(ValueError, match="base_xytheta"):
        robot.fk([0, 0], np.zeros(7))
    with pytest.raises(ValueError, match="q"):
        robot.fk([0, 0, 0], np.zeros(6))
    with pytest.raises(ValueError, match="frame"):
        robot.frame_pose([0, 0, 0], np.zeros(7), "no_such_frame")


TWO_LINK_URDF = """<?xml version="1.0"?>
<robot name="two_link">
  <link name="footprint"/>
  <link name="body"><collision><origin xyz="0 0 0.2"/><geometry><box size="0.4 0.3 0.4"/></geometry></collision></link>
  <joint name="body_joint" type="fixed"><parent link="footprint"/><child link="body"/><origin xyz="0 0 0"/></joint>
  <link name="l1"><collision><origin xyz="0.15 0 0"/><geometry><box size="0.3 0.04 0.04"/></geometry></collision></link>
  <joint name="j1" type="revolute"><parent link="body"/><child link="l1"/><origin xyz="0 0 0.5"/>
    <axis xyz="0 0 1"/><limit lower="-2" upper="2" effort="1" velocity="1.5"/></joint>
  <link name="l2"/>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0.3 0 0"/>
    <axis xyz="0 0 1"/><limit lower="-2" upper="2" effort="1" velocity="1.5"/></joint>
  <link name="tip"/><joint name="tip_joint" type="fixed"><parent link="l2"/><child link="tip"/><origin xyz="0.2 0 0"/></joint>
  <link name="cam"/><joint name="cam_joint" type="fixed"><parent link="l1"/><child link="cam"/><origin xyz="0.1 0 0.05"/></joint>
</robot>
"""

TWO_LINK_YAML = """
arm_joints: [j1, j2]
base_frame: footprint
arm_base_frame: body
flange_frame: l2
ee_frame: tip
camera_frame: cam
base: {footprint_m: [0.4, 0.3], wheel_radius_m: 0.05, lx_m: 0.15, ly_m: 0.12}
arm: {posture_q: [0.1, 0.2], tuck_q: [0.0, 0.0]}
"""


def test_any_urdf_with_its_yaml_loads_the_same_way(tmp_path: Path):
    (tmp_path / "two_link.urdf").write_text(TWO_LINK_URDF)
    (tmp_path / "two_link.yaml").write_text(TWO_LINK_YAML)
    other = RobotModel.from_urdf(tmp_path / "two_link.urdf")
    assert other.n_arm == 2
    q = np.array([0.5, -0.3])
    X = other.ee_pose([1.0, 0.0, np.pi / 2], q)
    # planar two-link: tip at 0.3 (cos q1, sin q1) + 0.2 (cos(q1+q2), sin(q1+q2)), rotated by the base yaw
    local = np.array([0.3 * np.cos(0.5) + 0.2 * np.cos(0.2), 0.3 * np.sin(0.5) + 0.2 * np.sin(0.2)])
    np.testing.assert_allclose(X[:2, 3], [1.0 - local[1], local[0]], atol=1e-12)
    np.testing.assert_allclose(X[2, 3], 0.5, atol=1e-12)


def test_yaml_naming_a_missing_frame_is_refused(tmp_path: Path):
    (tmp_path / "two_link.urdf").write_text(TWO_LINK_URDF)
    (tmp_path / "two_link.yaml").write_text(TWO_LINK_YAML.replace("ee_frame: tip", "ee_frame: gripper"))
    with pytest.raises(ValueError, match="ee_frame"):
        RobotModel.from_urdf(tmp_path / "two_link.urdf")
