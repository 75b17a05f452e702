"""Planes n . p + d = 0 with unit normal n."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Plane", "fit_plane_least_squares"]


@dataclass(frozen=True)
class Plane:
    """Plane n . p + d = 0; ``normal`` (3,) unit, ``offset`` d [m]."""

    normal: np.ndarray
    offset: float

    @property
    def coefficients(self) -> np.ndarray:
        """(4,) [a, b, c, d]."""
        return np.append(self.normal, self.offset)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) -> (N,) signed distance [m], positive on the normal's side."""
        return np.asarray(points, dtype=float) @ self.normal + self.offset

    def oriented_towards(self, p: np.ndarray) -> "Plane":
        """Same plane with its normal pointing to the side containing point p (3,)."""
        if float(self.signed_distance(np.asarray(p)[None])[0]) < 0:
            return Plane(-self.normal, -self.offset)
        return self

    def project(self, points: np.ndarray) -> np.ndarray:
        """Orthogonal projection of points (N, 3) onto the plane."""
        points = np.asarray(points, dtype=float)
        return points - np.outer(self.signed_distance(points), self.normal)

    def transformed(self, X_AB: np.ndarray) -> "Plane":
        """This plane (expressed in B) expressed in A."""
        n_A = X_AB[:3, :3] @ self.normal
        p_B = -self.offset * self.normal
        p_A = X_AB[:3, :3] @ p_B + X_AB[:3, 3]
        return Plane(n_A, float(-n_A @ p_A))


def fit_plane_least_squares(points: np.ndarray) -> Plane:
    """Total-least-squares plane through points (N >= 3, 3) via SVD of the centred cloud."""
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 3:
        raise ValueError(f"points: need (N>=3, 3), got {points.shape}")
    centroid = points.mean(axis=0)
    _, _, Vt = np.linalg.svd(points - centroid, full_matrices=False)
    n = Vt[-1]
    n = n / np.linalg.norm(n)
    return Plane(n, float(-n @ centroid))
