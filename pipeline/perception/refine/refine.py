"""The ``refine`` stage of the refined method: the grip's shape fit and its ends (docs/perception.md,
"The refined method"), and the contract's orientation of the grip axis."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from pipeline.geometry.camera import CameraIntrinsics, project_points
from pipeline.geometry.plane import Plane
from pipeline.io.door_spec import HandleSpec

from ..config import DetectConfig
from ..context import FrameContext, project_dir
from .grip_ends import RayEndsConfig, ray_grip_ends
from .handle import cap_length_m, fit_cylinder, fit_sphere, grip_extent, in_plane_axes, perp_basis, robust_sigma

__all__ = ["DEFAULT_RADIUS", "grip_direction", "sign_x_axis", "neck_axis_t", "refine_grip"]

DEFAULT_RADIUS = {"lever": 0.010, "knob": 0.030, "pull_bar": 0.013, "push_bar": 0.013}


def grip_direction(points: np.ndarray, plane: Plane, ctx: FrameContext) -> np.ndarray:
    """Initial grip axis in C: the prior's x on the plane when mapped, else the in-plane major axis."""
    if ctx.X_CH_prior is not None:
        d = project_dir(ctx.X_CH_prior[:3, 0], plane.normal)
        if d is not None:
            return d
    major, _, _ = in_plane_axes(points, plane)
    return major


def sign_x_axis(a: np.ndarray, handle_type: str, plane: Plane, ctx: FrameContext,
                 neck_side: float | None) -> np.ndarray:
    """Orient the grip axis per the contract (lever: spindle -> tip; vertical bar: up; horizontal
    bar and knob: D's +x, i.e. the prior's x; without a prior: camera right)."""
    if ctx.X_CH_prior is not None:
        ref = ctx.X_CH_prior[:3, 0]
        if handle_type in ("pull_bar",) and abs(a @ ctx.up_C) > 0.5:
            ref = ctx.up_C
        return a if a @ ref >= 0 else -a
    if handle_type == "lever" and neck_side is not None:
        return a if neck_side < 0 else -a
    if handle_type == "pull_bar" or abs(a @ ctx.up_C) > 0.7:
        return a if a @ ctx.up_C >= 0 else -a
    return a if a[0] >= 0 else -a


def neck_axis_t(neck_points: np.ndarray, plane: Plane, axis_point: np.ndarray, axis: np.ndarray,
                 grip_radius: float) -> float | None:
    """Axis coordinate of a lever's neck (a cylinder along the door normal): circle fit (Kasa,
    then one robust refit) to its points projected on the door plane; None when it is not seen."""
    if len(neck_points) < 15:
        return None
    n = plane.normal
    e1 = axis - (axis @ n) * n
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    q = neck_points - axis_point
    xy = np.stack([q @ e1, q @ e2], axis=1)
    keep = np.ones(len(xy), bool)
    centre = None
    for _ in range(2):
        A = np.c_[2 * xy[keep], np.ones(keep.sum())]
        b = (xy[keep] ** 2).sum(axis=1)
        sol, *_ = np.linalg.lstsq(A, b, rcond=None)
        centre = sol[:2]
        radius = math.sqrt(max(sol[2] + centre @ centre, 0.0))
        res = np.abs(np.linalg.norm(xy - centre, axis=1) - radius)
        keep = res < max(3.0 * robust_sigma(res[keep]), 0.001)
        if keep.sum() < 10:
            return None
    if not 0.3 * grip_radius < radius < 3.0 * grip_radius:
        return None
    return float(centre[0])


def _at_most(points: np.ndarray, config: DetectConfig) -> np.ndarray:
    """points (N, 3), or config.max_fit_points of them drawn at random (seeded) when there are more."""
    if len(points) <= config.max_fit_points:
        return points
    return points[np.random.default_rng(config.seed).integers(0, len(points), config.max_fit_points)]


def _segment_window(point: np.ndarray, a: np.ndarray, t0: float, t1: float, radius: float, intr: CameraIntrinsics,
                    box_i: tuple[int, int, int, int]) -> tuple[int, int, int, int] | None:
    """Pixel window (x0, y0, x1, y1) of the cylinder piece t in [t0, t1] around the axis, inside
    the box; None when it is empty or not in front of the camera."""
    e1, e2 = perp_basis(a)
    corners = (point + np.outer([t0, t1], a)[:, None, :]
               + radius * np.array([e1 + e2, e1 - e2, -e1 + e2, -e1 - e2])[None, :, :]).reshape(-1, 3)
    if np.any(corners[:, 2] <= 0.05):
        return None
    uv, _ = project_points(corners, intr)
    u, v = uv[:, 0], uv[:, 1]
    x0, y0 = max(int(math.floor(u.min())) - 2, box_i[0]), max(int(math.floor(v.min())) - 2, box_i[1])
    x1, y1 = min(int(math.ceil(u.max())) + 3, box_i[2]), min(int(math.ceil(v.max())) + 3, box_i[3])
    return (x0, y0, x1, y1) if x1 - x0 >= 3 and y1 - y0 >= 3 else None


