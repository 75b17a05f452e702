"""AMCL-style particle filter: motion model, likelihood field, resampling, convergence on the sample map."""

from pathlib import Path

import numpy as np
import pytest

from pipeline.io.ros_map import OccupancyMap, load_ros_map, load_walls
from pipeline.localisation.drive import DriveConfig, corridor_drive_path, run_drive, with_clutter
from pipeline.localisation.lidar import LidarConfig, WallRayCaster, scan_points_M, simulate_scans
from pipeline.localisation.particle_filter import (
    LikelihoodField,
    MotionNoise,
    ParticleFilter,
    ParticleFilterConfig,
    Particles,
    estimate_pose,
    init_gaussian,
    init_uniform,
    kld_sample_count,
    low_variance_indices,
    resample,
    sample_omni_motion,
    weigh,
    wrap_angle,
)

OFFICE = Path(__file__).resolve().parents[3] / "maps" / "office" / "office.yaml"


def _compose(a, b):
    """SE(2) a (+) b for (..., 3) poses."""
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([a[..., 0] + c * b[..., 0] - s * b[..., 1], a[..., 1] + s * b[..., 0] + c * b[..., 1],
                     wrap_angle(a[..., 2] + b[..., 2])], axis=-1)


def _relative(a, b):
    """a^-1 (+) b."""
    c, s = np.cos(a[2]), np.sin(a[2])
    d = b[:2] - a[:2]
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], wrap_angle(b[2] - a[2])])


def test_noise_free_motion_applies_the_odometry_increment_in_each_particle_frame():
    rng = np.random.default_rng(0)
    poses = np.column_stack([rng.uniform(-5, 5, (50, 2)), rng.uniform(-np.pi, np.pi, 50)])
    odom_a, odom_b = np.array([1.0, 2.0, 0.3]), np.array([1.4, 1.7, -0.5])
    moved = sample_omni_motion(poses, odom_a, odom_b, MotionNoise(), rng=None)
    np.testing.assert_allclose(moved, _compose(poses, np.tile(_relative(odom_a, odom_b), (50, 1))), atol=1e-12)
    # Round trip: driving the increment back returns every particle to where it was.
    back = sample_omni_motion(moved, odom_b, odom_a, MotionNoise(), rng=None)
    np.testing.assert_allclose(back[:, :2], poses[:, :2], atol=1e-12)
    np.testing.assert_allclose(wrap_angle(back[:, 2] - poses[:, 2]), 0.0, atol=1e-12)
    # A particle at the odometry pose lands on the new odometry pose.
    np.testing.assert_allclose(sample_omni_motion(odom_a[None], odom_a, odom_b, MotionNoise(), None)[0], odom_b,
                               atol=1e-12)


def test_motion_noise_follows_the_amcl_omni_variances():
    noise = MotionNoise(alpha1=0.2, alpha2=0.1, alpha3=0.3, alpha4=0.15, alpha5=0.25)
    n = 200_000
    rng = np.random.default_rng(1)
    odom_a, odom_b = np.zeros(3), np.array([0.5, 0.0, 0.4])  # along +x, turning
    moved = sample_omni_motion(np.zeros((n, 3)), odom_a, odom_b, noise, rng)
    trans, rot = 0.5, 0.4
    expected = {
        "along": np.sqrt(noise.alpha3 * trans ** 2 + noise.alpha1 * rot ** 2),
        "across": np.sqrt(noise.alpha1 * rot ** 2 + noise.alpha5 * trans ** 2),
        "rot": np.sqrt(noise.alpha4 * rot ** 2 + noise.alpha2 * trans ** 2),
    }
    assert moved[:, 0].mean() == pytest.approx(trans, abs=0.003)
    assert moved[:, 0].std() == pytest.approx(expected["along"], rel=0.02)
    assert moved[:, 1].std() == pytest.approx(expected["across"], rel=0.02)
    assert wrap_angle(moved[:, 2] - rot).std() == pytest.approx(expected["rot"], rel=0.02)
    # No motion, no diffusion.
    assert np.all(sample_omni_motion(np.zeros((10, 3)), odom_a, odom_a, noise, rng) == 0.0)


def test_likelihood_field_is_distance_to_the_nearest_wall():
    occupancy = np.zeros((60, 60))
    occupancy[:, 30] = 1.0  # a wall cell column spanning x in [1.50, 1.55] m
    field = LikelihoodField(OccupancyMap(occupancy, 0.05, np.zeros(3)), max_occ_dist_m=1.0)
    x = np.array([1.525, 1.55, 1.5, 1.6, 1.775, 1.0, 0.1, 10.0])
    np.testing.assert_allclose(field.distance(np.column_stack([x, np.full(len(x), 1.5)])),
                               [0.0, 0.0, 0.0, 0.05, 0.225, 0.5, 1.0, 1.0], atol=1e-9)


def test_weights_prefer_the_true_pose():
    m = load_ros_map(OFFICE)
    config = ParticleFilterConfig()
    field = LikelihoodField(m)
    truth = np.array([3.0, 5.0, 0.2])
    points = scan_points_M(simulate_scans(m, truth, LidarConfig(seed=3)), config.max_beams_per_sensor)
    offsets = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.05], [0.5, -0.3, 0.2]])
    weighed = weigh(Particles(truth + offsets, np.zeros(5)), field, points, config)
    assert np.argmax(weighed.log_weights) == 0
    assert np.all(np.diff(np.sort(weighed.log_weights)) > 0)


