"""Pinhole camera in the optical frame C: +z forward, +x right, +y down."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CameraIntrinsics", "deproject_depth", "project_points", "pixel_grid"]


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics. fx, fy, cx, cy in pixels; width, height in pixels."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def from_K(cls, K: np.ndarray, width: int, height: int) -> "CameraIntrinsics":
        K = np.asarray(K, dtype=float)
        if K.shape != (3, 3):
            raise ValueError(f"K: expected shape (3, 3), got {K.shape}")
        if not np.all(np.isfinite(K)):
            raise ValueError("K: contains NaN or inf")
        if abs(np.linalg.det(K)) < 1e-9 or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError("K: singular or non-positive focal length")
        return cls(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(width), int(height))

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, factor: float) -> "CameraIntrinsics":
        """Intrinsics of the image resized by ``factor`` (pixel-centre convention)."""
        return CameraIntrinsics(
            self.fx * factor, self.fy * factor, (self.cx + 0.5) * factor - 0.5, (self.cy + 0.5) * factor - 0.5,
            int(round(self.width * factor)), int(round(self.height * factor)),
        )


def pixel_grid(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates u (H, W) columns and v (H, W) rows, float64."""
    v, u = np.mgrid[0:height, 0:width].astype(float)
    return u, v


def deproject_depth(depth_m: np.ndarray, intrinsics: CameraIntrinsics, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Depth image (H, W) in metres (0 = no data) -> points_C (N, 3) and their flat pixel indices (N,).

    ``stride`` subsamples rows and columns; indices always refer to the full image.
    """
    H, W = depth_m.shape
    rows = np.arange(0, H, stride)
    cols = np.arange(0, W, stride)
    z = depth_m[np.ix_(rows, cols)]
    valid = np.isfinite(z) & (z > 0)
    rr, cc = np.nonzero(valid)
    v = rows[rr].astype(float)
    u = cols[cc].astype(float)
    zz = z[rr, cc].astype(float)
    x = (u - intrinsics.cx) / intrinsics.fx * zz
    y = (v - intrinsics.cy) / intrinsics.fy * zz
    flat = rows[rr] * W + cols[cc]
    return np.stack([x, y, zz], axis=1), flat


def deproject_pixels(uv: np.ndarray, depth_m: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Pixels uv (N, 2) [u, v] (integers, in the image) of a depth image (H, W) [m] -> points_C (K, 3)
    of those with valid depth (finite, > 0), in the order given. Out-of-image pixels raise."""
    uv = np.asarray(uv).reshape(-1, 2)
    H, W = depth_m.shape
    u = uv[:, 0].astype(np.int64)
    v = uv[:, 1].astype(np.int64)
    if len(uv) and (u.min() < 0 or v.min() < 0 or u.max() >= W or v.max() >= H):
        raise ValueError(f"uv: pixels outside the {W}x{H} depth image")
    z = depth_m[v, u].astype(float)
    ok = np.isfinite(z) & (z > 0)
    u, v, z = u[ok].astype(float), v[ok].astype(float), z[ok]
    return np.stack([(u - intrinsics.cx) / intrinsics.fx * z, (v - intrinsics.cy) / intrinsics.fy * z, z], axis=1)


def project_points(points_C: np.ndarray, intrinsics: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """points_C (N, 3) -> pixels uv (N, 2) and a mask (N,) of points in front of the camera."""
    points_C = np.asarray(points_C, dtype=float)
    z = points_C[:, 2]
    in_front = z > 1e-6
    safe_z = np.where(in_front, z, 1.0)
    u = intrinsics.fx * points_C[:, 0] / safe_z + intrinsics.cx
    v = intrinsics.fy * points_C[:, 1] / safe_z + intrinsics.cy
    return np.stack([u, v], axis=1), in_front
