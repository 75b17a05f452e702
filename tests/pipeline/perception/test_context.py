"""DepthReader: one frame's depth read back by region, as the refine stage re-reads it."""

import numpy as np

from pipeline.geometry.camera import CameraIntrinsics, project_points
from pipeline.perception.context import DepthReader


def _frame(seed: int = 5):
    rng = np.random.default_rng(seed)
    intr = CameraIntrinsics(fx=600.0, fy=610.0, cx=318.0, cy=242.0, width=640, height=480)
    depth = rng.integers(400, 3000, size=(480, 640)).astype(np.uint16)
    depth[rng.random(depth.shape) < 0.2] = 0  # holes
    return DepthReader(depth, 0.001, intr)


def test_region_points_project_back_onto_their_pixels_at_their_depth():
    reader = _frame()
    points, uv = reader.region(100, 50, 180, 120, 3)
    assert len(points) > 0 and points.shape[1] == 3 and uv.shape == (len(points), 2)
    assert np.all((uv[:, 0] - 100) % 3 == 0) and np.all((uv[:, 1] - 50) % 3 == 0)
    assert uv[:, 0].min() >= 100 and uv[:, 0].max() < 180 and uv[:, 1].min() >= 50 and uv[:, 1].max() < 120
    pixels, in_front = project_points(points, reader.intr)
    assert in_front.all()
    np.testing.assert_allclose(pixels, uv, atol=1e-9)
    np.testing.assert_allclose(points[:, 2], reader.depth[uv[:, 1], uv[:, 0]] * 0.001, rtol=1e-12)
    # holes give no point: every valid pixel of the strided crop is there, no more
    assert len(points) == int(np.count_nonzero(reader.depth[50:120:3, 100:180:3]))


def test_window_is_the_crop_in_metres_with_holes_kept_at_zero():
    reader = _frame()
    window = reader.window(10, 20, 60, 45)
    assert window.shape == (25, 50) and window.dtype == np.float64
    crop = reader.depth[20:45, 10:60]
    np.testing.assert_array_equal(window == 0, crop == 0)
    np.testing.assert_allclose(window, crop * 0.001, rtol=1e-12)
