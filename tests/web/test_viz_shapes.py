"""app.viz.shapes: the display geometry behind the 3D view (pure numpy)."""

from __future__ import annotations

import numpy as np
import pytest

from app.viz import shapes
from pipeline.io.ros_map import OccupancyMap


def test_float16_only_where_it_keeps_the_tolerance():
    rng = np.random.default_rng(0)
    door = rng.uniform([0, 2, 0], [1, 2.05, 2.1], (50_000, 3)) + [30.0, -12.0, 0.0]  # far from W's origin
    cloud = shapes.downsample_for_display(door, None, 200_000, tolerance_m=0.002)
    assert cloud.precision == "float16"  # local offsets <= ~1.2 m: float16 rounding <= 0.6 mm
    back = cloud.points_local.astype(np.float64) + cloud.origin_W
    assert np.max(np.abs(back - door)) <= 0.002
    room = rng.uniform(-6, 6, (50_000, 3))
    cloud = shapes.downsample_for_display(room, None, 200_000, tolerance_m=0.002)
    assert cloud.precision == "float32"  # offsets of 6 m would round by ~3 mm in float16
    assert np.max(np.abs(cloud.points_local.astype(np.float64) + cloud.origin_W - room)) < 1e-5


def test_downsample_keeps_at_most_max_points_seeded_and_colours_aligned():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(300_000, 3))
    pts[::1000] = np.nan  # missing depth is dropped, never sent
    cols = rng.integers(0, 255, (300_000, 3), dtype=np.uint8)
    a = shapes.downsample_for_display(pts, cols, 200_000, seed=3)
    b = shapes.downsample_for_display(pts, cols, 200_000, seed=3)
    assert a.points_local.shape == (200_000, 3) and np.array_equal(a.kept, b.kept)
    assert np.all(np.isfinite(pts[a.kept]))
    np.testing.assert_array_equal(a.colors, cols[a.kept])
    with pytest.raises(ValueError, match="colors"):
        shapes.downsample_for_display(pts, cols[:10], 100)


def test_occupied_cells_match_the_ros_map_grid():
    occ = np.zeros((40, 60))
    occ[5, 7] = occ[30, 50] = 1.0
    m = OccupancyMap(occupancy=occ, resolution_m=0.05, origin_xyyaw=np.array([-1.0, 2.0, 0.4]))
    centres, block, yaw = shapes.occupied_cells_W(m.occupied_mask(), 0.05, m.origin_xyyaw)
    np.testing.assert_allclose(np.sort(centres, axis=0), np.sort(m.grid_to_world(np.array([[5, 7], [30, 50]])), axis=0),
                               atol=1e-12)
    assert block == 0.05 and yaw == pytest.approx(0.4)
    # many cells: merged into blocks that still cover every occupied cell
    dense = np.random.default_rng(2).random((200, 300)) > 0.5
    centres, block, _ = shapes.occupied_cells_W(dense, 0.05, np.zeros(3), max_cells=2_000)
    assert len(centres) <= 2_000 and block > 0.05
    cells = OccupancyMap(occupancy=dense.astype(float), resolution_m=0.05, origin_xyyaw=np.zeros(3))
    p = cells.grid_to_world(np.argwhere(dense))
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(centres).query(p, p=np.inf)  # Chebyshev: inside a block <=> <= block / 2
    assert np.all(dist <= block / 2 + 1e-9)

def test_swing_arc_and_leaf():
    arc = shapes.swing_arc_D(0.9, "ccw", n=5)
    np.testing.assert_allclose(np.linalg.norm(arc[:, :2], axis=1), 0.9)
    assert arc[-1, 1] == pytest.approx(0.9) and arc[0, 0] == pytest.approx(0.9)
    assert shapes.swing_arc_D(0.9, "cw", n=5)[-1, 1] == pytest.approx(-0.9)
    with pytest.raises(ValueError, match="swing"):
        shapes.swing_arc_D(0.9, "left")
    centre, dims = shapes.door_leaf_box_D(0.9, 2.1, 0.04)
    np.testing.assert_allclose(centre - dims / 2, [0, -0.02, 0])
    np.testing.assert_allclose(centre + dims / 2, [0.9, 0.02, 2.1])


def test_plan_interpolation():
    wps = [{"t": 0.0, "phase": "approach", "base_xytheta": [0, 0, np.pi - 0.1], "a": [0] * 7, "door_angle_rad": 0.0},
           {"t": 2.0, "phase": "swing", "base_xytheta": [2, 1, -np.pi + 0.1], "a": [1] * 7, "door_angle_rad": 1.0}]
    base, a, phase = shapes.interpolate_plan(wps, 1.0)
    np.testing.assert_allclose(base[:2], [1.0, 0.5])
    assert abs(abs(base[2]) - np.pi) < 1e-9  # through ±pi, the short way, not through 0
    np.testing.assert_allclose(a, 0.5)
    assert phase == "approach"
    assert shapes.interpolate_door_angle(wps, 1.5) == pytest.approx(0.75)
    np.testing.assert_allclose(shapes.interpolate_plan(wps, 9.0)[0], wps[-1]["base_xytheta"])
    X = shapes.base_pose_to_X_WM([1.0, 2.0, np.pi / 2])
    np.testing.assert_allclose(X @ [1, 0, 0, 1], [1.0, 3.0, 0.0, 1.0], atol=1e-12)


def test_cloud_labels():
    # plane y = 0 with its normal toward +y (the camera side)
    pts = np.array([[0, 0, 1.0], [0, 0.005, 1.0], [0.0, 0.06, 1.0], [0.0, 0.5, 1.0], [0.0, -0.06, 1.0],
                    [0.0, 0.008, 1.02]])
    inlier, cluster = shapes.cloud_labels(pts, np.array([0, 1.0, 0, 0]), 0.01, np.array([0, 0.04, 1.0]), 0.08)
    np.testing.assert_array_equal(inlier, [True, True, False, False, False, True])
    # on the camera side, 12-150 mm off the plane, near the grasp point; not behind the door
    np.testing.assert_array_equal(cluster, [False, False, True, False, False, False])
