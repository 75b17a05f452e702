"""Flush handles: the grasp point on the door plane when nothing in the handle box stands off it.

A recessed pull or a cabinet swing handle lying in the leaf has no depth points in front of the
door plane, so the protruding-handle path (off-plane points, clustering, shape fit) has nothing
to work on. What a depth camera does see is the recess: every pixel seen through the opening lies
behind the plane. So, in the box:

1. the height of each pixel over the fitted plane, averaged over a ``flush_smooth_px`` window
   (depth noise averages down; the recess, wider than the window, does not);
2. window means more than ``max(flush_min_depth_m, 3 sigma)`` behind the plane seed the recess
   and it spreads over those 1.5 sigma behind (sigma: the noise of a window mean, measured on the
   means above the plane), holes amid it included; of its 4-connected blobs not reaching the box's
   edge (an opening is enclosed by the leaf; beyond the leaf's edge lies the frame or the wall) the
   one with the most depression (and, with a map, nearest the mapped grasp point) is the opening;
3. that blob's pixel rays meet the plane inside the opening; the opening's centre is the midpoint
   of their extents along the blob's principal axes on the plane (the contract's grasp point),
   its long axis H's +x.

With no recess seen (a swing handle flush in a flat leaf, or a recess that is all holes) the
grasp point is the mapped one projected onto the plane (with a map), else the box's centre ray
on the plane, and ``sigma_m`` is the spread that leaves (the prior's uncertainty, or a uniform
position over the box). Every result says which in ``note``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.geometry.camera import CameraIntrinsics
from pipeline.geometry.plane import Plane

from ..config import DetectConfig
from ..context import project_dir

__all__ = ["FlushEstimate", "estimate_flush"]


@dataclass(frozen=True)
class FlushEstimate:
    """p_C (3,) grasp point on the plane [m]; x_C (3,) H's +x in C; sigma_m 1-sigma position error
    [m]; n_points: recess pixels used (0 without a recess); uv (N, 2) int32 those pixels; note:
    how the point was found (for ``reason``)."""

    p_C: np.ndarray
    x_C: np.ndarray
    sigma_m: float
    n_points: int
    uv: np.ndarray
    note: str


def _rays(u: np.ndarray, v: np.ndarray, intr: CameraIntrinsics) -> np.ndarray:
    return np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u, dtype=float)], axis=-1)


def _on_plane(rays: np.ndarray, plane: Plane) -> np.ndarray:
    """Where rays (N, 3) from the camera centre meet the plane (N, 3) [m]."""
    denom = rays @ plane.normal
    return rays * (-plane.offset / np.where(np.abs(denom) > 1e-9, denom, 1e-9))[:, None]


def _orient_x(axis: np.ndarray | None, plane: Plane, up_C: np.ndarray, x_prior_C: np.ndarray | None) -> np.ndarray:
    """H's +x on the plane: the opening's long axis (or the prior's x, or up) signed per the contract
    (upward if within 45 deg of vertical, else the prior's x, without one the camera's right)."""
    n = plane.normal
    if axis is None:
        axis = project_dir(x_prior_C, n) if x_prior_C is not None else None
    if axis is None:
        axis = project_dir(up_C, n)
    if axis is None:
        axis = project_dir(np.array([1.0, 0.0, 0.0]), n)
    if abs(float(axis @ up_C)) > math.cos(math.radians(45.0)):
        return axis if axis @ up_C >= 0 else -axis
    ref = x_prior_C if x_prior_C is not None else np.array([1.0, 0.0, 0.0])
    return axis if axis @ ref >= 0 else -axis


def estimate_flush(depth: np.ndarray, depth_scale: float, intr: CameraIntrinsics, box_i: tuple[int, int, int, int],
                   plane: Plane, plane_rms_m: float, up_C: np.ndarray, p_prior_C: np.ndarray | None,
                   x_prior_C: np.ndarray | None, config: DetectConfig) -> FlushEstimate:
    """The flush handle's grasp frame in C from the depth (H, W) in ``depth_scale`` units inside
    ``box_i`` (x0, y0, x1, y1) [px] and the door plane (camera on its positive side)."""
    import cv2

    x0, y0, x1, y1 = box_i
    stride = max(1, int(math.ceil(math.sqrt(max((x1 - x0) * (y1 - y0), 1) / config.max_box_pixels))))
    crop = depth[y0:y1:stride, x0:x1:stride].astype(np.float64) * depth_scale
    vv, uu = np.mgrid[y0:y1:stride, x0:x1:stride].astype(np.float64)
    rays = _rays(uu, vv, intr)
    valid = crop > 0
    height = np.where(valid, crop * (rays @ plane.normal) + plane.offset, 0.0)
    k = max(1, int(round(config.flush_smooth_px / stride)))
    num = cv2.blur(height.astype(np.float32), (k, k), borderType=cv2.BORDER_REPLICATE)
    den = cv2.blur(valid.astype(np.float32), (k, k), borderType=cv2.BORDER_REPLICATE)
    smooth = np.where(den > 0.15, num / np.maximum(den, 1e-6), 0.0)
    # noise of a window mean, measured: the recess only lowers heights, so the window means above
    # the plane are noise (a half-normal's median is 0.674 sigma; the median shrugs off a casing
    # edge standing proud in the box); never below the plane fit's inlier RMS over the window
    above = smooth[(den > 0.3) & (smooth > 0) & (smooth < 3.0 * max(plane_rms_m, 1e-4))]
    sigma_h = max(float(np.median(above)) / 0.674 if len(above) > 20 else 0.0, plane_rms_m / max(k, 1))
    # hysteresis: a recess holds window means 3 sigma below the plane and spreads over those 1.5
    # sigma below that touch them
    threshold = max(config.flush_min_depth_m, 1.5 * sigma_h)
    seed = (den > 0.15) & (smooth < -max(config.flush_min_depth_m, 3.0 * sigma_h)) & (smooth > -config.flush_max_depth_m)
    recess = (den > 0.15) & (smooth < -threshold) & (smooth > -config.flush_max_depth_m)
    # holes (no depth: chrome, the recess's own occlusion) amid recess pixels are recess too
    k2 = 4 * k + 1
    near_recess = cv2.blur(recess.astype(np.float32), (k2, k2), borderType=cv2.BORDER_REPLICATE)
    recess |= ~valid & (near_recess > 0.1)
    n_labels, labels, stats, _ = cv2.connectedComponentsWithStats(recess.astype(np.uint8), connectivity=4)
    has_seed = np.bincount(labels[seed], minlength=n_labels) > 0
    pixel_m = float(np.median(crop[valid])) / intr.fx if np.any(valid) else 0.001
    if n_labels > 1:
        # the opening: the blob with the most depression below the threshold (a recess is deep all
        # over, a noise blob barely below it), weighted by its distance to the mapped grasp point
        flat = labels.reshape(-1)
        inside = flat > 0
        mass = np.bincount(flat[inside], weights=(-smooth.reshape(-1)[inside] - threshold), minlength=n_labels)
        # an opening is enclosed by the leaf: a blob reaching the box's edge is what lies beyond
        # the leaf's edge (the gap, the frame, the wall behind), or a recess the box cuts
        left, top = stats[1:, cv2.CC_STAT_LEFT], stats[1:, cv2.CC_STAT_TOP]
        right, bottom = left + stats[1:, cv2.CC_STAT_WIDTH], top + stats[1:, cv2.CC_STAT_HEIGHT]
        enclosed = (left > 0) & (top > 0) & (right < labels.shape[1]) & (bottom < labels.shape[0])
        score = np.where(has_seed[1:] & enclosed, mass[1:], 0.0)
        if p_prior_C is not None:
            centres = np.stack([np.bincount(flat[inside], weights=g.reshape(-1)[inside], minlength=n_labels)[1:]
                                for g in (uu, vv)], axis=1) / np.maximum(stats[1:, cv2.CC_STAT_AREA], 1)[:, None]
            on = _on_plane(_rays(centres[:, 0], centres[:, 1], intr), plane)
            d = np.linalg.norm(on - np.asarray(p_prior_C, dtype=float), axis=1)
            score *= np.exp(-0.5 * (d / max(config.prior_uncertainty_m, 1e-3)) ** 2)
        best = 1 + int(np.argmax(score))
        blob = labels == best
        if score[best - 1] > 0 and int(blob.sum()) * stride * stride >= config.min_cluster_points:
            on = _on_plane(rays[blob], plane)
            centre = on.mean(axis=0)
            q = on - centre
            _, vecs = np.linalg.eigh(q.T @ q)
            major, minor = vecs[:, 2], vecs[:, 1]
            a, b = q @ major, q @ minor
            spans = (float(a.max() - a.min()), float(b.max() - b.min()))
            p = centre + 0.5 * (a.max() + a.min()) * major + 0.5 * (b.max() + b.min()) * minor
            # each edge is known to about a window / stride step plus the threshold's reach on a
            # wall seen at an angle (the wall band shallower than the threshold is not counted)
            tilt = abs(float(plane.normal @ (p / np.linalg.norm(p))))
            edge = math.hypot(0.5 * max(k, 1) * stride * pixel_m, threshold * math.tan(math.acos(min(tilt, 1.0))))
            sigma = math.sqrt(0.5) * edge
            axis = major if spans[0] > 1.2 * spans[1] else None
            uv = np.stack([uu[blob], vv[blob]], axis=1).astype(np.int32)
            note = (f"flush: no points {config.min_height_m * 1e3:.0f}-{config.max_height_m * 1e3:.0f} mm in front of "
                    f"the door plane in the box; grasp point = the centre of the recess seen behind it "
                    f"({spans[0] * 1e3:.0f} x {spans[1] * 1e3:.0f} mm, {len(uv)} px)")
            return FlushEstimate(p, _orient_x(axis, plane, up_C, x_prior_C), float(sigma), int(len(uv)), uv, note)
    if p_prior_C is not None:
        p = plane.project(np.asarray(p_prior_C, dtype=float)[None])[0]
        note = ("flush: no points standing off the door plane and no recess in the box; grasp point = the "
                "mapped one on the fitted plane")
        sigma = config.prior_uncertainty_m / math.sqrt(3.0)
    else:
        cu, cv = (x0 + x1 - 1) / 2.0, (y0 + y1 - 1) / 2.0
        p = _on_plane(_rays(np.array([cu]), np.array([cv]), intr), plane)[0]
        # a position uniform over the box: its sides in metres / sqrt(12), both axes
        size_m = float(p[2]) / intr.fx * math.hypot(x1 - x0, y1 - y0)
        sigma = size_m / math.sqrt(12.0)
        note = ("flush: no points standing off the door plane and no recess in the box; grasp point = the box's "
                "centre on the fitted plane")
    return FlushEstimate(p, _orient_x(None, plane, up_C, x_prior_C), float(sigma), 0, np.zeros((0, 2), np.int32), note)