def _ray_extent(ext, depth_window, point: np.ndarray, a: np.ndarray, radius: float, noise_m: float,
                box_i: tuple[int, int, int, int], intr: CameraIntrinsics, config: DetectConfig):
    """ext with each end replaced by the rays' (grip_ends.py) where they decide it, each from the
    depth of the window around its own end (window_m inside to ray_ends_pad_m outside it). An end
    that touched the box or image border counts as a true end again when rays inside the window
    are seen passing beyond it (the grip's pixels merely reach the border's last pixels)."""
    defaults = RayEndsConfig()
    min_beyond = defaults.min_rays
    inside = min(defaults.window_m, 0.5 * (ext.high - ext.low))
    for sign, rough in ((-1.0, ext.low), (1.0, ext.high)):
        t0, t1 = sorted((rough - sign * inside, rough + sign * config.ray_ends_pad_m))
        win = _segment_window(point, a, t0, t1, radius, intr, box_i)
        if win is None:
            continue
        x0, y0, x1, y1 = win
        low, high = ray_grip_ends(depth_window(x0, y0, x1, y1), x0, y0, intr, point, a, radius, noise_m,
                                  ext.low, ext.high)
        if sign < 0 and low is not None and (not ext.truncated_low or low.n_beyond >= min_beyond):
            ext = replace(ext, low=low.t, sigma_low_m=low.sigma_m, truncated_low=False)
        if sign > 0 and high is not None and (not ext.truncated_high or high.n_beyond >= min_beyond):
            ext = replace(ext, high=high.t, sigma_high_m=high.sigma_m, truncated_high=False)
    return ext


def _on_grip(box_points: np.ndarray, fit, plane: Plane, min_height_m: float, t_range: tuple[float, float]) -> np.ndarray:
    """(N,) bool: box points not outside the fitted cylinder, above min_height_m over the plane,
    with axis coordinates in t_range [m]."""
    q = box_points - fit.point
    t_box = q @ fit.axis
    rho = np.linalg.norm(q - np.outer(t_box, fit.axis), axis=1)
    return ((rho < fit.radius + 3.0 * fit.rms_m) & (plane.signed_distance(box_points) > min_height_m)
            & (t_box > t_range[0]) & (t_box < t_range[1]))


def _bridge_range(t_range: tuple[float, float], depth_window, fit, box_i: tuple[int, int, int, int], stride: int,
                  intr: CameraIntrinsics, handle: HandleSpec | None, config: DetectConfig
                  ) -> tuple[tuple[float, float], bool]:
    """The axis range [m] to collect the grip from, widened where the rays through the fitted
    cylinder see it go on beyond the cluster: holes in blobs (chrome) can cut a grip into pieces
    that the clusterer keeps apart. Looks up to the grip's length (else 0.1 m) beyond, over the
    box at its stride; returns (range, widened)."""
    x0, y0, x1, y1 = box_i
    if x1 - x0 < 3 * stride or y1 - y0 < 3 * stride:
        return t_range, False
    z = depth_window(x0, y0, x1, y1)[::stride, ::stride]
    lo, hi = t_range[0] + 0.015, t_range[1] - 0.015
    if not lo < hi:
        return t_range, False
    length = float(handle.length) if handle is not None and handle.length is not None else 0.1
    low, high = ray_grip_ends(z, x0, y0, intr, fit.point, fit.axis, fit.radius, fit.rms_m, lo, hi,
                              reach_m=max(length - (hi - lo), 0.0) + 0.025, stride=stride)
    new_lo = min(t_range[0], low.t - 0.005) if low is not None else t_range[0]
    new_hi = max(t_range[1], high.t + 0.005) if high is not None else t_range[1]
    return (new_lo, new_hi), (new_lo, new_hi) != t_range


