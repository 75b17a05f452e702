"""A scripted drive that exercises the whole loop: the base tracks a path (per-wheel PID with
slip), wheel odometry dead-reckons it (with a wheel-radius calibration error), the corner
LiDARs scan the map at the true pose, and the particle filter localises from a wrong guess.
Used by the tests and by ``doorkit bench-loc``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from pipeline.control.mecanum import MecanumConfig
from pipeline.control.tracking import TrackConfig, track_path, wheel_odometry, wrap_angle
from pipeline.io.ros_map import OccupancyMap
from pipeline.localisation.lidar import LidarConfig, RayCaster, WallRayCaster, scan_points_M, simulate_scans
from pipeline.localisation.particle_filter import ParticleFilter, ParticleFilterConfig

__all__ = ["DriveConfig", "DriveResult", "corridor_drive_path", "run_drive", "with_clutter", "OFFICE_CLUTTER_XYWH"]

# Unmapped things in the sample office (bins, a trolley, people's legs): (x, y, width, height) [m].
OFFICE_CLUTTER_XYWH = ((3.0, 4.2, 0.4, 0.3), (6.0, 5.75, 0.5, 0.2), (8.5, 4.15, 0.3, 0.3), (4.0, 7.0, 0.6, 0.6),
                       (12.0, 3.0, 0.8, 0.4), (1.0, 5.5, 0.3, 0.3))


def with_clutter(occupancy_map: OccupancyMap, boxes_xywh=OFFICE_CLUTTER_XYWH) -> OccupancyMap:
    """A copy of the map with axis-aligned boxes (x, y, width, height) [m] in W marked occupied:
    the world the sensors see when it has changed since the map was made."""
    occupancy = occupancy_map.occupancy.copy()
    for x, y, w, h in boxes_xywh:
        (r0, c0), (r1, c1) = occupancy_map.world_to_grid(np.array([[x, y + h], [x + w, y]]))
        r0, r1 = sorted((int(np.clip(r0, 0, occupancy_map.height_cells - 1)), int(np.clip(r1, 0, occupancy_map.height_cells - 1))))
        c0, c1 = sorted((int(np.clip(c0, 0, occupancy_map.width_cells - 1)), int(np.clip(c1, 0, occupancy_map.width_cells - 1))))
        occupancy[r0:r1 + 1, c0:c1 + 1] = 1.0
    return replace(occupancy_map, occupancy=occupancy, image_path=None)


@dataclass(frozen=True)
class DriveConfig:
    """initial_error_xytheta: offset of the filter's initial guess from the true start [m, m, rad];
    initial_std_xytheta: spread of the initial particle cloud [m, m, rad];
    odometry_radius_error: relative wheel-radius error of the odometry [-];
    update_period_s: time between filter updates [s]; seed for every noise source."""

    initial_error_xytheta: tuple[float, float, float] = (0.8, 0.6, float(np.deg2rad(20.0)))
    initial_std_xytheta: tuple[float, float, float] = (0.7, 0.7, 0.35)
    odometry_radius_error: float = 0.03
    update_period_s: float = 0.2
    track: TrackConfig = field(default_factory=TrackConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    filter: ParticleFilterConfig = field(default_factory=ParticleFilterConfig)
    seed: int = 0


@dataclass(frozen=True)
class DriveResult:
    """Per filter update (U,): t_s, truth (U, 3), odometry (U, 3), estimate (U, 3),
    position_error_m, heading_error_rad, n_particles, update_ms (filter only, not the sensor
    simulation)."""

    t_s: np.ndarray
    truth_xytheta: np.ndarray
    odometry_xytheta: np.ndarray
    estimate_xytheta: np.ndarray
    position_error_m: np.ndarray
    heading_error_rad: np.ndarray
    n_particles: np.ndarray
    update_ms: np.ndarray

    def converged_after_s(self, position_m: float = 0.05, heading_rad: float = np.deg2rad(2.0)) -> float:
        """First time after which every update stays within the bounds (inf if never)."""
        ok = (self.position_error_m < position_m) & (self.heading_error_rad < heading_rad)
        bad = np.flatnonzero(~ok)
        if bad.size == 0:
            return float(self.t_s[0] - self.t_s[0])
        if bad[-1] == len(ok) - 1:
            return float("inf")
        return float(self.t_s[bad[-1] + 1] - self.t_s[0])


def corridor_drive_path(n: int = 101, duration_s: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """A 5 m drive along the sample office's corridor, weaving and turning 0.6 rad: (path (n, 3), times (n,))."""
    t = np.linspace(0.0, duration_s, n)
    s = t / duration_s
    s = 3 * s ** 2 - 2 * s ** 3
    return np.column_stack([2.0 + 5.0 * s, 5.0 + 0.3 * np.sin(np.pi * s), 0.6 * s]), t


def run_drive(occupancy_map: OccupancyMap, path_xytheta: np.ndarray, times: np.ndarray,
              config: DriveConfig = DriveConfig(),
              world_map: OccupancyMap | RayCaster | WallRayCaster | None = None) -> DriveResult:
    """Drive path_xytheta (N, 3) at times (N,) and localise on ``occupancy_map``. The LiDARs see
    ``world_map`` (default: the same map): another grid (e.g. with unmapped clutter) or a caster,
    such as :class:`WallRayCaster` over the wall polylines the map was rasterised from."""
    seed = config.seed
    track_config = replace(config.track, seed=seed)
    tracked = track_path(path_xytheta, times, track_config)
    base = track_config.base
    odometry_base = MecanumConfig(wheel_radius_m=base.wheel_radius_m * (1.0 + config.odometry_radius_error),
                                  lx_m=base.lx_m, ly_m=base.ly_m, max_wheel_speed_rad_s=base.max_wheel_speed_rad_s)
    odometry = wheel_odometry(tracked, replace(track_config, base=odometry_base))
    if world_map is None or isinstance(world_map, OccupancyMap):
        caster = RayCaster(occupancy_map if world_map is None else world_map)
    else:
        caster = world_map
    rng = np.random.default_rng(seed + 1)
    pf = ParticleFilter(occupancy_map, replace(config.filter, seed=seed))
    truth = tracked.pose_xytheta
    pf.initialise(truth[0] + np.asarray(config.initial_error_xytheta), np.asarray(config.initial_std_xytheta),
                  odometry[0])
    stride = max(1, int(round(config.update_period_s / track_config.control_period_s)))
    index = np.arange(0, len(tracked.t_s), stride)
    estimates, n_particles, update_ms = [], [], []
    for k in index:  # filter updates happen in time order
        scans = simulate_scans(caster, truth[k], config.lidar, rng)
        points_M = scan_points_M(scans, config.filter.max_beams_per_sensor)
        t0 = time.perf_counter()
        estimate = pf.update(odometry[k], points_M)
        update_ms.append(1e3 * (time.perf_counter() - t0))
        estimates.append(estimate.xytheta)
        n_particles.append(estimate.n_particles)
    estimates = np.array(estimates)
    return DriveResult(t_s=tracked.t_s[index], truth_xytheta=truth[index], odometry_xytheta=odometry[index],
                       estimate_xytheta=estimates,
                       position_error_m=np.linalg.norm(estimates[:, :2] - truth[index, :2], axis=1),
                       heading_error_rad=np.abs(wrap_angle(estimates[:, 2] - truth[index, 2])),
                       n_particles=np.array(n_particles), update_ms=np.array(update_ms))
