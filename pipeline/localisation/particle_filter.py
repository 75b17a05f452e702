"""AMCL-style particle filter for the planar base pose (x, y, theta) in the map frame W.

- Motion: AMCL's omnidirectional odometry model (``odom_model_type: omni``) with noise
  parameters alpha1..alpha5: the odometry increment between two updates is split into a
  translation along its bearing, a strafe across it and a rotation, each perturbed by Gaussian
  noise whose variance grows with the increment:
      sigma_trans  = sqrt(a3 dtrans^2 + a1 drot^2)     sigma_rot = sqrt(a4 drot^2 + a2 dtrans^2)
      sigma_strafe = sqrt(a1 drot^2 + a5 dtrans^2)
- Sensor: the likelihood field. The map's Euclidean distance transform (metres to the nearest
  occupied cell, capped at max_occ_dist) is precomputed; each beam end point, placed in W by a
  particle's pose, scores log(z_hit N(d; 0, sigma_hit) + z_rand / max_range), summed over a
  thinned set of beams; bilinear lookups keep the field smooth below the cell size.
- Resampling: low-variance (systematic), when the effective sample size drops below a fraction
  of the particle count; the count adapts by KLD-sampling (Fox 2003) between n_min and n_max,
  with AMCL's (0.5 m, 0.5 m, 10 deg) histogram bins.
Everything is vectorised over particles and beams; randomness comes from one seeded generator.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage

from pipeline.io.ros_map import OccupancyMap

__all__ = ["MotionNoise", "ParticleFilterConfig", "Particles", "PoseEstimate", "LikelihoodField",
           "sample_omni_motion", "init_gaussian", "init_uniform", "weigh", "kld_sample_count", "low_variance_indices",
           "resample", "estimate_pose", "ParticleFilter", "wrap_angle"]


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles [rad] wrapped into [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


@dataclass(frozen=True)
class MotionNoise:
    """AMCL omni model noise, dimensionless: alpha1 rotation from rotation, alpha2 rotation from
    translation, alpha3 translation from translation, alpha4 translation from rotation,
    alpha5 strafe from translation (as named in AMCL's parameters)."""

    alpha1: float = 0.05
    alpha2: float = 0.05
    alpha3: float = 0.05
    alpha4: float = 0.05
    alpha5: float = 0.05

    def __post_init__(self) -> None:
        for name in ("alpha1", "alpha2", "alpha3", "alpha4", "alpha5"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name}: expected >= 0, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class ParticleFilterConfig:
    """Filter parameters (units in the names; AMCL's parameter in brackets where it has one).

    n_min / n_max: particle count bounds [min_particles, max_particles]; kld_error, kld_z: KLD
    bound epsilon and upper standard-normal quantile [kld_err, kld_z]; bin_size_m, bin_size_rad:
    KLD histogram; sigma_hit_m [laser_sigma_hit]; z_hit, z_rand [laser_z_hit, laser_z_rand];
    max_occ_dist_m [laser_likelihood_max_dist]; max_range_m for z_rand's density;
    max_beams_per_sensor [laser_max_beams]; likelihood_exponent tempers the product over
    (correlated) beams, 1 = plain product; resample_neff_fraction: resample when
    N_eff < fraction * N; seed.
    """

    n_min: int = 300
    n_max: int = 3000
    kld_error: float = 0.01
    kld_z: float = 2.326
    bin_size_m: float = 0.5
    bin_size_rad: float = np.deg2rad(10.0)
    motion: MotionNoise = MotionNoise()
    sigma_hit_m: float = 0.08
    z_hit: float = 0.95
    z_rand: float = 0.05
    max_occ_dist_m: float = 2.0
    max_range_m: float = 25.0
    max_beams_per_sensor: int = 60
    likelihood_exponent: float = 0.5
    resample_neff_fraction: float = 0.5
    seed: int = 0

    def __post_init__(self) -> None:
        if not 1 <= self.n_min <= self.n_max:
            raise ValueError(f"n_min: need 1 <= n_min <= n_max, got {self.n_min}, {self.n_max}")
        for name in ("kld_error", "kld_z", "bin_size_m", "bin_size_rad", "sigma_hit_m", "max_occ_dist_m",
                     "max_range_m", "likelihood_exponent"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: expected > 0, got {getattr(self, name)!r}")
        if not (0 <= self.z_hit <= 1 and 0 <= self.z_rand <= 1 and self.z_hit + self.z_rand > 0):
            raise ValueError("z_hit: z_hit and z_rand must lie in [0, 1] and not both be 0")
        if not 0 <= self.resample_neff_fraction <= 1:
            raise ValueError(f"resample_neff_fraction: expected [0, 1], got {self.resample_neff_fraction!r}")
        if self.max_beams_per_sensor < 1:
            raise ValueError(f"max_beams_per_sensor: expected >= 1, got {self.max_beams_per_sensor!r}")


@dataclass(frozen=True)
class Particles:
    """poses (P, 3) [m, m, rad] in W; log_weights (P,) (unnormalised)."""

    poses: np.ndarray
    log_weights: np.ndarray

    @property
    def weights(self) -> np.ndarray:
        w = np.exp(self.log_weights - self.log_weights.max())
        return w / w.sum()

    @property
    def n(self) -> int:
        return int(len(self.poses))

    @property
    def n_eff(self) -> float:
        w = self.weights
        return float(1.0 / np.sum(w * w))


@dataclass(frozen=True)
class PoseEstimate:
    """xytheta (3,) weighted mean [m, m, rad]; covariance (3, 3); particle count; N_eff."""

    xytheta: np.ndarray
    covariance: np.ndarray
    n_particles: int
    n_eff: float


class LikelihoodField:
    """Distance [m] from any point in W to the nearest occupied cell, capped at max_occ_dist_m.

    Measured to the cell's extent (distance between centres minus half a cell; 0 inside and on
    the faces of occupied cells). Lookups interpolate bilinearly between cell centres; off the map the distance is the cap.
    """

    def __init__(self, occupancy_map: OccupancyMap, max_occ_dist_m: float = 2.0):
        self.map = occupancy_map
        self.max_occ_dist_m = float(max_occ_dist_m)
        occupied = occupancy_map.occupied_mask()
        res = occupancy_map.resolution_m
        if occupied.any():
            # To the occupied cell's extent, not its centre: a wall's surface lies anywhere in its
            # cells, so a return on a cell face is a hit. Occupied centres hold -res/2, so that
            # interpolating between centres crosses 0 on the faces; lookups clamp at 0.
            signed = ndimage.distance_transform_edt(~occupied) * res - 0.5 * res
        else:
            signed = np.full(occupied.shape, self.max_occ_dist_m)
        signed = np.minimum(signed, self.max_occ_dist_m)
        self.distance_m = np.maximum(signed, 0.0)  # (H, W) per cell centre, image orientation
        # Flipped to [row_from_bottom, col] and padded with the cap, so clipped lookups read it.
        self._padded = np.pad(signed[::-1], 2, constant_values=self.max_occ_dist_m)
        self._flat = np.ascontiguousarray(self._padded).ravel()
        yaw = occupancy_map.origin_xyyaw[2]
        self._cos, self._sin = float(np.cos(yaw)), float(np.sin(yaw))

    def distance(self, points_W: np.ndarray) -> np.ndarray:
        """Points (..., 2) [m] -> distances (...) [m]."""
        points_W = np.asarray(points_W, dtype=float)
        return self.distance_xy(points_W[..., 0], points_W[..., 1])

    def distance_xy(self, x_W: np.ndarray, y_W: np.ndarray) -> np.ndarray:
        """Same as :meth:`distance` for separate coordinate arrays of one shape."""
        m = self.map
        dx, dy = x_W - m.origin_xyyaw[0], y_W - m.origin_xyyaw[1]
        inv_res = 1.0 / m.resolution_m
        # Continuous cell coordinates with centres at integers, shifted by the 2-cell pad.
        u = (self._cos * dx + self._sin * dy) * inv_res + 1.5
        v = (-self._sin * dx + self._cos * dy) * inv_res + 1.5
        n_rows, n_cols = self._padded.shape
        u = np.clip(u, 0.0, n_cols - 1.001)
        v = np.clip(v, 0.0, n_rows - 1.001)
        u0, v0 = u.astype(np.int64), v.astype(np.int64)  # floor: both are >= 0
        fu, fv = u - u0, v - v0
        index = v0 * n_cols + u0
        g = self._flat
        a, b, c, d = g[index], g[index + 1], g[index + n_cols], g[index + n_cols + 1]
        bottom = a + (b - a) * fu
        top = c + (d - c) * fu
        return np.maximum(bottom + (top - bottom) * fv, 0.0)


def sample_omni_motion(poses: np.ndarray, odom_previous: np.ndarray, odom_now: np.ndarray, noise: MotionNoise,
                       rng: np.random.Generator | None) -> np.ndarray:
    """AMCL's omni odometry model: move poses (P, 3) by the odometry increment odom_previous ->
    odom_now (each (3,) [m, m, rad] in the odometry frame). rng None: noise-free."""
    poses = np.asarray(poses, dtype=float)
    odom_previous = np.asarray(odom_previous, dtype=float)
    odom_now = np.asarray(odom_now, dtype=float)
    if poses.ndim != 2 or poses.shape[1] != 3:
        raise ValueError(f"poses: expected (P, 3), got {poses.shape}")
    if odom_previous.shape != (3,) or odom_now.shape != (3,):
        raise ValueError("odom_now: odometry poses must be (3,) [x, y, theta]")
    dx, dy = odom_now[:2] - odom_previous[:2]
    delta_trans = float(np.hypot(dx, dy))
    delta_rot = float(wrap_angle(odom_now[2] - odom_previous[2]))
    n = len(poses)
    # Bearing of the translation relative to the odometry heading, applied to each particle's heading.
    bearing = wrap_angle(np.arctan2(dy, dx) - odom_previous[2]) + poses[:, 2] if delta_trans > 0 else poses[:, 2]
    trans, rot, strafe = np.full(n, delta_trans), np.full(n, delta_rot), np.zeros(n)
    if rng is not None:
        a = noise
        trans = trans + rng.standard_normal(n) * np.sqrt(a.alpha3 * delta_trans ** 2 + a.alpha1 * delta_rot ** 2)
        rot = rot + rng.standard_normal(n) * np.sqrt(a.alpha4 * delta_rot ** 2 + a.alpha2 * delta_trans ** 2)
        strafe = rng.standard_normal(n) * np.sqrt(a.alpha1 * delta_rot ** 2 + a.alpha5 * delta_trans ** 2)
    cb, sb = np.cos(bearing), np.sin(bearing)
    moved = np.empty_like(poses)
    moved[:, 0] = poses[:, 0] + trans * cb + strafe * sb
    moved[:, 1] = poses[:, 1] + trans * sb - strafe * cb
    moved[:, 2] = wrap_angle(poses[:, 2] + rot)
    return moved


def init_gaussian(mean_xytheta: np.ndarray, std_xytheta: np.ndarray, n: int, rng: np.random.Generator) -> Particles:
    """n particles ~ N(mean, diag(std^2)), equal weights."""
    mean = np.asarray(mean_xytheta, dtype=float)
    std = np.asarray(std_xytheta, dtype=float)
    if mean.shape != (3,) or std.shape != (3,) or np.any(std < 0):
        raise ValueError("std_xytheta: mean and std must be (3,) with std >= 0")
    poses = mean + rng.standard_normal((int(n), 3)) * std
    poses[:, 2] = wrap_angle(poses[:, 2])
    return Particles(poses=poses, log_weights=np.zeros(int(n)))


def init_uniform(occupancy_map: OccupancyMap, n: int, rng: np.random.Generator) -> Particles:
    """n particles spread uniformly over the map's free cells (global localisation)."""
    free = np.argwhere(occupancy_map.free_mask())
    if len(free) == 0:
        raise ValueError("occupancy_map: no free cells to place particles in")
    cells = free[rng.integers(0, len(free), int(n))]
    jitter = (rng.random((int(n), 2)) - 0.5) * occupancy_map.resolution_m
    xy = occupancy_map.grid_to_world(cells) + jitter
    poses = np.column_stack([xy, rng.uniform(-np.pi, np.pi, int(n))])
    return Particles(poses=poses, log_weights=np.zeros(int(n)))


def weigh(particles: Particles, field: LikelihoodField, points_M: np.ndarray, config: ParticleFilterConfig) -> Particles:
    """Multiply the weights by the likelihood-field probability of the scan end points (B, 2) in M."""
    points_M = np.asarray(points_M, dtype=float).reshape(-1, 2)
    if len(points_M) == 0:
        return particles
    poses = particles.poses
    log_likelihood = np.empty(len(poses))
    # Chunks of ~50k end points keep the temporaries in cache (about twice as fast as one pass).
    chunk = max(1, 50_000 // len(points_M))
    for start in range(0, len(poses), chunk):  # over blocks of particles; each block is vectorised
        block = poses[start:start + chunk]
        c, s = np.cos(block[:, 2])[:, None], np.sin(block[:, 2])[:, None]
        x_W = block[:, 0:1] + c * points_M[None, :, 0] - s * points_M[None, :, 1]
        y_W = block[:, 1:2] + s * points_M[None, :, 0] + c * points_M[None, :, 1]
        d = field.distance_xy(x_W, y_W)  # (b, B)
        p = config.z_hit * np.exp(-0.5 * (d / config.sigma_hit_m) ** 2) + config.z_rand / config.max_range_m
        log_likelihood[start:start + chunk] = np.log(p).sum(axis=1)
    return Particles(poses=poses, log_weights=particles.log_weights + config.likelihood_exponent * log_likelihood)


def kld_sample_count(k_bins: np.ndarray, config: ParticleFilterConfig) -> np.ndarray:
    """Fox's bound: particles needed so that the KL divergence between the sample-based and the
    true posterior stays below kld_error with probability given by kld_z, for k occupied bins."""
    k = np.asarray(k_bins, dtype=float)
    km1 = np.maximum(k - 1.0, 1.0)
    a = 2.0 / (9.0 * km1)
    n = km1 / (2.0 * config.kld_error) * (1.0 - a + np.sqrt(a) * config.kld_z) ** 3
    n = np.where(k <= 1, config.n_min, np.ceil(n))
    return np.clip(n, config.n_min, config.n_max).astype(np.int64)


def low_variance_indices(weights: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Systematic resampling: n indices with one random offset and stride 1/n."""
    cumulative = np.cumsum(weights)
    cumulative[-1] = 1.0
    positions = (rng.random() + np.arange(int(n))) / int(n)
    return np.searchsorted(cumulative, positions, side="left")


def resample(particles: Particles, config: ParticleFilterConfig, rng: np.random.Generator) -> Particles:
    """Low-variance resampling to a KLD-adapted count: draw n_max, shuffle, keep the shortest
    prefix whose occupied-bin count k is covered by kld_sample_count(k)."""
    indices = low_variance_indices(particles.weights, config.n_max, rng)
    poses = particles.poses[rng.permutation(indices)]
    bins = np.column_stack([np.floor(poses[:, 0] / config.bin_size_m), np.floor(poses[:, 1] / config.bin_size_m),
                            np.floor(wrap_angle(poses[:, 2]) / config.bin_size_rad)]).astype(np.int64)
    _, first = np.unique(bins, axis=0, return_index=True)
    is_new = np.zeros(len(poses), dtype=bool)
    is_new[first] = True
    k_prefix = np.cumsum(is_new)  # occupied bins among the first m+1 samples
    m = np.arange(1, len(poses) + 1)
    enough = (m >= kld_sample_count(k_prefix, config)) & (m >= config.n_min)
    n_keep = int(m[np.argmax(enough)]) if enough.any() else config.n_max
    return Particles(poses=poses[:n_keep], log_weights=np.zeros(n_keep))


def estimate_pose(particles: Particles) -> PoseEstimate:
    """Weighted mean (circular for theta) and covariance of the particles."""
    w = particles.weights
    poses = particles.poses
    theta = np.arctan2(w @ np.sin(poses[:, 2]), w @ np.cos(poses[:, 2]))
    mean = np.array([w @ poses[:, 0], w @ poses[:, 1], theta])
    delta = poses - mean
    delta[:, 2] = wrap_angle(delta[:, 2])
    covariance = (delta * w[:, None]).T @ delta
    return PoseEstimate(xytheta=mean, covariance=covariance, n_particles=particles.n, n_eff=particles.n_eff)


class ParticleFilter:
    """The filter's state and generator around the pure functions above.

    update(odom_now, points_M): move by the odometry increment since the last call, weigh by the
    scan end points (already thinned, in M), resample when N_eff is low; returns the estimate.
    """

    def __init__(self, occupancy_map: OccupancyMap, config: ParticleFilterConfig = ParticleFilterConfig()):
        self.map = occupancy_map
        self.config = config
        self.field = LikelihoodField(occupancy_map, config.max_occ_dist_m)
        self.rng = np.random.default_rng(config.seed)
        self.particles: Particles | None = None
        self._odom: np.ndarray | None = None
        self.timing_ms: dict[str, float] = {}

    def initialise(self, mean_xytheta: np.ndarray, std_xytheta: np.ndarray, odom_xytheta: np.ndarray,
                   n: int | None = None) -> None:
        self.particles = init_gaussian(mean_xytheta, std_xytheta, n or self.config.n_max, self.rng)
        self._odom = np.asarray(odom_xytheta, dtype=float).copy()

    def initialise_global(self, odom_xytheta: np.ndarray, n: int | None = None) -> None:
        self.particles = init_uniform(self.map, n or self.config.n_max, self.rng)
        self._odom = np.asarray(odom_xytheta, dtype=float).copy()

    def update(self, odom_xytheta: np.ndarray, points_M: np.ndarray) -> PoseEstimate:
        if self.particles is None or self._odom is None:
            raise ValueError("particles: call initialise() before update()")
        t0 = time.perf_counter()
        odom = np.asarray(odom_xytheta, dtype=float)
        poses = sample_omni_motion(self.particles.poses, self._odom, odom, self.config.motion, self.rng)
        self._odom = odom.copy()
        t1 = time.perf_counter()
        particles = weigh(replace(self.particles, poses=poses), self.field, points_M, self.config)
        t2 = time.perf_counter()
        estimate = estimate_pose(particles)
        if particles.n_eff < self.config.resample_neff_fraction * particles.n:
            particles = resample(particles, self.config, self.rng)
        t3 = time.perf_counter()
        self.particles = particles
        self.timing_ms = {"motion": 1e3 * (t1 - t0), "sensor": 1e3 * (t2 - t1), "resample": 1e3 * (t3 - t2),
                          "total": 1e3 * (t3 - t0)}
        return estimate