def test_kld_count_grows_with_occupied_bins_and_respects_bounds():
    config = ParticleFilterConfig(n_min=100, n_max=5000, kld_error=0.01, kld_z=2.326)
    n = kld_sample_count(np.array([1, 2, 10, 50, 100, 10_000]), config)
    assert n[0] == 100 and n[-1] == 5000
    assert np.all(np.diff(n) >= 0)
    # Fox's formula at k = 50: (k-1)/(2 eps) (1 - 2/(9(k-1)) + sqrt(2/(9(k-1))) z)^3.
    a = 2 / (9 * 49)
    assert n[3] == int(np.ceil(49 / 0.02 * (1 - a + np.sqrt(a) * 2.326) ** 3))


def test_low_variance_resampling_keeps_counts_proportional_to_weights():
    rng = np.random.default_rng(2)
    weights = rng.random(40)
    weights /= weights.sum()
    counts = np.bincount(low_variance_indices(weights, 1000, rng), minlength=40)
    assert np.all(np.abs(counts - 1000 * weights) <= 1.0 + 1e-9)


def test_resampling_adapts_the_particle_count():
    config = ParticleFilterConfig(n_min=200, n_max=4000, seed=0)
    rng = np.random.default_rng(3)
    tight = init_gaussian(np.array([3.25, 5.25, 0.09]), np.array([0.02, 0.02, 0.01]), 4000, rng)  # one bin
    corner = init_gaussian(np.array([3.0, 5.0, 0.09]), np.array([0.02, 0.02, 0.01]), 4000, rng)  # four bins
    spread = init_gaussian(np.array([3.0, 5.0, 0.1]), np.array([2.0, 2.0, 1.5]), 4000, rng)
    assert resample(tight, config, rng).n == 200
    assert resample(corner, config, rng).n == kld_sample_count(np.array([4]), config)[0]
    assert resample(spread, config, rng).n > 1500


def test_estimate_uses_a_circular_mean_for_heading():
    poses = np.array([[1.0, 2.0, np.pi - 0.1], [3.0, 2.0, -np.pi + 0.1]])
    estimate = estimate_pose(Particles(poses, np.zeros(2)))
    np.testing.assert_allclose(estimate.xytheta[:2], [2.0, 2.0])
    assert abs(wrap_angle(estimate.xytheta[2] - np.pi)) < 1e-9
    assert estimate.covariance[2, 2] == pytest.approx(0.01)


@pytest.mark.parametrize("seed", [0, 1])
def test_converges_from_1m_20deg_error_on_the_sample_map(seed):
    m = load_ros_map(OFFICE)
    path, times = corridor_drive_path()
    rng = np.random.default_rng(seed)
    bearing = rng.uniform(-np.pi, np.pi)
    config = DriveConfig(initial_error_xytheta=(np.cos(bearing), np.sin(bearing), np.deg2rad(20.0) * (-1) ** seed),
                         seed=seed)
    result = run_drive(m, path, times, config)
    assert np.hypot(*config.initial_error_xytheta[:2]) == pytest.approx(1.0)
    drift = np.linalg.norm(result.odometry_xytheta[-1, :2] - result.truth_xytheta[-1, :2])
    assert drift > 0.08  # odometry alone would be off by this much
    assert result.position_error_m[-1] < 0.05
    assert result.heading_error_rad[-1] < np.deg2rad(2.0)
    assert result.converged_after_s() < 5.0


def test_stays_localised_among_unmapped_clutter():
    m = load_ros_map(OFFICE)
    world = with_clutter(m)
    assert world.occupied_mask().sum() > m.occupied_mask().sum() + 200
    path, times = corridor_drive_path()
    result = run_drive(m, path, times, DriveConfig(seed=5), world_map=world)
    settled = result.t_s - result.t_s[0] > 2.0
    assert result.position_error_m[settled].max() < 0.10  # passing a trolley it did not know of
    assert result.position_error_m[-1] < 0.05 and result.heading_error_rad[-1] < np.deg2rad(2.0)


def test_converges_when_the_world_is_the_true_wall_geometry():
    # The sensors see the polylines the map was rasterised from; the map is off by up to half a cell.
    m = load_ros_map(OFFICE)
    world = WallRayCaster(load_walls(OFFICE.parent / "walls.json"))
    path, times = corridor_drive_path()
    result = run_drive(m, path, times, DriveConfig(seed=6), world_map=world)
    assert result.position_error_m[-1] < 0.05 and result.heading_error_rad[-1] < np.deg2rad(2.0)
    assert result.position_error_m[result.t_s - result.t_s[0] > 2.0].max() < 0.05


def test_global_initialisation_and_bad_input():
    m = load_ros_map(OFFICE)
    particles = init_uniform(m, 500, np.random.default_rng(4))
    assert not m.is_occupied_W(particles.poses[:, :2]).any()
    pf = ParticleFilter(m, ParticleFilterConfig())
    with pytest.raises(ValueError, match="particles"):
        pf.update(np.zeros(3), np.zeros((0, 2)))
    with pytest.raises(ValueError, match="n_min"):
        ParticleFilterConfig(n_min=10, n_max=5)
    with pytest.raises(ValueError, match="sigma_hit_m"):
        ParticleFilterConfig(sigma_hit_m=0.0)
    with pytest.raises(ValueError, match="alpha3"):
        MotionNoise(alpha3=-1.0)
