"""Simulated 2D LiDAR scans on an occupancy grid, four sensors at the base's corners.

Sensors are RPLIDAR A3-like: 0.2..25 m range, range noise of +-5 cm (Gaussian, 2.5 cm 1-sigma,
truncated at 5 cm), configurable angular resolution, 20 cm above the floor (the map is what a
scanner sees at that height). Each sensor sits on a corner of the base footprint looking
outward along the diagonal with a 270 deg field of view (the base body hides the rest).

Ray casting marches all rays at once over the grid: each iteration, every ray advances by the
larger of the free distance the grid's Euclidean distance transform guarantees and the step to
its current cell's boundary (an exact grid traversal near walls, long jumps in open space),
stopping on the first occupied cell. The range is the distance to that cell's boundary.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from pipeline.io.ros_map import OccupancyMap, Wall

__all__ = ["LidarMount", "LidarConfig", "LidarScan", "default_mounts", "RayCaster", "WallRayCaster",
           "simulate_scans", "scan_points_M"]


@dataclass(frozen=True)
class LidarMount:
    """A sensor's planar pose in the base frame M: xy_yaw (3,) [m, m, rad]; height_m above the floor."""

    name: str
    xy_yaw: tuple[float, float, float]
    height_m: float = 0.20


def default_mounts(half_length_m: float = 0.30, half_width_m: float = 0.25, height_m: float = 0.20
                   ) -> tuple[LidarMount, ...]:
    """Four corner sensors of a base footprint 2*half_length x 2*half_width [m], facing outward.
    Defaults: the reference base's 0.60 x 0.50 m footprint."""
    a, b = half_length_m, half_width_m
    q = np.pi / 4
    return (LidarMount("front_left", (a, b, q), height_m), LidarMount("front_right", (a, -b, -q), height_m),
            LidarMount("rear_left", (-a, b, 3 * q), height_m), LidarMount("rear_right", (-a, -b, -3 * q), height_m))


@dataclass(frozen=True)
class LidarConfig:
    """Sensor model. Angles [rad], ranges [m]; seed for the range noise."""

    mounts: tuple[LidarMount, ...] = field(default_factory=default_mounts)
    angular_resolution_rad: float = np.deg2rad(1.0)
    field_of_view_rad: float = np.deg2rad(270.0)
    min_range_m: float = 0.20
    max_range_m: float = 25.0
    range_noise_std_m: float = 0.025
    range_noise_max_m: float = 0.05
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.mounts:
            raise ValueError("mounts: at least one sensor is needed")
        if not 0 < self.angular_resolution_rad <= np.pi:
            raise ValueError(f"angular_resolution_rad: expected (0, pi], got {self.angular_resolution_rad!r}")
        if not 0 < self.field_of_view_rad <= 2 * np.pi:
            raise ValueError(f"field_of_view_rad: expected (0, 2 pi], got {self.field_of_view_rad!r}")
        if not 0 <= self.min_range_m < self.max_range_m:
            raise ValueError(f"max_range_m: must exceed min_range_m >= 0 (got {self.min_range_m}, {self.max_range_m})")
        if self.range_noise_std_m < 0 or self.range_noise_max_m < 0:
            raise ValueError("range_noise_std_m: noise parameters must be >= 0")

    def beam_angles_rad(self) -> np.ndarray:
        """(B,) beam angles in the sensor frame, centred on its +x axis."""
        n = int(np.floor(self.field_of_view_rad / self.angular_resolution_rad + 1e-9))
        if self.field_of_view_rad < 2 * np.pi - 1e-9:
            n += 1  # include both ends of a partial sweep
        return -0.5 * self.field_of_view_rad + self.angular_resolution_rad * np.arange(n)


@dataclass(frozen=True)
class LidarScan:
    """One sensor's sweep: angles_rad (B,) in the sensor frame, ranges_m (B,) (inf: no return)."""

    sensor: str
    mount_xy_yaw: np.ndarray
    angles_rad: np.ndarray
    ranges_m: np.ndarray
    min_range_m: float
    max_range_m: float

    @property
    def valid(self) -> np.ndarray:
        return np.isfinite(self.ranges_m)


