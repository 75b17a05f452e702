"""RANSAC plane: recovers a known plane with 50 % outliers, both back ends, seeded."""

import numpy as np
import pytest

from pipeline.geometry.plane import Plane
from pipeline.perception.plane.ransac import RansacConfig, fit_plane_ransac, fit_plane_weighted


def _plane_with_outliers(seed: int, n: int = 4000, outlier_fraction: float = 0.5, noise_m: float = 0.002):
    rng = np.random.default_rng(seed)
    normal = rng.normal(size=3)
    normal /= np.linalg.norm(normal)
    offset = -1.5
    e1 = np.cross(normal, [1.0, 0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    n_in = int(n * (1 - outlier_fraction))
    uv = rng.uniform(-1, 1, size=(n_in, 2))
    inliers = -offset * normal + uv[:, :1] * e1 + uv[:, 1:] * e2 + rng.normal(size=(n_in, 1)) * noise_m * normal
    outliers = rng.uniform(-2, 2, size=(n - n_in, 3))
    points = np.vstack([inliers, outliers])
    truth = np.zeros(n, bool)
    truth[:n_in] = True
    return points, Plane(normal, offset), truth


@pytest.mark.parametrize("backend", ["numpy", "open3d"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recovers_known_plane_with_half_outliers(backend, seed):
    points, truth, is_inlier = _plane_with_outliers(seed)
    fit = fit_plane_ransac(points, RansacConfig(backend=backend, seed=seed))
    assert fit is not None
    n = fit.plane.normal if fit.plane.normal @ truth.normal > 0 else -fit.plane.normal
    d = fit.plane.offset if fit.plane.normal @ truth.normal > 0 else -fit.plane.offset
    assert np.degrees(np.arccos(min(1.0, n @ truth.normal))) < 0.3
    assert abs(d - truth.offset) < 0.002
    # nearly every true inlier found, few outliers admitted (a 2 mm-noise band of a 4 m cube)
    assert (fit.inliers & is_inlier).sum() > 0.97 * is_inlier.sum()
    assert (fit.inliers & ~is_inlier).sum() < 0.02 * (~is_inlier).sum()
    assert fit.rms_m < 0.004


def test_seeded_and_deterministic():
    points, _, _ = _plane_with_outliers(3)
    a = fit_plane_ransac(points, RansacConfig(seed=7))
    b = fit_plane_ransac(points, RansacConfig(seed=7))
    np.testing.assert_array_equal(a.plane.normal, b.plane.normal)


def test_no_plane_in_too_few_points():
    assert fit_plane_ransac(np.random.default_rng(0).uniform(size=(10, 3))) is None


def test_bad_points_shape_raises():
    with pytest.raises(ValueError, match="points"):
        fit_plane_ransac(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="backend"):
        RansacConfig(backend="magic")


def test_scatter_fit_matches_svd():
    from pipeline.geometry.plane import fit_plane_least_squares

    points, _, is_inlier = _plane_with_outliers(4, outlier_fraction=0.0)
    a, b = fit_plane_weighted(points), fit_plane_least_squares(points)
    assert abs(abs(a.normal @ b.normal) - 1) < 1e-9
