"""``detect_handle``: find the door handle's grasp frame in an RGB-D capture.

Stages (``timing_ms`` keys, summed over the frames used): ``select`` frame selection;
``plane`` RANSAC door plane in C; ``box`` detector box; ``points`` off-plane points in the
widened box; ``cluster``; ``refine`` the centroid (paper) or shape fit (refined); ``fuse`` the
frames in W; ``total``.

With a door spec the plane is fitted on the a-priori leaf around the mapped handle, the face seen
follows from the camera's side of the door, and the handle's type and dims come from the spec.
Without one (``door=None``) a detector must be given: its best handle box is used, the plane is
fitted on a ring around the box and the type is guessed from the cluster's shape. Captures
without X_WC are taken as W = C.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from time import perf_counter

import numpy as np

from pipeline.geometry.camera import CameraIntrinsics
from pipeline.geometry.plane import Plane
from pipeline.geometry.se3 import invert
from pipeline.io.capture import Capture
from pipeline.io.door_spec import DoorSpec, HandleSpec

from .clustering import CLUSTERERS, ClusterConfig, cluster_points
from .detectors.base import Detection, HandleDetector, widen_box
from .detectors.prior import PriorHandleDetector
from .estimate import CLUSTER_UV_MAX, HandleEstimate
from .frames import FrameSelectConfig, select_frames
from .fuse import FrameEstimate, fuse_estimates
from .handle import cap_length_m, fit_cylinder, fit_sphere, grip_extent, guess_handle_type, in_plane_axes, robust_sigma
from .ransac import PlaneFit, RansacConfig, fit_plane_ransac

__all__ = ["DetectConfig", "detect_handle", "METHODS", "STAGES"]

METHODS = ("refined", "paper")
STAGES = ("select", "plane", "box", "points", "cluster", "refine", "fuse", "total")
_DEFAULT_RADIUS = {"lever": 0.010, "knob": 0.030, "pull_bar": 0.013, "push_bar": 0.013}


@dataclass(frozen=True)
class DetectConfig:
    """Settings of ``detect_handle`` (lengths in metres, pixels in px).

    method: "refined" (shape fit, default) or "paper" (largest-cluster centroid).
    clusterer: "dbscan" | "kmeans" | "optics" | "em".
    box_margin_px: the paper's fixed widening of the detector box [px].
    learned_box_margin_frac: a learned detector's box is also widened by this fraction of its
        width / height on each side [1] (its boxes are loosely fitted: a box that cuts a lever or
        bar short moves the grip-end estimate); the widened box is then treated as loose, like
        the prior box, so a frame edge running across it is discounted.
    prior_uncertainty_m: how far the mapped handle may be off; inflates the prior box [m].
    plane_stride_px: pixel stride of the depth used for the plane fit [px].
    plane_max_points: RANSAC input is subsampled to at most this many points.
    plane_roi_radius_m: with a door, plane points lie within this radius of the prior handle on
        the leaf [m]; plane_band_m: and within this distance of the prior leaf plane [m];
        plane_inset_m: and this far inside the prior leaf's edges [m].
    plane_max_tilt_rad: a fitted plane tilted more than this from the prior face is rejected.
    ring_scale: without a door, the plane ring reaches this many box sizes beyond the box.
    ransac_threshold_m / ransac_hypotheses / ransac_backend: RANSAC settings.
    min_height_m / max_height_m: candidate handle points lie this far off the plane on the camera
        side [m] (closer ones are the door and its rosette).
    max_box_pixels: the box is subsampled with an integer stride to at most this many pixels;
    max_grip_pixels: the fitted grip's own region is then re-read at (up to) full resolution.
    voxel_m / dbscan_eps_m / dbscan_min_samples / n_clusters: clustering (see ClusterConfig).
    min_cluster_points: fewer handle points than this means "no handle points".
    fit_iterations / huber_k: robust shape fit settings (Gauss-Newton steps, Huber threshold in
        robust sigmas); max_fit_points: the shape is fitted to at most this many (random) points,
        the grip's ends are then measured on all of them.
    sigma_floor_m: model error no fit can see (sensor bias, handle shape off the nominal) [m],
        added in quadrature to sigma_p_m.
    frames: frame selection thresholds.
    seed: RANSAC / clusterer seed.
    """

    method: str = "refined"
    clusterer: str = "dbscan"
    box_margin_px: float = 5.0
    learned_box_margin_frac: float = 0.2
    prior_uncertainty_m: float = 0.04
    plane_stride_px: int = 8
    plane_max_points: int = 3000
    plane_roi_radius_m: float = 0.45
    plane_band_m: float = 0.10
    plane_inset_m: float = 0.03
    plane_max_tilt_rad: float = 0.5
    ring_scale: float = 1.0
    ransac_threshold_m: float = 0.01
    ransac_hypotheses: int = 96
    ransac_backend: str = "numpy"
    min_height_m: float = 0.012
    max_height_m: float = 0.15
    max_box_pixels: int = 25000
    max_grip_pixels: int = 60000
    voxel_m: float = 0.004
    dbscan_eps_m: float = 0.010
    dbscan_min_samples: int = 3
    n_clusters: int = 2
    min_cluster_points: int = 30
    fit_iterations: int = 12
    max_fit_points: int = 1000
    huber_k: float = 1.5
    sigma_floor_m: float = 0.00015
    frames: FrameSelectConfig = field(default_factory=FrameSelectConfig)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method: must be one of {METHODS}, got {self.method!r}")
        if self.clusterer not in CLUSTERERS:
            raise ValueError(f"clusterer: must be one of {CLUSTERERS}, got {self.clusterer!r}")
        if self.ransac_backend not in ("numpy", "open3d"):
            raise ValueError(f"ransac_backend: must be 'numpy' or 'open3d', got {self.ransac_backend!r}")
        if self.box_margin_px < 0:
            raise ValueError(f"box_margin_px: must be >= 0 px, got {self.box_margin_px}")
        if not 0.0 <= self.learned_box_margin_frac <= 2.0:
            raise ValueError(f"learned_box_margin_frac: must be in [0, 2], got {self.learned_box_margin_frac}")
        if not 0 <= self.min_height_m < self.max_height_m:
            raise ValueError("min_height_m / max_height_m: need 0 <= min < max [m]")
        if self.plane_stride_px < 1 or self.max_box_pixels < 100:
            raise ValueError("plane_stride_px >= 1 and max_box_pixels >= 100 required")

    @property
    def ransac(self) -> RansacConfig:
        return RansacConfig(distance_threshold_m=self.ransac_threshold_m, n_hypotheses=self.ransac_hypotheses,
                            backend=self.ransac_backend, seed=self.seed)

    @property
    def clustering(self) -> ClusterConfig:
        return ClusterConfig(method=self.clusterer, voxel_m=self.voxel_m, dbscan_eps_m=self.dbscan_eps_m,
                             dbscan_min_samples=self.dbscan_min_samples, n_clusters=self.n_clusters, seed=self.seed)


# ----------------------------------------------------------------------------------------------
# helpers


def _deproject_region(depth: np.ndarray, depth_scale: float, intr: CameraIntrinsics, x0: int, y0: int,
                      x1: int, y1: int, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Valid pixels of depth[y0:y1:stride, x0:x1:stride] -> points_C (N, 3) and pixels uv (N, 2)."""
    crop = depth[y0:y1:stride, x0:x1:stride]
    rr, cc = np.nonzero(crop)
    z = crop[rr, cc].astype(np.float64) * depth_scale
    u = x0 + cc * stride
    v = y0 + rr * stride
    pts = np.empty((len(z), 3))
    pts[:, 0] = (u - intr.cx) * (z / intr.fx)
    pts[:, 1] = (v - intr.cy) * (z / intr.fy)
    pts[:, 2] = z
    return pts, np.stack([u, v], axis=1)


