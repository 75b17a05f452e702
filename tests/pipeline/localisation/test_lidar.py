"""Simulated LiDAR: exact ray casting on the grid, sensor limits and noise, mounting poses."""

from pathlib import Path

import numpy as np
import pytest

from pipeline.io.ros_map import OccupancyMap, Wall, load_ros_map, load_walls
from pipeline.localisation.lidar import (LidarConfig, LidarMount, RayCaster, WallRayCaster, default_mounts, scan_points_M,
                                         simulate_scans)

OFFICE = Path(__file__).resolve().parents[3] / "maps" / "office" / "office.yaml"


def _box_map():
    """10 x 5 m at 5 cm, a wall column whose west face is x = 4.0 m, walls along the border."""
    occupancy = np.zeros((100, 200))
    occupancy[:, 80:82] = 1.0
    occupancy[[0, -1], :] = 1.0
    occupancy[:, [0, -1]] = 1.0
    return OccupancyMap(occupancy, 0.05, np.array([0.0, 0.0, 0.0]))


def test_ranges_match_known_geometry():
    caster = RayCaster(_box_map())
    angles = np.deg2rad(np.array([0.0, 10.0, -25.0, 35.0]))  # all reach x = 4 below the top border
    origins = np.tile([1.0, 2.525], (4, 1))
    ranges = caster.cast(origins, angles, 25.0)
    np.testing.assert_allclose(ranges, 3.0 / np.cos(angles), atol=1e-4)
    # Straight down hits the bottom border row, whose top face is y = 0.05.
    np.testing.assert_allclose(caster.cast([[1.0, 2.525]], [-np.pi / 2], 25.0), [2.475], atol=1e-4)


def test_ray_casting_agrees_with_dense_marching_on_the_office():
    m = load_ros_map(OFFICE)
    caster = RayCaster(m)
    rng = np.random.default_rng(0)
    free = np.argwhere(m.free_mask())
    origins = m.grid_to_world(free[rng.integers(0, len(free), 60)])
    angles = rng.uniform(-np.pi, np.pi, 60)
    ranges = caster.cast(origins, angles, 25.0)
    # Reference: 2 mm steps, first sample inside an occupied cell (or off the map).
    steps = np.arange(0.0, 25.0, 0.002)
    reference = np.full(60, np.inf)
    for i in range(60):  # the reference is deliberately naive; the caster under test is vectorised
        points = origins[i] + steps[:, None] * np.array([np.cos(angles[i]), np.sin(angles[i])])
        rc = m.world_to_grid(points)
        inside = m.in_bounds(rc)
        occupied = np.zeros(len(points), dtype=bool)
        occupied[inside] = m.occupied_mask()[rc[inside, 0], rc[inside, 1]]
        first_out = np.argmax(~inside) if (~inside).any() else len(points)
        hits = np.flatnonzero(occupied[:first_out])
        if hits.size:
            reference[i] = steps[hits[0]]
    assert np.isfinite(reference).sum() > 50
    np.testing.assert_array_equal(np.isfinite(ranges), np.isfinite(reference))
    finite = np.isfinite(reference)
    assert np.all((reference[finite] - ranges[finite] >= -1e-6) & (reference[finite] - ranges[finite] < 0.0021))


def test_four_corner_sensors_see_the_walls_with_bounded_noise():
    m = load_ros_map(OFFICE)
    caster = RayCaster(m)
    base = np.array([3.0, 5.0, 0.4])
    config = LidarConfig(angular_resolution_rad=np.deg2rad(0.5), seed=1)
    exact = simulate_scans(caster, base, LidarConfig(angular_resolution_rad=np.deg2rad(0.5), range_noise_std_m=0.0))
    noisy = simulate_scans(caster, base, config)
    assert [s.sensor for s in noisy] == ["front_left", "front_right", "rear_left", "rear_right"]
    assert all(s.ranges_m.shape == (541,) for s in noisy)  # 270 deg at 0.5 deg, both ends
    both = np.concatenate([n.valid & e.valid for n, e in zip(noisy, exact)])
    with np.errstate(invalid="ignore"):  # inf - inf where a beam has no return
        error = np.concatenate([n.ranges_m - e.ranges_m for n, e in zip(noisy, exact)])[both]
    assert np.abs(error).max() <= 0.05 + 1e-12
    assert 0.02 < error.std() < 0.03
    # Noise-free end points lie on occupied-cell faces: 1 mm short of each is free space, 1 mm
    # beyond is inside a wall (but where a beam just clips a cell's corner).
    c, s = np.cos(base[2]), np.sin(base[2])
    beyond, before = [], []
    for scan in exact:
        valid = scan.valid
        x, y, yaw = scan.mount_xy_yaw
        a = yaw + scan.angles_rad[valid]
        for offset, out in ((0.001, beyond), (-0.001, before)):
            r = scan.ranges_m[valid] + offset
            p_W = base[:2] + np.column_stack([x + r * np.cos(a), y + r * np.sin(a)]) @ np.array([[c, s], [-s, c]])
            out.append(m.is_occupied_W(p_W))
    assert np.concatenate(beyond).mean() > 0.99 and not np.concatenate(before).any()