def refine_grip(points: np.ndarray, uv: np.ndarray, plane: Plane, handle_type: str, handle: HandleSpec | None,
            ctx: FrameContext, box_i: tuple[int, int, int, int], stride: int, intr: CameraIntrinsics,
            config: DetectConfig, box_points: np.ndarray, box_uv: np.ndarray,
            dense=None, depth_window=None) -> tuple[np.ndarray, np.ndarray, float] | str:
    """Shape fit -> grasp point p_C (3,), grip axis x_C (3,), 1-sigma [m]; or a failure reason.

    points / uv (N, 3) / (N, 2): the handle's cluster; box_points / box_uv: every candidate point
    in the box, from which the grip's ends are re-collected around the fitted axis (a grazing end
    cap is sampled sparsely and may fall out of the cluster); ``dense(x0, y0, x1, y1, stride)``
    re-reads a region's depth (points, uv) finer than the box's stride; ``depth_window(x0, y0, x1,
    y1)`` returns that region's depth (h, w) [m, 0 = none] at full resolution: with it (and
    ``config.ray_ends``) each end not cut by the box is placed by the rays through the fitted
    cylinder (grip_ends.py), which holes in blobs do not move.
    """
    n = plane.normal
    h = plane.signed_distance(points)
    radius_known = handle is not None and handle.radius is not None
    r0 = float(handle.radius) if radius_known else DEFAULT_RADIUS[handle_type]
    top = float(np.quantile(h, 0.97))
    if handle_type == "knob":
        sel = h > top - 1.8 * r0
        P = points[sel]
        if len(P) < config.min_cluster_points:
            return f"no handle points: {len(P)} on the knob after removing its neck"
        P = _at_most(P, config)
        c0 = P.mean(axis=0)
        c0 = c0 + n * ((top - r0) - float(plane.signed_distance(c0[None])[0]))
        fit = fit_sphere(P, c0, r0, fix_radius=radius_known, iterations=config.fit_iterations, huber_k=config.huber_k)
        if not radius_known and fit.inliers.sum() >= config.min_cluster_points:
            fit = fit_sphere(P[fit.inliers], fit.centre, fit.radius, fix_radius=False,
                             iterations=config.fit_iterations, huber_k=config.huber_k)
        x = project_dir(ctx.X_CH_prior[:3, 0], n) if ctx.X_CH_prior is not None else None
        if x is None:
            x = project_dir(np.cross(ctx.up_C, n), n)
            x = x if x is not None else project_dir(np.array([1.0, 0, 0]), n)
            x = x if x[0] >= 0 else -x
        if not np.isfinite(fit.radius) or not 0.005 <= fit.radius <= 0.08:
            return f"no handle points: the sphere fit gave an implausible knob radius {fit.radius * 1e3:.1f} mm"
        return fit.centre, x, float(fit.sigma_centre_m)

    # cylinder handles: keep the grip (drop neck/legs/rosette below it)
    grip = h > top - 1.8 * r0
    P = points[grip]
    if len(P) < config.min_cluster_points:
        return f"no handle points: {len(P)} on the grip after removing its neck"
    a0 = grip_direction(P, plane, ctx)
    c0 = P.mean(axis=0)
    P_fit = _at_most(P, config)
    c0 = c0 + n * ((top - r0) - float(plane.signed_distance(c0[None])[0]))
    fit = fit_cylinder(P_fit, a0, c0, r0, fix_radius=radius_known, iterations=config.fit_iterations,
                       huber_k=config.huber_k)
    keep = fit.inliers
    if keep.sum() >= config.min_cluster_points:
        fit = fit_cylinder(P_fit[keep], fit.axis, fit.point, fit.radius, fix_radius=radius_known,
                           iterations=config.fit_iterations, huber_k=config.huber_k)
    # extents use every grip point not outside the fitted surface: the side and the end caps
    # (cap points lie inside the radius, so they are outliers of the radial fit but not of the ends)
    t_cluster = (P - fit.point) @ fit.axis
    t_range = (float(t_cluster.min()) - 0.015, float(t_cluster.max()) + 0.015)
    if depth_window is not None and config.ray_ends:
        t_range, bridged = _bridge_range(t_range, depth_window, fit, box_i, stride, intr, handle, config)
        if bridged:  # holes split the grip: refit on all of it
            on = _on_grip(box_points, fit, plane, top - 1.8 * r0, t_range)
            if on.sum() >= config.min_cluster_points:
                P = box_points[on]
                fit = fit_cylinder(_at_most(P, config), fit.axis, fit.point, fit.radius, fix_radius=radius_known,
                                   iterations=config.fit_iterations, huber_k=config.huber_k)
                t_cluster = (P - fit.point) @ fit.axis
                t_range = (float(t_cluster.min()) - 0.015, float(t_cluster.max()) + 0.015)
    on_grip = _on_grip(box_points, fit, plane, top - 1.8 * r0, t_range)
    P_in, uv_in = box_points[on_grip], box_uv[on_grip]
    if dense is not None and stride > 1 and len(uv_in) >= config.min_cluster_points:
        # the box was subsampled for speed; the ends want every pixel: re-read the grip's region
        pad = 2 * stride + 2
        u0, v0 = uv_in.min(axis=0) - pad
        u1, v1 = uv_in.max(axis=0) + pad + 1
        gx0, gy0, gx1, gy1 = max(int(u0), box_i[0]), max(int(v0), box_i[1]), min(int(u1), box_i[2]), min(int(v1), box_i[3])
        grip_stride = max(1, int(math.ceil(math.sqrt((gx1 - gx0) * (gy1 - gy0) / config.max_grip_pixels))))
        if grip_stride < stride:
            box_points, box_uv = dense(gx0, gy0, gx1, gy1, grip_stride)
            stride = grip_stride
            on_grip = _on_grip(box_points, fit, plane, top - 1.8 * r0, t_range)
            P_in, uv_in = box_points[on_grip], box_uv[on_grip]
    if len(P_in) < config.min_cluster_points or not np.all(np.isfinite(fit.point)) or not np.isfinite(fit.radius):
        return f"no handle points: the cylinder fit found only {len(P_in)} points on the grip"
    a = fit.axis
    # neck / legs: cluster points under the grip, near the axis line
    below = ~grip
    neck_side = None
    if below.sum() >= 10:
        t_below = (points[below] - fit.point) @ a
        t_grip = (P_in - fit.point) @ a
        neck_side = float(np.median(t_below) - np.median(t_grip))
    a = sign_x_axis(a, handle_type, plane, ctx, neck_side)
    t = (P_in - fit.point) @ a
    # an end that touches the crop/image border is not a true end
    x0, y0, x1, y1 = box_i
    edge = 2 * stride + 1
    at_border = ((uv_in[:, 0] <= max(x0, 0) + edge) | (uv_in[:, 0] >= min(x1, intr.width) - 1 - edge)
                 | (uv_in[:, 1] <= max(y0, 0) + edge) | (uv_in[:, 1] >= min(y1, intr.height) - 1 - edge))
    t_lo, t_hi = np.quantile(t, [0.01, 0.99])
    trunc_lo = bool(np.any(at_border & (t < t_lo + 0.01)))
    trunc_hi = bool(np.any(at_border & (t > t_hi - 0.01)))
    caps = []
    for t_end, outward in ((t_lo, -a), (t_hi, a)):
        p_end = fit.point + t_end * a
        caps.append(cap_length_m(fit.radius, float(-(p_end / np.linalg.norm(p_end)) @ outward)))
    ext = grip_extent(t, trunc_lo, trunc_hi, noise_m=fit.rms_m, cap_low_m=caps[0], cap_high_m=caps[1])
    if depth_window is not None and config.ray_ends and ext.low < ext.high:
        ext = _ray_extent(ext, depth_window, fit.point, a, fit.radius, fit.rms_m, box_i, intr, config)
    length = float(handle.length) if handle is not None and handle.length is not None else None
    if length is not None and ext.truncated_low and ext.truncated_high:
        # both ends cut off by the image: the grip's centre g lies where both seen ends fit inside
        # its length; take the mapped grasp point's place on the axis, limited to that interval
        lo_g, hi_g = ext.high - length / 2.0, ext.low + length / 2.0
        if lo_g > hi_g:
            lo_g = hi_g = (lo_g + hi_g) / 2.0
        t_prior = (float((ctx.X_CH_prior[:3, 3] - fit.point) @ a) if ctx.X_CH_prior is not None
                   else (lo_g + hi_g) / 2.0)
        g = float(np.clip(t_prior, lo_g, hi_g))
        sg = max((hi_g - lo_g) / math.sqrt(12.0), ext.sigma_low_m, ext.sigma_high_m)
    elif handle_type == "lever" and length is not None:
        # contract: the grasp point is half the grip length back from the tip (the tip is sharp;
        # the spindle end hides in the neck)
        if not ext.truncated_high:
            g, sg = ext.high - length / 2.0, ext.sigma_high_m
        else:
            g, sg = ext.low + length / 2.0, ext.sigma_low_m + 0.25 * fit.radius
    elif length is not None and (ext.truncated_low or ext.truncated_high):
        if not ext.truncated_high:
            g, sg = ext.high - length / 2.0, ext.sigma_high_m
        else:
            g, sg = ext.low + length / 2.0, ext.sigma_low_m
    else:
        g, sg = (ext.low + ext.high) / 2.0, 0.5 * math.hypot(ext.sigma_low_m, ext.sigma_high_m)
        if handle_type == "lever":
            # no length: the grip runs from the neck (spindle axis) to the tip; the neck's axis
            # is found by a circle fit to its points seen on the door plane, else the grip's end
            t_neck = neck_axis_t(points[below], plane, fit.point, a, fit.radius)
            if t_neck is not None and ext.low - 2 * fit.radius < t_neck < ext.low + 3 * fit.radius:
                g, sg = (t_neck + ext.high) / 2.0, math.hypot(ext.sigma_high_m / 2.0, 0.25 * fit.radius)
            else:
                sg = math.hypot(sg, 0.5 * fit.radius)
    p = fit.point + g * a
    return p, a, float(math.hypot(fit.sigma_centre_m, sg))
