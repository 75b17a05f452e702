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

import math

import numpy as np

from pipeline.geometry.plane import Plane

__all__ = ["RansacConfig", "PlaneFit", "fit_plane_ransac", "fit_plane_weighted", "normal_sigma", "plane_hypotheses",
           "JACKKNIFE_BLOCKS"]

JACKKNIFE_BLOCKS = 4  # image blocks per axis for normal_sigma's jackknife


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
    inlier distance [m]; n_inliers the inlier count; sigma_n_rad the normal's 1-σ angle [rad]
    (``normal_sigma``; None when not computed); normal_source where the normal came from
    ("local": this fit near the handle, "leaf": the leaf around it, plane/leaf_normal.py)."""

    plane: Plane
    inliers: np.ndarray
    rms_m: float
    n_inliers: int
    sigma_n_rad: float | None = None
    normal_source: str = "local"


def fit_plane_weighted(points: np.ndarray) -> Plane:
    """Total-least-squares plane through points (N >= 3, 3) via the 3x3 scatter matrix
    (same answer as the SVD of the centred cloud, far cheaper for large N)."""
    centroid = points.mean(axis=0)
    centred = points - centroid
    scatter = centred.T @ centred
    _, vecs = np.linalg.eigh(scatter)
    n = vecs[:, 0]
    return Plane(n, float(-n @ centroid))


def normal_sigma(q: np.ndarray, w: np.ndarray, normal: np.ndarray, r: np.ndarray,
                 blocks: np.ndarray | None = None) -> float:
    """The 1-σ angle [rad] of the normal of a weighted total-least-squares plane.

    q (N, 3) the inlier points [m], w (N,) their weights (∝ 1 / noise variance), normal (3,) the
    fitted unit normal, r (N,) their residuals [m]; blocks (N,) int: spatial block labels for the
    jackknife (None: the covariance alone). sqrt(Σ_k Var θ_k) over the two tilt directions.
    """
    W = float(w.sum())
    n = len(q)
    if n < 4 or W <= 0:
        return math.pi / 2
    c = w @ q / W
    d = q - c
    S = (d * w[:, None]).T @ d
    vals, vecs = np.linalg.eigh(S)
    # the unit-weight variance (r_i ~ N(0, s2 / w_i)), 3 dof; Var θ_k = s2 / λ_k
    s2 = float(w @ (r * r)) / (n - 3)
    var = s2 * (1.0 / max(vals[1], 1e-18) + 1.0 / max(vals[2], 1e-18))
    if blocks is not None:
        labels = np.unique(blocks)
        if len(labels) >= 4:
            # leave-one-block-out: the moments without block b, from per-block sums
            idx = np.searchsorted(labels, blocks)
            M0 = np.bincount(idx, weights=w, minlength=len(labels))
            M1 = np.stack([np.bincount(idx, weights=w * q[:, k], minlength=len(labels)) for k in range(3)], 1)
            wq = q * w[:, None]
            M2 = np.zeros((len(labels), 3, 3))
            for a in range(3):
                for b in range(a, 3):
                    M2[:, a, b] = M2[:, b, a] = np.bincount(idx, weights=wq[:, a] * q[:, b], minlength=len(labels))
            T0, T1, T2 = M0.sum(), M1.sum(0), M2.sum(0)
            L0, L1, L2 = T0 - M0, T1 - M1, T2 - M2  # (B,), (B, 3), (B, 3, 3)
            ok = L0 > 0.2 * T0
            if ok.sum() >= 4:
                cb = L1[ok] / L0[ok, None]
                Sb = L2[ok] - L0[ok, None, None] * cb[:, :, None] * cb[:, None, :]
                nb = np.linalg.eigh(Sb)[1][:, :, 0]  # (B, 3) smallest-eigenvalue vectors
                nb *= np.sign(nb @ normal)[:, None]
                tilt = nb - (nb @ normal)[:, None] * normal  # in-plane part: the tilt (small angles)
                k = int(ok.sum())
                mean = tilt.mean(0)
                var = max(var, (k - 1) / k * float(np.sum((tilt - mean) ** 2)))
    return float(math.sqrt(var))


def plane_hypotheses(points: np.ndarray, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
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
    q = points[inliers]
    sigma = normal_sigma(q, np.ones(len(q)), plane.normal, plane.signed_distance(q))
    return PlaneFit(plane=plane, inliers=inliers, rms_m=rms, n_inliers=int(inliers.sum()), sigma_n_rad=sigma)


def _ransac_numpy(points: np.ndarray, config: RansacConfig) -> Plane | None:
    rng = np.random.default_rng(config.seed)
    normals, offsets = plane_hypotheses(points, config.n_hypotheses, rng)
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