class RayCaster:
    """Exact ray/grid casting on an occupancy map, vectorised over rays. Build once per map."""

    def __init__(self, occupancy_map: OccupancyMap, max_iterations: int = 4000):
        self.map = occupancy_map
        # Grid indexed [row_from_bottom, col] so that cell (i, j) spans v in [i, i+1), u in [j, j+1).
        self._occupied = np.ascontiguousarray(occupancy_map.occupied_mask()[::-1])
        if self._occupied.any():
            edt = ndimage.distance_transform_edt(~self._occupied)
        else:
            edt = np.full(self._occupied.shape, float(sum(self._occupied.shape)))
        # From anywhere in a cell to anywhere in the nearest occupied cell is at least edt - sqrt(2).
        self._free_cells = np.maximum(edt - np.sqrt(2.0), 0.0)
        self._max_iterations = int(max_iterations)

    def cast(self, origins_W: np.ndarray, angles_W: np.ndarray, max_range_m: float) -> np.ndarray:
        """Ranges (R,) [m] from origins_W (R, 2) along headings angles_W (R,) to the first occupied
        cell; inf where the ray leaves the map or passes max_range_m. Origins inside an occupied
        cell return 0.
        """
        m = self.map
        origins_W = np.asarray(origins_W, dtype=float).reshape(-1, 2)
        angles_W = np.asarray(angles_W, dtype=float).reshape(-1)
        if len(origins_W) != len(angles_W):
            raise ValueError(f"angles_W: expected {len(origins_W)} angles, got {len(angles_W)}")
        res = m.resolution_m
        yaw = m.origin_xyyaw[2]
        c, s = np.cos(yaw), np.sin(yaw)
        rel = origins_W - m.origin_xyyaw[:2]
        origin_cells = np.column_stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]]) / res
        direction = np.column_stack([np.cos(angles_W - yaw), np.sin(angles_W - yaw)])
        direction[np.abs(direction) < 1e-12] = 0.0  # axis-parallel rays never cross the other axis' lines
        with np.errstate(divide="ignore"):
            inv_dir = np.where(direction != 0.0, 1.0 / np.where(direction != 0.0, direction, 1.0), 0.0)
        n_rows, n_cols = self._occupied.shape
        max_t = max_range_m / res
        t = np.zeros(len(origins_W))
        ranges = np.full(len(origins_W), np.inf)
        active = np.arange(len(origins_W))
        for _ in range(self._max_iterations):
            if active.size == 0:
                break
            p = origin_cells[active] + t[active, None] * direction[active]
            cell = np.floor(p).astype(np.int64)
            inside = (cell[:, 0] >= 0) & (cell[:, 0] < n_cols) & (cell[:, 1] >= 0) & (cell[:, 1] < n_rows)
            inside &= t[active] <= max_t
            cell_u, cell_v = np.where(inside, cell[:, 0], 0), np.where(inside, cell[:, 1], 0)
            hit = inside & self._occupied[cell_v, cell_u]
            ranges[active[hit]] = t[active[hit]] * res
            keep = inside & ~hit
            active, p, cell_u, cell_v = active[keep], p[keep], cell_u[keep], cell_v[keep]
            # Step to the current cell's boundary (exact traversal), or jump through guaranteed free space.
            d = direction[active]
            frac = p - np.column_stack([cell_u, cell_v])
            inv = inv_dir[active]
            to_boundary = np.where(d > 0, (1.0 - frac) * inv, np.where(d < 0, -frac * inv, np.inf))
            step = np.maximum(np.min(to_boundary, axis=1), self._free_cells[cell_v, cell_u])
            t[active] += step + 1e-6
        ranges[ranges > max_range_m] = np.inf
        return ranges


