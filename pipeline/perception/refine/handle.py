"""Handle geometry from its cluster of depth points: the paper's centroid and our shape fits.

The centroid of the visible points sits on the handle's camera-facing skin, not on its axis, so it
is biased by about (2/pi) x radius toward the camera plus whatever neck and rosette points the
cluster holds. ``method="refined"`` removes that bias by fitting the handle's shape to the
points with robust (Huber-weighted) Gauss-Newton:

* lever / pull bar / push bar: a cylinder (axis point, axis direction, radius); the grasp point is
  then placed along the fitted axis from the grip's measured ends (count-conservation estimates
  that tolerate depth noise, missing pixels and a visible end cap), per the contract: lever, the midpoint of the grip
  from the neck to the tip; bars, the midpoint of the bar.
* knob: a sphere; the grasp point is its centre.

All functions here work in the camera frame C on one frame's points; ``fuse/fuse.py`` merges frames.
Nothing here uses simulator-only information: just points, the fitted door plane and, when a
door spec is given, its nominal dims and prior grip direction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.geometry.plane import Plane

__all__ = [
    "CylinderFit",
    "SphereFit",
    "GripExtent",
    "fit_cylinder",
    "fit_sphere",
    "grip_extent",
    "cap_length_m",
    "guess_handle_type",
    "in_plane_axes",
    "robust_sigma",
    "perp_basis",
]


def robust_sigma(residuals: np.ndarray) -> float:
    """1.4826 x median absolute deviation (a Gaussian's sigma, robust to outliers)."""
    if len(residuals) == 0:
        return 0.0
    med = np.median(residuals)
    return float(1.4826 * np.median(np.abs(residuals - med)))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def perp_basis(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (3,), (3,) completing the unit axis ``a`` (3,) to a right-handed frame."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = _cross(a, helper)
    e1 /= np.linalg.norm(e1)
    return e1, _cross(a, e1)


@dataclass(frozen=True)
class CylinderFit:
    """Axis through ``point`` (3,) along unit ``axis`` (3,), ``radius`` [m]; ``rms_m`` robust sigma of
    the radial residuals; ``sigma_centre_m`` 1-sigma of the axis position across the axis;
    ``inliers`` (N,) bool (|residual| < 3 sigma); ``converged``."""

    point: np.ndarray
    axis: np.ndarray
    radius: float
    rms_m: float
    sigma_centre_m: float
    inliers: np.ndarray
    converged: bool


@dataclass(frozen=True)
class SphereFit:
    """Sphere ``centre`` (3,), ``radius`` [m]; ``rms_m``; ``sigma_centre_m``; ``inliers`` (N,)."""

    centre: np.ndarray
    radius: float
    rms_m: float
    sigma_centre_m: float
    inliers: np.ndarray
    converged: bool


def fit_cylinder(points: np.ndarray, axis0: np.ndarray, point0: np.ndarray, radius0: float,
                 fix_radius: bool = True, radius_bounds_m: tuple[float, float] = (0.003, 0.05),
                 iterations: int = 15, huber_k: float = 1.5, noise_floor_m: float = 0.0003) -> CylinderFit:
    """Robust Gauss-Newton cylinder fit to points (N, 3) from an initial axis/point/radius.

    Parameters per step: two tilts of the axis, two shifts of the axis point across it, and the
    radius unless ``fix_radius`` (a known radius makes a half-visible cylinder well-posed).
    """
    P = np.asarray(points, dtype=float)
    a = np.asarray(axis0, dtype=float) / np.linalg.norm(axis0)
    c = np.asarray(point0, dtype=float).copy()
    r = float(radius0)
    converged = False
    w = np.ones(len(P))
    sigma = noise_floor_m
    JtJ = np.eye(5)
    for it in range(iterations):
        e1, e2 = perp_basis(a)
        q = P - c
        s = q @ a
        d = q - np.outer(s, a)
        rho = np.linalg.norm(d, axis=1)
        u = d / np.maximum(rho, 1e-12)[:, None]
        res = rho - r
        if it in (0, 2, 5):  # the robust scale (a median) settles fast; refresh it rarely
            sigma = max(robust_sigma(res), noise_floor_m)
        k = huber_k * sigma
        w = np.minimum(1.0, k / np.maximum(np.abs(res), 1e-12))
        ue1, ue2 = u @ e1, u @ e2
        J = np.stack([-s * ue1, -s * ue2, -ue1, -ue2, -np.ones(len(P))], axis=1)
        if fix_radius:
            J = J[:, :4]
        JtW = J.T * w
        JtJ = JtW @ J
        step = np.linalg.solve(JtJ + 1e-9 * np.eye(len(JtJ)), -JtW @ res)
        a = a + step[0] * e1 + step[1] * e2
        a /= np.linalg.norm(a)
        c = c + step[2] * e1 + step[3] * e2
        if not fix_radius:
            r = float(np.clip(r + step[4], *radius_bounds_m))
        if np.max(np.abs(step[:4])) < 1e-6:
            converged = True
            break
    # keep the axis point near the middle of the data along the axis
    c = c + a * float(np.median((P - c) @ a))
    q = P - c
    rho = np.linalg.norm(q - np.outer(q @ a, a), axis=1)
    res = rho - r
    sigma = max(robust_sigma(res), noise_floor_m)
    try:
        cov = sigma**2 * np.linalg.inv(JtJ)
        sigma_centre = float(np.sqrt(cov[2, 2] + cov[3, 3]))
    except np.linalg.LinAlgError:
        sigma_centre = float("inf")
    return CylinderFit(c, a, r, sigma, sigma_centre, np.abs(res) < 3 * sigma, converged)


def fit_sphere(points: np.ndarray, centre0: np.ndarray, radius0: float, fix_radius: bool = True,
               radius_bounds_m: tuple[float, float] = (0.005, 0.08), iterations: int = 15,
               huber_k: float = 1.5, noise_floor_m: float = 0.0003) -> SphereFit:
    """Robust Gauss-Newton sphere fit to points (N, 3)."""
    P = np.asarray(points, dtype=float)
    c = np.asarray(centre0, dtype=float).copy()
    r = float(radius0)
    converged = False
    JtJ = np.eye(4)
    sigma = noise_floor_m
    for it in range(iterations):
        q = P - c
        rho = np.linalg.norm(q, axis=1)
        u = q / np.maximum(rho, 1e-12)[:, None]
        res = rho - r
        if it in (0, 2, 5):
            sigma = max(robust_sigma(res), noise_floor_m)
        w = np.minimum(1.0, huber_k * sigma / np.maximum(np.abs(res), 1e-12))
        J = np.concatenate([-u, -np.ones((len(P), 1))], axis=1)
        if fix_radius:
            J = J[:, :3]
        JtW = J.T * w
        JtJ = JtW @ J
        step = np.linalg.solve(JtJ + 1e-9 * np.eye(len(JtJ)), -JtW @ res)
        c = c + step[:3]
        if not fix_radius:
            r = float(np.clip(r + step[3], *radius_bounds_m))
        if np.max(np.abs(step[:3])) < 1e-6:
            converged = True
            break
    res = np.linalg.norm(P - c, axis=1) - r
    sigma = max(robust_sigma(res), noise_floor_m)
    try:
        cov = sigma**2 * np.linalg.inv(JtJ)
        sigma_centre = float(np.sqrt(np.trace(cov[:3, :3])))
    except np.linalg.LinAlgError:
        sigma_centre = float("inf")
    return SphereFit(c, r, sigma, sigma_centre, np.abs(res) < 3 * sigma, converged)


@dataclass(frozen=True)
class GripExtent:
    """Ends of the grip along the fitted axis: ``low`` and ``high`` [m] in the axis coordinate
    t = (p - point) . axis, with ``sigma_low_m`` / ``sigma_high_m`` their 1-sigma; ``truncated_low`` /
    ``truncated_high`` when that end touches the image or box border (not a true end)."""

    low: float
    high: float
    sigma_low_m: float
    sigma_high_m: float
    truncated_low: bool
    truncated_high: bool


def _end(s: np.ndarray, inset_m: float, window_m: float, cap_m: float) -> tuple[float, float]:
    """Position of the upper end of a run of axis coordinates s (N,) [m] and its 1-sigma.

    Near an end the points are the cylinder's side, uniform in s with density lam (points per
    metre) up to the end E, plus, when the flat end cap faces the camera, lam x cap_m cap points
    at s = E. Beyond an anchor a = (rough end - inset) the count C = lam (E - a) + lam cap_m is
    unchanged by symmetric depth noise and by random dropout (which scales lam and C alike), so
    E = a + C / lam - cap_m, with lam from the window [a - window, a]. Unlike the extreme point
    this is not pulled outward by noise nor inward by missing pixels.
    """
    n_all = len(s)
    rough = float(np.quantile(s, 1.0 - min(0.5, 3.0 / max(n_all, 1))))
    a = rough - inset_m
    n_window = int(np.count_nonzero((s > a - window_m) & (s <= a)))
    lam = n_window / window_m
    C = float(np.count_nonzero(s > a))
    if n_window < 5 or C == 0:
        return rough, inset_m
    E = float(np.clip(C / lam - cap_m, 0.0, 3.0 * inset_m))
    # Counting error of C and of the window: Poisson would give sqrt(count); pixels sample the
    # surface on a regular grid, so only dropout and noise crossing the anchor randomise them,
    # and the spread measured on the simulator is about 0.6 of Poisson.
    sigma = float(0.6 * np.sqrt(C + n_window * (C / n_window) ** 2) / lam)
    return a + E, sigma


def cap_length_m(radius_m: float, cos_view: float) -> float:
    """Axis length [m] of side surface that shows as many points as a flat end cap seen at angle
    theta between the viewing ray and the outward axis, cos_view = cos(theta) (> 0: cap faces the
    camera): the cap's projected area pi r^2 cos(theta) over the side's 2 r sin(theta) per metre."""
    if cos_view <= 0:
        return 0.0
    sin_view = max(np.sqrt(max(1.0 - cos_view * cos_view, 0.0)), 0.2)
    return float(np.pi * radius_m / 2.0 * cos_view / sin_view)


def grip_extent(t: np.ndarray, truncated_low: bool = False, truncated_high: bool = False,
                noise_m: float = 0.001, cap_low_m: float = 0.0, cap_high_m: float = 0.0,
                inset_m: float = 0.006, window_m: float = 0.02) -> GripExtent:
    """Both ends of the grip from axis coordinates t (N,) [m] of its points (see ``_end``).

    ``noise_m`` is the points' noise [m]: the anchor sits inset_m + 2.5 noise_m inside each end.
    ``cap_low_m`` / ``cap_high_m`` from :func:`cap_length_m` for each end's cap.
    """
    t = np.asarray(t, dtype=float)
    span = float(np.ptp(t)) if len(t) else 0.0
    inset = min(inset_m + 2.5 * noise_m, 0.3 * span)
    window = min(window_m, 0.3 * span)
    if window <= 0:
        m = float(np.mean(t)) if len(t) else 0.0
        return GripExtent(m, m, 1.0, 1.0, truncated_low, truncated_high)
    high, s_high = _end(t, inset, window, cap_high_m)
    low, s_low = _end(-t, inset, window, cap_low_m)
    return GripExtent(-low, high, s_low, s_high, truncated_low, truncated_high)


def in_plane_axes(points: np.ndarray, plane: Plane) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Principal directions of the points projected onto the plane: major (3,), minor (3,) unit
    vectors in the plane, and extents (2,) [m] (5-95 percentile spans along them)."""
    proj = plane.project(points)
    centred = proj - proj.mean(axis=0)
    _, vecs = np.linalg.eigh(centred.T @ centred)
    major, minor = vecs[:, 2], vecs[:, 1]
    spans = []
    for v in (major, minor):
        s = centred @ v
        lo, hi = np.quantile(s, [0.05, 0.95])
        spans.append(hi - lo)
    return major, minor, np.array(spans) / 0.9


def guess_handle_type(points: np.ndarray, plane: Plane, up: np.ndarray) -> str:
    """Guess lever | knob | pull_bar | push_bar from the cluster's shape on the door plane.

    Round footprint (elongation < 1.7) -> knob; elongated and longer than 0.2 m -> a bar, vertical
    (axis within 45 deg of ``up``) -> pull_bar, else push_bar; otherwise lever.
    """
    major, _, spans = in_plane_axes(points, plane)
    elongation = spans[0] / max(spans[1], 1e-6)
    if elongation < 1.7:
        return "knob"
    if spans[0] > 0.2:
        return "pull_bar" if abs(float(major @ up)) > np.cos(np.deg2rad(45)) else "push_bar"
    return "lever"
