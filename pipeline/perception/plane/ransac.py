"""RANSAC plane fit: vectorised numpy (batched hypotheses) or Open3D's ``segment_plane``.

The numpy version draws all hypotheses at once, scores them against a random subset of the
points in one matrix product, keeps the best, and refits the plane by total least squares on
its inliers (twice, the second time with the threshold tightened to the inlier noise). Both
back ends return the same :class:`PlaneFit`; on the 3000-point door clouds of ``detect_handle``
they cost the same (~0.65 ms, ``python -m pipeline.perception.timing``), and numpy stays the
default (seeded, no Open3D cloud copies).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.geometry.plane import Plane

__all__ = ["RansacConfig", "PlaneFit", "fit_plane_ransac", "fit_plane_weighted"]


@dataclass(frozen=True)
class RansacConfig:
    """RANSAC settings.

    distance_threshold_m: inlier band half-width [m] for hypothesis scoring.
    n_hypotheses: number of 3-point hypotheses drawn (numpy) / iterations (Open3D).
    max_score_points: hypotheses are scored on at most this many random points (speed).
    refit_sigma_factor: after the first refit, inliers are re-selected within
        max(min_refit_threshold_m, refit_sigma_factor x inlier RMS) [unitless factor].
    min_refit_threshold_m: floor of that band [m].
    min_inliers: fewer inliers than this means "no plane".
    backend: "numpy" or "open3d".
    seed: random seed for hypothesis sampling.
    """

    distance_threshold_m: float = 0.01
    n_hypotheses: int = 96
    max_score_points: int = 800
    refit_sigma_factor: float = 3.0
    min_refit_threshold_m: float = 0.003
    min_inliers: int = 50
    backend: str = "numpy"
    seed: int = 0

    def __post_init__(self) -> None:
        if self.backend not in ("numpy", "open3d"):
            raise ValueError(f"backend: must be 'numpy' or 'open3d', got {self.backend!r}")
        if self.distance_threshold_m <= 0:
            raise ValueError(f"distance_threshold_m: must be > 0 m, got {self.distance_threshold_m}")
        if self.n_hypotheses < 1:
            raise ValueError(f"n_hypotheses: must be >= 1, got {self.n_hypotheses}")


@dataclass(frozen=True)
class PlaneFit:
    """plane (unit normal, offset); inliers (N,) bool over the input points; rms_m the RMS
    inlier distance [m]; n_inliers the inlier count."""

    plane: Plane
    inliers: np.ndarray
    rms_m: float
    n_inliers: int


def fit_plane_weighted(points: np.ndarray) -> Plane:
    """Total-least-squares plane through points (N >= 3, 3) via the 3x3 scatter matrix
    (same answer as the SVD of the centred cloud, far cheaper for large N)."""
    centroid = points.mean(axis=0)
    centred = points - centroid
    scatter = centred.T @ centred
    _, vecs = np.linalg.eigh(scatter)
    n = vecs[:, 0]
    return Plane(n, float(-n @ centroid))


def _hypotheses(points: np.ndarray, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n random 3-point planes: normals (n, 3) unit (degenerate ones zero) and offsets (n,)."""
    idx = rng.integers(0, len(points), size=(n, 3))
    a, b, c = points[idx[:, 0]], points[idx[:, 1]], points[idx[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-12
    normals[ok] /= norms[ok, None]
    normals[~ok] = 0.0
    return normals, -np.einsum("ij,ij->i", normals, a)


def _refit(points: np.ndarray, plane: Plane, config: RansacConfig) -> PlaneFit | None:
    inliers = np.abs(plane.signed_distance(points)) < config.distance_threshold_m
    if inliers.sum() < config.min_inliers:
        return None
    plane = fit_plane_weighted(points[inliers])
    dist = np.abs(plane.signed_distance(points))
    rms = float(np.sqrt(np.mean(dist[inliers] ** 2)))
    band = min(config.distance_threshold_m, max(config.min_refit_threshold_m, config.refit_sigma_factor * rms))
    inliers = dist < band
    if inliers.sum() < config.min_inliers:
        return None
    plane = fit_plane_weighted(points[inliers])
    dist = np.abs(plane.signed_distance(points))
    inliers = dist < band
    rms = float(np.sqrt(np.mean(dist[inliers] ** 2))) if inliers.any() else float("inf")
    return PlaneFit(plane=plane, inliers=inliers, rms_m=rms, n_inliers=int(inliers.sum()))


def _ransac_numpy(points: np.ndarray, config: RansacConfig) -> Plane | None:
    rng = np.random.default_rng(config.seed)
    normals, offsets = _hypotheses(points, config.n_hypotheses, rng)
    if len(points) > config.max_score_points:
        sample = points[rng.integers(0, len(points), size=config.max_score_points)]
    else:
        sample = points
    # (M, n) distances of every scoring point to every hypothesis in one product.
    dist = np.abs(sample @ normals.T + offsets)
    scores = (dist < config.distance_threshold_m).sum(axis=0)
    scores[np.all(normals == 0, axis=1)] = -1
    best = int(np.argmax(scores))
    if scores[best] < 3:
        return None
    return Plane(normals[best], float(offsets[best]))


def _ransac_open3d(points: np.ndarray, config: RansacConfig) -> Plane | None:
    import open3d as o3d

    o3d.utility.random.seed(config.seed)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    coeffs, inliers = cloud.segment_plane(config.distance_threshold_m, 3, config.n_hypotheses)
    if len(inliers) < 3:
        return None
    n = np.asarray(coeffs[:3], dtype=float)
    norm = np.linalg.norm(n)
    return Plane(n / norm, float(coeffs[3] / norm))


def fit_plane_ransac(points: np.ndarray, config: RansacConfig = RansacConfig()) -> PlaneFit | None:
    """Dominant plane of points (N, 3) [m], or None when fewer than ``min_inliers`` support it."""
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points: expected shape (N, 3), got {points.shape}")
    if len(points) < max(3, config.min_inliers):
        return None
    plane = _ransac_numpy(points, config) if config.backend == "numpy" else _ransac_open3d(points, config)
    if plane is None:
        return None
    return _refit(points, plane, config)
