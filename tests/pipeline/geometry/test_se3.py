"""SE(3) helpers: round trips, composition, quaternion / rpy inverses, se3_distance properties."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.geometry.se3 import (
    interpolate_pose,
    invert, make_transform, needs_replan, project_to_so3, quat_wxyz_to_rotation, rot_x, rot_y, rot_z,
    rotation_about_axis, rotation_angle, rotation_to_quat_wxyz, rotation_to_rpy, rpy_to_rotation, se3_distance,
    transform_points, validate_transform,
)


def _random_transform(rng):
    q = rng.normal(size=4)
    return make_transform(quat_wxyz_to_rotation(q / np.linalg.norm(q)), rng.uniform(-3, 3, 3))


def test_invert_round_trip_and_batch():
    rng = np.random.default_rng(0)
    Xs = np.stack([_random_transform(rng) for _ in range(20)])
    np.testing.assert_allclose(Xs @ invert(Xs), np.broadcast_to(np.eye(4), Xs.shape), atol=1e-12)
    np.testing.assert_allclose(invert(invert(Xs)), Xs, atol=1e-12)
    np.testing.assert_allclose(invert(Xs[3]), np.linalg.inv(Xs[3]), atol=1e-12)


def test_composition_and_points():
    rng = np.random.default_rng(1)
    X_AB, X_BC = _random_transform(rng), _random_transform(rng)
    p_C = rng.normal(size=(7, 3))
    p_A = transform_points(X_AB @ X_BC, p_C)
    np.testing.assert_allclose(p_A, transform_points(X_AB, transform_points(X_BC, p_C)), atol=1e-12)
    np.testing.assert_allclose(transform_points(invert(X_AB @ X_BC), p_A), p_C, atol=1e-12)


def test_elementary_rotations_match_axis_angle():
    for angle in (-2.0, -0.3, 0.0, 0.7, 3.0):
        np.testing.assert_allclose(rot_x(angle), rotation_about_axis([1, 0, 0], angle), atol=1e-12)
        np.testing.assert_allclose(rot_y(angle), rotation_about_axis([0, 1, 0], angle), atol=1e-12)
        np.testing.assert_allclose(rot_z(angle), rotation_about_axis([0, 0, 1], angle), atol=1e-12)
    with pytest.raises(ValueError):
        rotation_about_axis([0, 0, 0], 1.0)


@settings(max_examples=200, deadline=None)
@given(st.floats(-np.pi + 1e-3, np.pi - 1e-3), st.floats(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3),
       st.floats(-np.pi + 1e-3, np.pi - 1e-3))
def test_rpy_round_trip(roll, pitch, yaw):
    R = rpy_to_rotation(roll, pitch, yaw)
    np.testing.assert_allclose(R, rot_z(yaw) @ rot_y(pitch) @ rot_x(roll), atol=1e-12)
    np.testing.assert_allclose(rotation_to_rpy(R), [roll, pitch, yaw], atol=1e-6)


def test_rpy_gimbal_lock_still_reproduces_rotation():
    R = rpy_to_rotation(0.4, np.pi / 2, -0.2)
    np.testing.assert_allclose(rpy_to_rotation(*rotation_to_rpy(R)), R, atol=1e-9)


def test_quaternion_round_trip_all_branches():
    rng = np.random.default_rng(2)
    qs = rng.normal(size=(500, 4))
    qs /= np.linalg.norm(qs, axis=1, keepdims=True)
    # include the Shepperd branches with w ~ 0 (180 degree turns about each axis)
    qs = np.vstack([qs, [[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [1, 0, 0, 0]]])
    for q in qs:
        R = quat_wxyz_to_rotation(q)
        q2 = rotation_to_quat_wxyz(R)
        assert q2[0] >= 0
        np.testing.assert_allclose(quat_wxyz_to_rotation(q2), R, atol=1e-9)
        assert min(np.linalg.norm(q2 - q), np.linalg.norm(q2 + q)) < 1e-9
    np.testing.assert_allclose(quat_wxyz_to_rotation(np.array([np.cos(0.3), 0, 0, np.sin(0.3)])), rot_z(0.6), atol=1e-12)
    batch = quat_wxyz_to_rotation(qs[:5])
    assert batch.shape == (5, 3, 3)


def test_se3_distance_properties():
    rng = np.random.default_rng(3)
    X, Y, Z = (_random_transform(rng) for _ in range(3))
    assert se3_distance(X, X) == pytest.approx(0.0, abs=1e-6)
    assert se3_distance(X, Y) == pytest.approx(se3_distance(Y, X))
    assert se3_distance(X, Z) <= se3_distance(X, Y) + se3_distance(Y, Z) + 1e-9
    # pure translation and pure rotation, weight in m/rad
    T = make_transform(p=[0.3, 0.4, 0.0])
    assert se3_distance(np.eye(4), T) == pytest.approx(0.5)
    R = make_transform(rot_z(0.5))
    assert se3_distance(np.eye(4), R, w_m_per_rad=0.2) == pytest.approx(0.1)
    # invariant to a common change of world frame
    G = _random_transform(rng)
    assert se3_distance(G @ X, G @ Y) == pytest.approx(se3_distance(X, Y), abs=1e-6)


def test_needs_replan_threshold():
    X = np.eye(4)
    Y = make_transform(p=[0.02, 0, 0])
    assert needs_replan(X, Y, xi_m=0.01) and not needs_replan(X, Y, xi_m=0.03)
    with pytest.raises(ValueError, match="xi_m"):
        needs_replan(X, Y, xi_m=-1.0)


def test_rotation_angle_and_projection():
    assert rotation_angle(rot_x(0.8)) == pytest.approx(0.8)
    assert rotation_angle(rot_y(np.pi)) == pytest.approx(np.pi)
    rng = np.random.default_rng(4)
    R = quat_wxyz_to_rotation(rng.normal(size=4))
    noisy = R + rng.normal(size=(3, 3)) * 1e-3
    P = project_to_so3(noisy)
    np.testing.assert_allclose(P.T @ P, np.eye(3), atol=1e-12)
    assert np.linalg.det(P) == pytest.approx(1.0)
    assert rotation_angle(P.T @ R) < 3e-3


@pytest.mark.parametrize("bad,match", [
    (np.eye(3), "shape"), (np.full((4, 4), np.nan), "NaN"), (np.diag([1.0, 1.0, 1.0, 2.0]), "last row"),
    (np.diag([1.0, 1.0, -1.0, 1.0]), "orthonormal"), ("abc", "numeric"),
])
def test_validate_transform_names_the_field(bad, match):
    with pytest.raises(ValueError, match=f"X_test.*{match}|X_test: .*{match}"):
        validate_transform(bad, "X_test")


@pytest.mark.parametrize("angle", [0.0, 0.4, 2.0, np.pi])  # a half turn included
def test_interpolate_pose_ends_halfway_and_composes(angle):
    axis = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    X_a = make_transform(rotation_about_axis(np.array([0.0, 0.0, 1.0]), 0.3), [0.2, -0.1, 1.0])
    X_b = X_a @ make_transform(rotation_about_axis(axis, angle), [0.4, 0.2, -0.2])
    np.testing.assert_allclose(interpolate_pose(X_a, X_b, 0.0), X_a, atol=1e-12)
    np.testing.assert_allclose(interpolate_pose(X_a, X_b, 1.0), X_b, atol=1e-9)
    mid = interpolate_pose(X_a, X_b, 0.5)
    np.testing.assert_allclose(mid[:3, 3], (X_a[:3, 3] + X_b[:3, 3]) / 2.0, atol=1e-12)
    # half the angle from each end, so halfway twice is the whole way
    assert rotation_angle(X_a[:3, :3].T @ mid[:3, :3]) == pytest.approx(angle / 2.0, abs=1e-9)
    assert rotation_angle(mid[:3, :3].T @ X_b[:3, :3]) == pytest.approx(angle / 2.0, abs=1e-9)
