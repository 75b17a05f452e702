"""The ``plane`` stage: the door plane in C, on the a-priori leaf (with a map) or on a ring around
the handle box (without one), then widened to the whole leaf seen (``widen_to_leaf``)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from pipeline.geometry.camera import CameraIntrinsics
from pipeline.geometry.plane import Plane
from pipeline.geometry.se3 import invert
from pipeline.io.door_spec import DoorSpec

from ..config import DetectConfig
from ..context import FrameContext, box_int, deproject_region, oriented_to_camera, strided_points
from .ransac import PlaneFit, fit_plane_ransac

__all__ = ["plane_on_door", "plane_around_box", "widen_to_leaf", "ring_box", "leaf_region_mask", "leaf_mask_of",
           "handle_disc_of"]


def leaf_region_mask(points_C: np.ndarray, ctx: FrameContext, door: DoorSpec, config: DetectConfig,
                     radius_m: float | None = None, inset_m: float | None = None) -> np.ndarray:
    """(N,) bool: points (N, 3) in C within plane_band_m of the a-priori face, ``inset_m``
    (default plane_inset_m) inside the leaf's edges and (given ``radius_m``) within that of the
    mapped handle on the leaf."""
    X_DC = invert(door.X_WD) @ ctx.X_WC
    pts_D = points_C @ X_DC[:3, :3].T + X_DC[:3, 3]
    y_face = (1.0 if ctx.face == "+y" else -1.0) * door.thickness / 2.0
    inset = config.plane_inset_m if inset_m is None else inset_m
    keep = ((np.abs(pts_D[:, 1] - y_face) < config.plane_band_m)
            & (pts_D[:, 0] > inset) & (pts_D[:, 0] < door.width - inset)
            & (pts_D[:, 2] > inset) & (pts_D[:, 2] < door.height - inset))
    if radius_m is not None:
        p_DH = ctx.handle.X_DH[:3, 3]
        keep &= np.hypot(pts_D[:, 0] - p_DH[0], pts_D[:, 2] - p_DH[2]) < radius_m
    return keep



def leaf_mask_of(ctx: FrameContext, door: DoorSpec, config: DetectConfig, inset_m: float | None = None):
    """``on_leaf`` for ``widen_to_leaf`` / ``leaf_normal.leaf_plane``: points_C (N, 3) -> (N,) bool,
    on the a-priori leaf of ``door`` (``leaf_region_mask`` without the handle radius, ``inset_m``
    inside its edges)."""
    def on_leaf(points_C: np.ndarray) -> np.ndarray:
        return leaf_region_mask(points_C, ctx, door, config, inset_m=inset_m)
    return on_leaf


def handle_disc_of(ctx: FrameContext, door: DoorSpec, radius_m: float):
    """``keep_out`` for ``leaf_normal.leaf_plane``: points_C (N, 3) -> (N,) bool, within
    ``radius_m`` of the mapped grasp point along the leaf (its rosette, plate, lock, shadow)."""
    X_DC = invert(door.X_WD) @ ctx.X_WC
    p_DH = ctx.handle.X_DH[:3, 3]

    def keep_out(points_C: np.ndarray) -> np.ndarray:
        pts_D = points_C @ X_DC[:3, :3].T + X_DC[:3, 3]
        return np.hypot(pts_D[:, 0] - p_DH[0], pts_D[:, 2] - p_DH[2]) < radius_m
    return keep_out

def plane_on_door(ctx: FrameContext, depth: np.ndarray, scale: float, intr: CameraIntrinsics, door: DoorSpec,
                   config: DetectConfig, rng: np.random.Generator) -> PlaneFit | str:
    s = config.plane_stride_px
    pts, _ = deproject_region(depth, scale, intr, 0, 0, intr.width, intr.height, s)
    pts = pts[leaf_region_mask(pts, ctx, door, config, config.plane_roi_radius_m)]
    if len(pts) > config.plane_max_points:
        pts = pts[rng.integers(0, len(pts), config.plane_max_points)]
    fit = fit_plane_ransac(pts, config.ransac)
    if fit is None:
        return f"no plane: only {len(pts)} depth points on the a-priori door leaf near the handle"
    plane = oriented_to_camera(fit.plane)
    n_prior_C = (invert(ctx.X_WC) @ door.X_WD)[:3, :3] @ ctx.handle.normal_D
    if float(plane.normal @ n_prior_C) < math.cos(config.plane_max_tilt_rad):
        return (f"no plane: the dominant plane near the mapped handle is tilted "
                f"{math.degrees(math.acos(np.clip(plane.normal @ n_prior_C, -1, 1))):.0f} deg from the door spec")
    return replace(fit, plane=plane)


def ring_box(box: np.ndarray, ring_scale: float) -> np.ndarray:
    """The box (4,) xyxy grown by ring_scale x its longest side (at least 40 px) on every side."""
    grow = ring_scale * max(box[2] - box[0], box[3] - box[1], 40.0)
    return np.array([box[0] - grow, box[1] - grow, box[2] + grow, box[3] + grow])


def plane_around_box(depth: np.ndarray, scale: float, intr: CameraIntrinsics, box: np.ndarray,
                      config: DetectConfig, rng: np.random.Generator) -> PlaneFit | str:
    """Without a door: the dominant plane on a ring around the box (the leaf around the handle)."""
    x0, y0, x1, y1 = box_int(ring_box(box, config.ring_scale), intr.width, intr.height)
    area = max((x1 - x0) * (y1 - y0), 1)
    stride = max(1, int(math.sqrt(area / (4 * config.plane_max_points))))
    pts, uv = deproject_region(depth, scale, intr, x0, y0, x1, y1, stride)
    inside = (uv[:, 0] >= box[0]) & (uv[:, 0] <= box[2]) & (uv[:, 1] >= box[1]) & (uv[:, 1] <= box[3])
    pts = pts[~inside]
    if len(pts) > config.plane_max_points:
        pts = pts[rng.integers(0, len(pts), config.plane_max_points)]
    fit = fit_plane_ransac(pts, config.ransac)
    if fit is None:
        return f"no plane: only {len(pts)} depth points on a ring around the handle box"
    return replace(fit, plane=oriented_to_camera(fit.plane))


def widen_to_leaf(fit: PlaneFit, depth: np.ndarray, scale: float, intr: CameraIntrinsics, box: np.ndarray,
                  config: DetectConfig, on_leaf=None) -> tuple[PlaneFit, int]:
    """The door plane over the widest reliable leaf region: its normal from every depth pixel (at
    ``leaf_stride_px``) in the connected region of the image that lies on the plane around the
    box, weighted by 1/sigma^2 (sigma ~ z^2: near pixels count most); its offset from that region's
    pixels on the ring around the box (a leaf that is not quite flat, or the sensor's ripple,
    does not move the plane under the handle).

    ``fit``: the local plane (C, camera on its positive side); ``box`` (4,) xyxy px;
    ``on_leaf(points_C) -> bool mask``: with a map, the a-priori leaf region. Three rounds of
    (band, connected region, weighted total least squares); the band is max(leaf_band_min_m,
    3 x the local inlier RMS scaled by (z / z_box)^2). Returns (the widened fit, the region's
    pixel count), or (``fit``, 0) when the region is no wider than the local fit or the wide
    normal turns more than ``leaf_max_turn_rad`` from the local one.
    """
    import cv2

    s = max(1, int(config.leaf_stride_px))
    points, z = strided_points(depth, scale, intr, s)
    gh, gw = z.shape
    valid = z > 0
    if on_leaf is not None:
        valid &= on_leaf(points.reshape(-1, 3)).reshape(z.shape)
    ring = ring_box(box, config.ring_scale) / s
    rx0, ry0 = max(0, int(ring[0])), max(0, int(ring[1]))
    rx1, ry1 = min(gw, int(np.ceil(ring[2])) + 1), min(gh, int(np.ceil(ring[3])) + 1)
    cu, cv_ = (box[0] + box[2]) / 2.0, (box[1] + box[3]) / 2.0
    plane = fit.plane
    r_c = np.array([(cu - intr.cx) / intr.fx, (cv_ - intr.cy) / intr.fy, 1.0])
    z_box = -plane.offset / float(r_c @ plane.normal) if abs(r_c @ plane.normal) > 1e-6 else float(np.median(z[valid]))
    sigma = max(fit.rms_m, 1e-4) * (np.where(valid, z, z_box) / max(z_box, 1e-3)) ** 2
    band = np.maximum(config.leaf_band_min_m, 3.0 * sigma)
    weights = 1.0 / sigma ** 2
    region = np.zeros(z.shape, bool)
    n = plane.normal
    # one contiguous plane per coordinate: gathering a region's (N, 3) rows three times cost more
    # than the fits themselves
    xs, ys, zs = (np.ascontiguousarray(points[..., k]) for k in range(3))
    for _ in range(3):
        h = xs * n[0] + ys * n[1] + zs * n[2] + plane.offset
        inband = (valid & (np.abs(h) < band)).astype(np.uint8)
        n_labels, labels = cv2.connectedComponents(inband, connectivity=4)
        if n_labels < 2:
            return fit, 0
        in_ring = labels[ry0:ry1, rx0:rx1]
        counts = np.bincount(in_ring[in_ring > 0], minlength=n_labels)
        if counts.max() == 0:
            return fit, 0
        region = labels == int(np.argmax(counts))
        w = weights[region]
        if len(w) < 10:
            return fit, 0
        q = np.stack([xs[region], ys[region], zs[region]])  # (3, N)
        c = q @ w / w.sum()
        q -= c[:, None]
        _, vecs = np.linalg.eigh((q * w) @ q.T)
        n = vecs[:, 0] if vecs[:, 0] @ fit.plane.normal >= 0 else -vecs[:, 0]
        plane = Plane(n, float(-n @ c))
    n_region = int(region.sum())
    if n_region * s * s <= fit.n_inliers or float(n @ fit.plane.normal) < math.cos(config.leaf_max_turn_rad):
        return fit, 0
    local = region[ry0:ry1, rx0:rx1]
    near = points[ry0:ry1, rx0:rx1][local]
    offset = -float(np.median(near @ n)) if len(near) >= 10 else plane.offset
    return replace(fit, plane=oriented_to_camera(Plane(n, offset)), normal_source="leaf"), n_region