class WallRayCaster:
    """Ray casting against the wall polylines themselves (the geometry a map is rasterised from):
    each wall segment is a capsule of its thickness, i.e. two offset edges and round ends, as
    :func:`pipeline.io.ros_map.rasterise_walls` draws it. Use it as the world the sensors see, so
    the localisation map is only an approximation of it, as a real map is. Vectorised over rays x
    edges; the interiors of filled walls are behind their outlines, so outlines suffice.
    """

    def __init__(self, walls: tuple[Wall, ...] | list[Wall]):
        segments, halves = [], []
        for wall in walls:
            segs = wall.segments_W()
            segments.append(segs)
            halves.append(np.full(len(segs), wall.thickness_m / 2.0))
        if not segments:
            raise ValueError("walls: at least one wall is needed")
        seg = np.concatenate(segments)  # (S, 2, 2)
        half = np.concatenate(halves)  # (S,)
        a, b = seg[:, 0], seg[:, 1]
        length = np.linalg.norm(b - a, axis=1, keepdims=True)
        normal = np.column_stack([-(b - a)[:, 1], (b - a)[:, 0]]) / np.maximum(length, 1e-12)
        offset = normal * half[:, None]
        keep = length[:, 0] > 1e-12
        self._edge_start = np.concatenate([(a + offset)[keep], (a - offset)[keep]])  # (L, 2)
        self._edge_vector = np.concatenate([(b - a)[keep], (b - a)[keep]])
        self._circle_centre = np.concatenate([a, b])  # (C, 2)
        self._circle_radius = np.concatenate([half, half])

    def cast(self, origins_W: np.ndarray, angles_W: np.ndarray, max_range_m: float) -> np.ndarray:
        """Ranges (R,) [m] to the first wall surface; inf beyond max_range_m; 0 from inside a wall."""
        o = np.asarray(origins_W, dtype=float).reshape(-1, 2)
        angles_W = np.asarray(angles_W, dtype=float).reshape(-1)
        if len(o) != len(angles_W):
            raise ValueError(f"angles_W: expected {len(o)} angles, got {len(angles_W)}")
        d = np.column_stack([np.cos(angles_W), np.sin(angles_W)])
        best = np.full(len(o), np.inf)
        # Edges: o + t d = p + u e, t >= 0, u in [0, 1] (2D cross products).
        p, e = self._edge_start, self._edge_vector
        wx = p[None, :, 0] - o[:, None, 0]
        wy = p[None, :, 1] - o[:, None, 1]
        denom = d[:, 0:1] * e[None, :, 1] - d[:, 1:2] * e[None, :, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (wx * e[None, :, 1] - wy * e[None, :, 0]) / denom
            u = (wx * d[:, 1:2] - wy * d[:, 0:1]) / denom
        hit = (np.abs(denom) > 1e-12) & (t >= 0.0) & (u >= 0.0) & (u <= 1.0)
        if hit.any():
            best = np.minimum(best, np.where(hit, t, np.inf).min(axis=1))
        # Round ends: first root of |o + t d - c|^2 = r^2.
        oc_x = o[:, None, 0] - self._circle_centre[None, :, 0]
        oc_y = o[:, None, 1] - self._circle_centre[None, :, 1]
        half_b = d[:, 0:1] * oc_x + d[:, 1:2] * oc_y
        c = oc_x ** 2 + oc_y ** 2 - self._circle_radius[None, :] ** 2
        disc = half_b ** 2 - c
        with np.errstate(invalid="ignore"):
            t_circle = np.where(c <= 0.0, 0.0, -half_b - np.sqrt(disc))
        ok = (disc >= 0.0) & (t_circle >= 0.0)
        if ok.any():
            best = np.minimum(best, np.where(ok, t_circle, np.inf).min(axis=1))
        best[best > max_range_m] = np.inf
        return best


def _mount_arrays(mounts: tuple[LidarMount, ...]) -> np.ndarray:
    return np.array([m.xy_yaw for m in mounts], dtype=float).reshape(-1, 3)


def simulate_scans(caster: RayCaster | WallRayCaster | OccupancyMap, base_xytheta: np.ndarray, config: LidarConfig = LidarConfig(),
                   rng: np.random.Generator | None = None) -> tuple[LidarScan, ...]:
    """Scans from every mounted sensor with the base at base_xytheta (3,) [m, m, rad] in W.

    Noise draws from ``rng`` (default: a generator seeded with ``config.seed``). Returns below
    min_range_m or beyond max_range_m read inf (no return), as the real sensor drops them.
    """
    if isinstance(caster, OccupancyMap):
        caster = RayCaster(caster)
    base = np.asarray(base_xytheta, dtype=float)
    if base.shape != (3,) or not np.all(np.isfinite(base)):
        raise ValueError(f"base_xytheta: expected 3 finite numbers, got {base_xytheta!r}")
    rng = np.random.default_rng(config.seed) if rng is None else rng
    mounts = _mount_arrays(config.mounts)
    beams = config.beam_angles_rad()
    c, s = np.cos(base[2]), np.sin(base[2])
    sensor_xy_W = base[:2] + mounts[:, :2] @ np.array([[c, s], [-s, c]])
    angles_W = (base[2] + mounts[:, 2])[:, None] + beams[None, :]  # (S, B)
    origins = np.repeat(sensor_xy_W, len(beams), axis=0)
    ranges = caster.cast(origins, angles_W.ravel(), config.max_range_m + 3 * config.range_noise_max_m)
    noise = np.clip(config.range_noise_std_m * rng.standard_normal(ranges.shape),
                    -config.range_noise_max_m, config.range_noise_max_m)
    ranges = ranges + noise
    ranges[(ranges < config.min_range_m) | (ranges > config.max_range_m)] = np.inf
    ranges = ranges.reshape(len(mounts), len(beams))
    return tuple(LidarScan(sensor=m.name, mount_xy_yaw=mounts[i], angles_rad=beams, ranges_m=ranges[i],
                           min_range_m=config.min_range_m, max_range_m=config.max_range_m)
                 for i, m in enumerate(config.mounts))


def scan_points_M(scans: tuple[LidarScan, ...] | list[LidarScan], max_beams_per_sensor: int | None = None) -> np.ndarray:
    """Beam end points (N, 2) [m] in the base frame M of the valid returns, with each sensor's
    beams thinned evenly to at most ``max_beams_per_sensor`` (AMCL's max_beams)."""
    points = []
    for scan in scans:
        index = np.flatnonzero(scan.valid)
        if max_beams_per_sensor is not None and len(index) > max_beams_per_sensor:
            index = index[np.linspace(0, len(index) - 1, max_beams_per_sensor).round().astype(int)]
        x, y, yaw = scan.mount_xy_yaw
        a = yaw + scan.angles_rad[index]
        r = scan.ranges_m[index]
        points.append(np.column_stack([x + r * np.cos(a), y + r * np.sin(a)]))
    return np.vstack(points) if points else np.zeros((0, 2))