def test_range_limits_drop_returns():
    caster = RayCaster(_box_map())
    mounts = (LidarMount("only", (0.0, 0.0, 0.0)),)
    near_wall = simulate_scans(caster, np.array([3.9, 2.5, 0.0]), LidarConfig(mounts=mounts, range_noise_std_m=0.0,
                                                                              field_of_view_rad=np.deg2rad(10)))
    assert not near_wall[0].valid.any()  # 10 cm to the wall: under the 0.2 m minimum
    short = simulate_scans(caster, np.array([1.0, 2.5, 0.0]), LidarConfig(mounts=mounts, max_range_m=2.0,
                                                                          field_of_view_rad=np.deg2rad(10)))
    assert not short[0].valid.any()  # the wall is 3 m away, beyond a 2 m sensor
    empty = OccupancyMap(np.zeros((40, 40)), 0.05, np.zeros(3))
    assert not np.isfinite(RayCaster(empty).cast([[1.0, 1.0]], [0.3], 25.0)).any()


def test_default_mounts_are_outward_facing_corners_at_lidar_height():
    mounts = default_mounts(0.3, 0.25)
    xy = np.array([m.xy_yaw[:2] for m in mounts])
    np.testing.assert_allclose(np.abs(xy), [[0.3, 0.25]] * 4)
    for m in mounts:
        heading = np.array([np.cos(m.xy_yaw[2]), np.sin(m.xy_yaw[2])])
        assert heading @ np.sign(m.xy_yaw[:2]) > 1.0  # looks away from the base centre, diagonally
        assert m.height_m == 0.20


def test_scan_points_are_thinned_per_sensor():
    m = load_ros_map(OFFICE)
    scans = simulate_scans(RayCaster(m), np.array([3.0, 5.0, 0.0]), LidarConfig(angular_resolution_rad=np.deg2rad(0.25)))
    assert len(scan_points_M(scans, 30)) == 30 * len(scans)
    assert len(scan_points_M(scans)) == sum(int(s.valid.sum()) for s in scans)


def test_bad_config_names_the_field():
    with pytest.raises(ValueError, match="angular_resolution_rad"):
        LidarConfig(angular_resolution_rad=0.0)
    with pytest.raises(ValueError, match="max_range_m"):
        LidarConfig(min_range_m=5.0, max_range_m=1.0)
    with pytest.raises(ValueError, match="base_xytheta"):
        simulate_scans(_box_map(), np.zeros(2))


def test_wall_caster_hits_capsule_surfaces():
    caster = WallRayCaster([Wall("w", np.array([[2.0, 0.0], [2.0, 4.0]]), thickness_m=0.2)])
    # Face-on: the face is at x = 1.9. Past the top end the round cap (radius 0.1 at (2, 4)) is hit.
    ranges = caster.cast([[0.0, 2.0], [0.0, 4.05], [0.0, 4.2], [2.0, 6.0]], [0.0, 0.0, 0.0, -np.pi / 2], 25.0)
    np.testing.assert_allclose(ranges[:2], [1.9, 2.0 - np.sqrt(0.1 ** 2 - 0.05 ** 2)], atol=1e-12)
    assert ranges[2] == np.inf
    np.testing.assert_allclose(ranges[3], 1.9, atol=1e-12)


def test_wall_caster_and_the_rasterised_map_agree_to_a_cell():
    m = load_ros_map(OFFICE)
    walls = load_walls(OFFICE.parent / "walls.json")
    config = LidarConfig(range_noise_std_m=0.0)
    base = np.array([3.0, 5.0, 0.3])
    from_walls = np.concatenate([s.ranges_m for s in simulate_scans(WallRayCaster(walls), base, config)])
    from_grid = np.concatenate([s.ranges_m for s in simulate_scans(RayCaster(m), base, config)])
    both = np.isfinite(from_walls) & np.isfinite(from_grid)
    assert both.mean() > 0.95
    difference = np.abs(from_walls[both] - from_grid[both])
    assert np.median(difference) < 0.01 and np.mean(difference < 0.05) > 0.95  # grazing rays may differ more
