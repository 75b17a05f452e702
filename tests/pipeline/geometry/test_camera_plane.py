"""Pinhole camera (project/deproject round trip) and planes."""

import numpy as np
import pytest

from pipeline.geometry.camera import CameraIntrinsics, deproject_depth, deproject_pixels, pixel_grid, project_points
from pipeline.geometry.plane import fit_plane_least_squares
from pipeline.geometry.se3 import make_transform, rot_x, rot_z

INTR = CameraIntrinsics(910.0, 905.0, 639.5, 359.5, 1280, 720)


def test_deproject_project_round_trip():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.3, 4.0, size=(720, 1280))
    depth[rng.random(depth.shape) < 0.1] = 0.0
    points, flat = deproject_depth(depth, INTR)
    assert len(points) == np.count_nonzero(depth)
    np.testing.assert_allclose(points[:, 2], depth.reshape(-1)[flat])
    uv, in_front = project_points(points, INTR)
    assert in_front.all()
    u, v = pixel_grid(720, 1280)
    np.testing.assert_allclose(uv[:, 0], u.reshape(-1)[flat], atol=1e-9)
    np.testing.assert_allclose(uv[:, 1], v.reshape(-1)[flat], atol=1e-9)


def test_deproject_pixels_matches_the_full_deprojection_and_skips_holes():
    rng = np.random.default_rng(3)
    depth = rng.uniform(0.3, 4.0, size=(720, 1280))
    depth[rng.random(depth.shape) < 0.2] = 0.0
    depth[5, 7] = np.nan
    all_points, flat = deproject_depth(np.nan_to_num(depth), INTR)
    uv = np.stack([rng.integers(0, 1280, 500), rng.integers(0, 720, 500)], axis=1)
    uv[0] = (7, 5)
    points = deproject_pixels(uv, depth, INTR)
    valid = np.isfinite(depth[uv[:, 1], uv[:, 0]]) & (depth[uv[:, 1], uv[:, 0]] > 0)
    assert len(points) == valid.sum() and not valid[0]
    lookup = dict(zip(flat.tolist(), range(len(flat))))
    expected = all_points[[lookup[v * 1280 + u] for u, v in uv[valid]]]
    np.testing.assert_allclose(points, expected)
    with pytest.raises(ValueError, match="outside"):
        deproject_pixels(np.array([[1280, 0]]), depth, INTR)


def test_deproject_stride_keeps_full_image_indices():
    depth = np.ones((720, 1280))
    points, flat = deproject_depth(depth, INTR, stride=4)
    assert len(points) == 180 * 320
    rows, cols = np.divmod(flat, 1280)
    assert np.all(rows % 4 == 0) and np.all(cols % 4 == 0)
    uv, _ = project_points(points, INTR)
    np.testing.assert_allclose(uv[:, 0], cols, atol=1e-9)


def test_optical_frame_axes_and_behind_camera():
    uv, ok = project_points(np.array([[0.1, 0.0, 1.0], [0.0, 0.1, 1.0], [0.0, 0.0, -1.0]]), INTR)
    assert uv[0, 0] > INTR.cx and uv[1, 1] > INTR.cy  # +x right, +y down
    assert ok.tolist() == [True, True, False]


def test_intrinsics_from_K_and_scaling():
    K = INTR.K
    assert CameraIntrinsics.from_K(K, 1280, 720) == INTR
    half = INTR.scaled(0.5)
    # a pixel centre maps to the same ray at both resolutions
    p = np.array([[0.2, -0.1, 1.3]])
    uv_full, _ = project_points(p, INTR)
    uv_half, _ = project_points(p, half)
    np.testing.assert_allclose((uv_full + 0.5) * 0.5 - 0.5, uv_half, atol=1e-9)
    for bad in (np.zeros((3, 3)), np.eye(4), np.full((3, 3), np.inf)):
        with pytest.raises(ValueError, match="K"):
            CameraIntrinsics.from_K(bad, 10, 10)


def test_plane_fit_transform_and_orientation():
    rng = np.random.default_rng(1)
    X = make_transform(rot_z(0.4) @ rot_x(0.3), [0.5, -0.2, 1.0])
    local = np.c_[rng.uniform(-1, 1, (200, 2)), np.zeros(200)]
    points = local @ X[:3, :3].T + X[:3, 3]
    plane = fit_plane_least_squares(points)
    assert np.abs(plane.signed_distance(points)).max() < 1e-9
    assert abs(abs(plane.normal @ X[:3, 2]) - 1) < 1e-9
    towards = plane.oriented_towards(X[:3, 3] + X[:3, 2])
    assert towards.signed_distance((X[:3, 3] + X[:3, 2])[None])[0] == pytest.approx(1.0)
    np.testing.assert_allclose(towards.coefficients[:3], towards.normal)
    # expressing the plane in another frame keeps the same points on it
    G = make_transform(rot_x(1.0), [1.0, 2.0, 3.0])
    moved = plane.transformed(G)
    assert np.abs(moved.signed_distance(points @ G[:3, :3].T + G[:3, 3])).max() < 1e-9
    proj = plane.project(points + 0.3 * plane.normal)
    assert np.abs(plane.signed_distance(proj)).max() < 1e-9
    with pytest.raises(ValueError, match="points"):
        fit_plane_least_squares(np.zeros((2, 3)))