def _subsample_uv(uv: np.ndarray, max_points: int = CLUSTER_UV_MAX) -> np.ndarray:
    """uv (N, 2) -> (<= max_points, 2) int32, every k-th pixel (keeps the cluster's spatial spread)."""
    step = max(1, -(-len(uv) // max_points))
    return np.ascontiguousarray(uv[::step], dtype=np.int32)


def _oriented_to_camera(plane: Plane) -> Plane:
    """The camera (origin of C) is on the positive side: n . 0 + d > 0."""
    return plane if plane.offset > 0 else Plane(-plane.normal, -plane.offset)


def _box_int(box: np.ndarray, width: int, height: int) -> tuple[int, int, int, int]:
    x0, y0, x1, y1 = box
    return (max(0, int(math.floor(x0))), max(0, int(math.floor(y0))), min(width, int(math.ceil(x1))),
            min(height, int(math.ceil(y1))))


def _box_iou(a: np.ndarray, b: np.ndarray) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def _project_dir(v: np.ndarray, n: np.ndarray) -> np.ndarray | None:
    w = v - (v @ n) * n
    norm = np.linalg.norm(w)
    return None if norm < 1e-6 else w / norm


@dataclass
class _FrameContext:
    """Per-frame working state (mutable on purpose: filled stage by stage)."""

    index: int
    X_WC: np.ndarray
    up_C: np.ndarray
    face: str | None = None
    handle: HandleSpec | None = None
    X_CH_prior: np.ndarray | None = None
    prior_box: np.ndarray | None = None
    note: str = ""
    detector_name: str = "prior"


@dataclass(frozen=True)
class _FrameResult:
    estimate: FrameEstimate
    handle_type: str
    detector_name: str
    note: str
    cluster_uv: np.ndarray  # (N, 2) int32 [u, v] of the chosen cluster, <= CLUSTER_UV_MAX


# ----------------------------------------------------------------------------------------------
# stages


def _plane_on_door(ctx: _FrameContext, depth: np.ndarray, scale: float, intr: CameraIntrinsics, door: DoorSpec,
                   config: DetectConfig, rng: np.random.Generator) -> PlaneFit | str:
    s = config.plane_stride_px
    pts, _ = _deproject_region(depth, scale, intr, 0, 0, intr.width, intr.height, s)
    X_DC = invert(door.X_WD) @ ctx.X_WC
    pts_D = pts @ X_DC[:3, :3].T + X_DC[:3, 3]
    y_face = (1.0 if ctx.face == "+y" else -1.0) * door.thickness / 2.0
    p_DH = ctx.handle.X_DH[:3, 3]
    inset = config.plane_inset_m
    keep = ((np.abs(pts_D[:, 1] - y_face) < config.plane_band_m)
            & (pts_D[:, 0] > inset) & (pts_D[:, 0] < door.width - inset)
            & (pts_D[:, 2] > inset) & (pts_D[:, 2] < door.height - inset)
            & (np.hypot(pts_D[:, 0] - p_DH[0], pts_D[:, 2] - p_DH[2]) < config.plane_roi_radius_m))
    pts = pts[keep]
    if len(pts) > config.plane_max_points:
        pts = pts[rng.integers(0, len(pts), config.plane_max_points)]
    fit = fit_plane_ransac(pts, config.ransac)
    if fit is None:
        return f"no plane: only {len(pts)} depth points on the a-priori door leaf near the handle"
    plane = _oriented_to_camera(fit.plane)
    n_prior_C = (invert(ctx.X_WC) @ door.X_WD)[:3, :3] @ ctx.handle.normal_D
    if float(plane.normal @ n_prior_C) < math.cos(config.plane_max_tilt_rad):
        return (f"no plane: the dominant plane near the mapped handle is tilted "
                f"{math.degrees(math.acos(np.clip(plane.normal @ n_prior_C, -1, 1))):.0f} deg from the door spec")
    return replace(fit, plane=plane)


def _plane_around_box(depth: np.ndarray, scale: float, intr: CameraIntrinsics, box: np.ndarray,
                      config: DetectConfig, rng: np.random.Generator) -> PlaneFit | str:
    """Without a door: the dominant plane on a ring around the box (the leaf around the handle)."""
    bw, bh = box[2] - box[0], box[3] - box[1]
    grow = config.ring_scale * max(bw, bh, 40.0)
    outer = np.array([box[0] - grow, box[1] - grow, box[2] + grow, box[3] + grow])
    x0, y0, x1, y1 = _box_int(outer, intr.width, intr.height)
    area = max((x1 - x0) * (y1 - y0), 1)
    stride = max(1, int(math.sqrt(area / (4 * config.plane_max_points))))
    pts, uv = _deproject_region(depth, scale, intr, x0, y0, x1, y1, stride)
    inside = (uv[:, 0] >= box[0]) & (uv[:, 0] <= box[2]) & (uv[:, 1] >= box[1]) & (uv[:, 1] <= box[3])
    pts = pts[~inside]
    if len(pts) > config.plane_max_points:
        pts = pts[rng.integers(0, len(pts), config.plane_max_points)]
    fit = fit_plane_ransac(pts, config.ransac)
    if fit is None:
        return f"no plane: only {len(pts)} depth points on a ring around the handle box"
    return replace(fit, plane=_oriented_to_camera(fit.plane))


def _choose_detection(dets: list[Detection], prior_box: np.ndarray | None, plane: Plane | None,
                      depth: np.ndarray, scale: float, intr: CameraIntrinsics) -> Detection | None:
    """Best handle box: agrees with the projected prior (when there is one) and lies on the door
    plane (most of its depth within [-3 cm, +20 cm] of it, when the plane is known)."""
    best, best_score = None, -1.0
    for det in dets:
        if det.class_name != "handle":
            continue
        box = np.asarray(det.box_xyxy, dtype=float)
        score = float(det.score)
        if prior_box is not None:
            cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
            centre_in = prior_box[0] <= cx <= prior_box[2] and prior_box[1] <= cy <= prior_box[3]
            iou = _box_iou(box, prior_box)
            if not centre_in and iou < 0.1:
                continue
            score *= 0.5 + iou + (0.5 if centre_in else 0.0)
        if plane is not None:
            x0, y0, x1, y1 = _box_int(box, intr.width, intr.height)
            stride = max(1, int(math.sqrt(max((x1 - x0) * (y1 - y0), 1) / 2000)))
            pts, _ = _deproject_region(depth, scale, intr, x0, y0, x1, y1, stride)
            if len(pts) == 0:
                continue
            h = plane.signed_distance(pts)
            if np.mean((h > -0.03) & (h < 0.20)) < 0.5:
                continue
        if score > best_score:
            best, best_score = det, score
    return best


def _choose_cluster(points: np.ndarray, uv: np.ndarray, labels: np.ndarray, largest: int,
                    box_i: tuple[int, int, int, int], stride: int, p_prior_C: np.ndarray | None,
                    config: DetectConfig, loose_box: bool) -> np.ndarray:
    """The handle's cluster (N,) bool.

    ``paper``: the largest cluster, as published. ``refined``: the largest after discounting
    clusters that run across a loose (prior) box (touch two opposite sides: a door frame, jamb or
    wall edge, which the generous prior box often holds beside a handle near the latch edge; a
    detector's tight box is touched by the handle itself, so not there) and, with a map,
    clusters far from the mapped grasp point (Gaussian weight, sigma = prior_uncertainty_m).
    """
    if config.method == "paper" or largest < 0:
        return labels == largest
    x0, y0, x1, y1 = box_i
    edge = 2 * stride + 2
    ids, sizes = np.unique(labels[labels >= 0], return_counts=True)
    best, best_score = largest, -1.0
    for cid, size in zip(ids, sizes):
        if size < config.min_cluster_points:
            continue
        m = labels == cid
        u, v = uv[m, 0], uv[m, 1]
        touch = [int(np.sum(u <= x0 + edge)) >= 3, int(np.sum(u >= x1 - 1 - edge)) >= 3,
                 int(np.sum(v <= y0 + edge)) >= 3, int(np.sum(v >= y1 - 1 - edge)) >= 3]
        score = float(size)
        if loose_box and ((touch[0] and touch[1]) or (touch[2] and touch[3])):
            score *= 0.02
        if p_prior_C is not None:
            d = float(np.linalg.norm(points[m].mean(axis=0) - p_prior_C))
            score *= math.exp(-0.5 * (d / max(config.prior_uncertainty_m, 1e-3)) ** 2)
        if score > best_score:
            best, best_score = int(cid), score
    return labels == best


def _grip_direction(points: np.ndarray, plane: Plane, ctx: _FrameContext) -> np.ndarray:
    """Initial grip axis in C: the prior's x on the plane when mapped, else the in-plane major axis."""
    if ctx.X_CH_prior is not None:
        d = _project_dir(ctx.X_CH_prior[:3, 0], plane.normal)
        if d is not None:
            return d
    major, _, _ = in_plane_axes(points, plane)
    return major


def _sign_x_axis(a: np.ndarray, handle_type: str, plane: Plane, ctx: _FrameContext,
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


def _neck_axis_t(neck_points: np.ndarray, plane: Plane, axis_point: np.ndarray, axis: np.ndarray,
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


def _refine(points: np.ndarray, uv: np.ndarray, plane: Plane, handle_type: str, handle: HandleSpec | None,
            ctx: _FrameContext, box_i: tuple[int, int, int, int], stride: int, intr: CameraIntrinsics,
            config: DetectConfig, box_points: np.ndarray, box_uv: np.ndarray,
            dense=None) -> tuple[np.ndarray, np.ndarray, float] | str:
    """Shape fit -> grasp point p_C (3,), grip axis x_C (3,), 1-sigma [m]; or a failure reason.

    points / uv (N, 3) / (N, 2): the handle's cluster; box_points / box_uv: every candidate point
    in the box, from which the grip's ends are re-collected around the fitted axis (a grazing end
    cap is sampled sparsely and may fall out of the cluster); ``dense(x0, y0, x1, y1, stride)``
    re-reads a region's depth (points, uv) finer than the box's stride.
    """
    n = plane.normal
    h = plane.signed_distance(points)
    radius_known = handle is not None and handle.radius is not None
    r0 = float(handle.radius) if radius_known else _DEFAULT_RADIUS[handle_type]
    top = float(np.quantile(h, 0.97))
    if handle_type == "knob":
        sel = h > top - 1.8 * r0
        P = points[sel]
        if len(P) < config.min_cluster_points:
            return f"no handle points: {len(P)} on the knob after removing its neck"
        if len(P) > config.max_fit_points:
            P = P[np.random.default_rng(config.seed).integers(0, len(P), config.max_fit_points)]
        c0 = P.mean(axis=0)
        c0 = c0 + n * ((top - r0) - float(plane.signed_distance(c0[None])[0]))
        fit = fit_sphere(P, c0, r0, fix_radius=radius_known, iterations=config.fit_iterations, huber_k=config.huber_k)
        if not radius_known and fit.inliers.sum() >= config.min_cluster_points:
            fit = fit_sphere(P[fit.inliers], fit.centre, fit.radius, fix_radius=False,
                             iterations=config.fit_iterations, huber_k=config.huber_k)
        x = _project_dir(ctx.X_CH_prior[:3, 0], n) if ctx.X_CH_prior is not None else None
        if x is None:
            x = _project_dir(np.cross(ctx.up_C, n), n)
            x = x if x is not None else _project_dir(np.array([1.0, 0, 0]), n)
            x = x if x[0] >= 0 else -x
        if not np.isfinite(fit.radius) or not 0.005 <= fit.radius <= 0.08:
            return f"no handle points: the sphere fit gave an implausible knob radius {fit.radius * 1e3:.1f} mm"
        return fit.centre, x, float(fit.sigma_centre_m)

    # cylinder handles: keep the grip (drop neck/legs/rosette below it)
    grip = h > top - 1.8 * r0
    P = points[grip]
    if len(P) < config.min_cluster_points:
        return f"no handle points: {len(P)} on the grip after removing its neck"
    a0 = _grip_direction(P, plane, ctx)
    c0 = P.mean(axis=0)
    P_fit = P if len(P) <= config.max_fit_points else P[np.random.default_rng(config.seed).integers(0, len(P), config.max_fit_points)]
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
    q = box_points - fit.point
    t_box = q @ fit.axis
    rho = np.linalg.norm(q - np.outer(t_box, fit.axis), axis=1)
    on_grip = ((rho < fit.radius + 3.0 * fit.rms_m) & (plane.signed_distance(box_points) > top - 1.8 * r0)
               & (t_box > t_cluster.min() - 0.015) & (t_box < t_cluster.max() + 0.015))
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
            q = box_points - fit.point
            t_box = q @ fit.axis
            rho = np.linalg.norm(q - np.outer(t_box, fit.axis), axis=1)
            on_grip = ((rho < fit.radius + 3.0 * fit.rms_m) & (plane.signed_distance(box_points) > top - 1.8 * r0)
                       & (t_box > t_cluster.min() - 0.015) & (t_box < t_cluster.max() + 0.015))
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
    a = _sign_x_axis(a, handle_type, plane, ctx, neck_side)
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
            t_neck = _neck_axis_t(points[below], plane, fit.point, a, fit.radius)
            if t_neck is not None and ext.low - 2 * fit.radius < t_neck < ext.low + 3 * fit.radius:
                g, sg = (t_neck + ext.high) / 2.0, math.hypot(ext.sigma_high_m / 2.0, 0.25 * fit.radius)
            else:
                sg = math.hypot(sg, 0.5 * fit.radius)
    p = fit.point + g * a
    return p, a, float(math.hypot(fit.sigma_centre_m, sg))


def _detect_frame(capture: Capture, i: int, door: DoorSpec | None, detector: HandleDetector | None,
                  config: DetectConfig, intr: CameraIntrinsics, timing: dict[str, float]) -> _FrameResult | str:
    X_WC = capture.camera_pose(i)
    up_W = np.array([0.0, 0.0, 1.0])
    up_C = X_WC[:3, :3].T @ up_W if capture.X_WC is not None else np.array([0.0, -1.0, 0.0])
    ctx = _FrameContext(index=i, X_WC=X_WC, up_C=up_C)
    depth = capture.depth[i]
    scale = capture.depth_scale
    rng = np.random.default_rng(config.seed + i)
    use_prior_box = detector is None or isinstance(detector, PriorHandleDetector)

    plane_fit: PlaneFit | None = None
    t0 = perf_counter()
    if door is not None:
        X_DC = invert(door.X_WD) @ X_WC
        ctx.face = "+y" if X_DC[1, 3] >= 0 else "-y"
        ctx.handle = door.handle_on(ctx.face)
        if ctx.handle is None:
            return f"no handle: door {door.name!r} has no handle on the face seen ({ctx.face})"
        ctx.X_CH_prior = invert(X_WC) @ door.X_WD @ ctx.handle.X_DH
        result = _plane_on_door(ctx, depth, scale, intr, door, config, rng)
        if isinstance(result, str):
            return result
        plane_fit = result
    timing["plane"] += (perf_counter() - t0) * 1e3

    # ---- box
    t0 = perf_counter()
    if door is not None:
        ctx.prior_box = PriorHandleDetector(door, ctx.face, intr, X_WC, config.prior_uncertainty_m).project_box()
    if use_prior_box:
        if ctx.prior_box is None:
            return "no handle: the mapped handle projects outside the image"
        box = ctx.prior_box
        ctx.detector_name = "prior"
    else:
        dets = list(detector.detect(capture.color[i]))
        det = _choose_detection(dets, ctx.prior_box, plane_fit.plane if plane_fit else None, depth, scale, intr)
        name = getattr(detector, "name", type(detector).__name__)
        if det is not None:
            box = np.asarray(det.box_xyxy, dtype=float)
            if config.learned_box_margin_frac > 0:
                pad = config.learned_box_margin_frac * np.array([box[2] - box[0], box[3] - box[1]])
                box = box + np.r_[-pad, pad]
            ctx.detector_name = name
        elif ctx.prior_box is not None:
            box = ctx.prior_box
            ctx.detector_name = "prior"
            ctx.note = f"detector {name!r} boxed no handle agreeing with the map; used the prior box"
        else:
            return f"no handle: detector {name!r} found no handle box"
    box_w = widen_box(box, config.box_margin_px, intr.width, intr.height)
    timing["box"] += (perf_counter() - t0) * 1e3

    if plane_fit is None:
        t0 = perf_counter()
        result = _plane_around_box(depth, scale, intr, box_w, config, rng)
        timing["plane"] += (perf_counter() - t0) * 1e3
        if isinstance(result, str):
            return result
        plane_fit = result
    plane = plane_fit.plane

    # ---- points
    t0 = perf_counter()
    box_i = _box_int(box_w, intr.width, intr.height)
    x0, y0, x1, y1 = box_i
    if x1 - x0 < 2 or y1 - y0 < 2:
        return "no handle points: the handle box is empty"
    stride = max(1, int(math.ceil(math.sqrt((x1 - x0) * (y1 - y0) / config.max_box_pixels))))
    pts, uv = _deproject_region(depth, scale, intr, x0, y0, x1, y1, stride)
    h = plane.signed_distance(pts)
    cand = (h > config.min_height_m) & (h < config.max_height_m)
    pts, uv = pts[cand], uv[cand]
    timing["points"] += (perf_counter() - t0) * 1e3
    if len(pts) < config.min_cluster_points:
        return (f"no handle points: {len(pts)} depth points {config.min_height_m * 1e3:.0f}-"
                f"{config.max_height_m * 1e3:.0f} mm in front of the door plane in the box")

    # ---- cluster
    t0 = perf_counter()
    clusters = cluster_points(pts, config.clustering)
    p_prior_C = ctx.X_CH_prior[:3, 3] if ctx.X_CH_prior is not None else None
    mask = _choose_cluster(pts, uv, clusters.labels, clusters.largest, box_i, stride, p_prior_C, config,
                           loose_box=ctx.detector_name == "prior" or config.learned_box_margin_frac > 0)
    timing["cluster"] += (perf_counter() - t0) * 1e3
    if mask.sum() < config.min_cluster_points:
        return f"no handle points: the largest cluster has {int(mask.sum())} points"
    P, uv_h = pts[mask], uv[mask]

    # ---- refine
    t0 = perf_counter()
    if ctx.handle is not None:
        handle_type = ctx.handle.type
    else:
        handle_type = guess_handle_type(P, plane, ctx.up_C)
    if config.method == "paper":
        p_C = P.mean(axis=0)
        x_C = _sign_x_axis(_grip_direction(P, plane, ctx), handle_type, plane, ctx, None)
        sigma = float(np.sqrt(np.sum(np.var(P, axis=0)) / len(P)) + robust_sigma(plane.signed_distance(P)))
    else:
        def dense(gx0: int, gy0: int, gx1: int, gy1: int, grip_stride: int):
            return _deproject_region(depth, scale, intr, gx0, gy0, gx1, gy1, grip_stride)

        result = _refine(P, uv_h, plane, handle_type, ctx.handle, ctx, box_i, stride, intr, config, pts, uv, dense)
        if isinstance(result, str):
            timing["refine"] += (perf_counter() - t0) * 1e3
            return result
        p_C, x_C, sigma = result
    if not (np.all(np.isfinite(p_C)) and np.all(np.isfinite(x_C)) and np.isfinite(sigma)):
        timing["refine"] += (perf_counter() - t0) * 1e3
        return "no handle points: the shape fit did not converge to a finite pose"
    R, t = X_WC[:3, :3], X_WC[:3, 3]
    estimate = FrameEstimate(p_W=R @ p_C + t, x_W=R @ x_C, n_W=R @ plane.normal,
                             plane_W=plane.transformed(X_WC).coefficients, sigma_m=sigma, frame_index=i,
                             box_xyxy=box_w, n_points=int(len(P)))
    timing["refine"] += (perf_counter() - t0) * 1e3
    return _FrameResult(estimate, handle_type, ctx.detector_name, ctx.note, _subsample_uv(uv_h))


def detect_handle(capture: Capture, door: DoorSpec | None = None, detector: HandleDetector | None = None,
                  config: DetectConfig = DetectConfig()) -> HandleEstimate:
    """Estimate the grasp frame of the handle seen in ``capture``.

    ``door`` is the a-priori door spec (or None: no map); ``detector`` boxes handles in colour
    images (None: the projection of the mapped handle, which needs ``door``). Bad input raises
    ValueError; "no plane" / "no handle points" return ``found=False`` with a reason.
    """
    t_start = perf_counter()
    if not isinstance(capture, Capture):
        raise ValueError(f"capture: expected a validated Capture (see capture_from_arrays), got {type(capture).__name__}")
    if door is not None and not isinstance(door, DoorSpec):
        raise ValueError(f"door: expected a DoorSpec or None, got {type(door).__name__}")
    if door is None and (detector is None or isinstance(detector, PriorHandleDetector)):
        raise ValueError("detector: without a door spec a learned detector is needed (the prior box needs the map)")
    if door is not None and not door.handles:
        raise ValueError(f"door: {door.name!r} has no handles")
    timing = dict.fromkeys(STAGES, 0.0)
    intr = capture.intrinsics

    t0 = perf_counter()
    selection = select_frames(capture, config.frames)
    timing["select"] = (perf_counter() - t0) * 1e3

    results: list[_FrameResult] = []
    failures: list[tuple[int, str]] = []
    for i in selection.kept:
        r = _detect_frame(capture, i, door, detector, config, intr, timing)
        if isinstance(r, str):
            failures.append((i, r))
        else:
            results.append(r)

    detector_name = "prior" if detector is None else getattr(detector, "name", type(detector).__name__)
    if not results:
        timing["total"] = (perf_counter() - t_start) * 1e3
        i, reason = failures[0]
        return HandleEstimate.not_found(reason, config.method, timing, detector=detector_name, frame_index=i)

    t0 = perf_counter()
    fused = fuse_estimates([r.estimate for r in results], sigma_floor_m=config.sigma_floor_m)
    timing["fuse"] = (perf_counter() - t0) * 1e3
    timing["total"] = (perf_counter() - t_start) * 1e3

    ref = next(r for r in results if r.estimate.frame_index == fused.frame_index)
    notes = []
    if selection.reasons:
        notes.append(f"{len(selection.reasons)} of {capture.n_frames} frames dropped "
                     f"({'; '.join(f'{k}: {v}' for k, v in sorted(selection.reasons.items()))})")
    if failures:
        notes.append(f"{len(failures)} frames failed ({'; '.join(f'{k}: {v}' for k, v in failures)})")
    fallbacks = [r.note for r in results if r.note]
    if fallbacks:
        notes.append(fallbacks[0])
    if fused.rejected:
        notes.append(f"frames {list(fused.rejected)} down-weighted as outliers")
    used_detectors = sorted({r.detector_name for r in results})
    reason = "ok" if not notes else "ok; " + "; ".join(notes)
    return HandleEstimate(
        found=True, reason=reason, method=config.method, p_WH=fused.p_W, n_W=fused.n_W, X_WH=fused.X_WH,
        plane_W=fused.plane_W, box_xyxy=fused.box_xyxy, n_points=fused.n_points, sigma_p_m=fused.sigma_m,
        timing_ms=timing, handle_type=ref.handle_type,
        detector=used_detectors[0] if len(used_detectors) == 1 else "+".join(used_detectors),
        frame_index=fused.frame_index, cluster_uv=ref.cluster_uv,
    )
