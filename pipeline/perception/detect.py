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
from pipeline.geometry.se3 import invert
from pipeline.io.capture import Capture
from pipeline.io.door_spec import DoorSpec

from .clustering import CLUSTERERS, ClusterConfig, cluster_points
from .detectors.base import Detection, HandleDetector, widen_box
from .detectors.multiscale import handles_at_scales
from .detectors.prior import PriorHandleDetector
from .estimate import CLUSTER_UV_MAX, HandleEstimate
from .flush import estimate_flush
from .frames import FrameSelectConfig, select_frames
from .fuse import FrameEstimate, fuse_estimates
from .box_stage import choose_detection
from .context import FrameContext, box_int, deproject_region
from .door_plane import leaf_region_mask, plane_around_box, plane_on_door, widen_to_leaf
from .handle import guess_handle_type, robust_sigma
from .proposals import ProposalConfig, depth_proposals, score_proposals
from .ransac import PlaneFit, RansacConfig
from .refine import grip_direction, refine_grip, sign_x_axis

__all__ = ["DetectConfig", "detect_handle", "METHODS", "STAGES"]

METHODS = ("refined", "paper")
STAGES = ("select", "plane", "box", "points", "cluster", "refine", "fuse", "total")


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
    flush_min_depth_m / flush_max_depth_m: with nothing standing off the plane in the box (a
        flush handle), pixels this far behind the plane [m], averaged over flush_smooth_px [px],
        are its recess (flush.py).
    leaf_plane: widen the door plane to the leaf region connected to the box (door_plane.py
        ``widen_to_leaf``): its normal (n_W, X_WH's z) from every depth pixel on it at
        leaf_stride_px [px], within max(leaf_band_min_m [m], 3 sigma) of the plane; refused when
        it turns more than leaf_max_turn_rad [rad] from the local plane.
    ray_ends: place each grip end by the rays through the fitted cylinder (grip_ends.py: a ray
        stopped on the grip or passed it; holes answer nothing) instead of by counting points,
        reading the depth within ray_ends_pad_m [m] of the grip's pixels (inside the box).
    multiscale: without a map, when the learned detector's first pass boxes no handle, run it at
        more input sizes and on native-resolution tiles of the door boxes it found
        (detectors/multiscale.py; close-up and far handles).
    rgbd_proposals: without a map, when still no pass boxes a handle, propose the regions that
        stand off or lie behind the door plane in depth and let the refiner score them
        (proposals.py).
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
    flush_min_depth_m: float = 0.003
    flush_max_depth_m: float = 0.06
    flush_smooth_px: int = 5
    leaf_plane: bool = True
    leaf_stride_px: int = 8
    leaf_band_min_m: float = 0.004
    leaf_max_turn_rad: float = 0.2
    ray_ends: bool = True
    ray_ends_pad_m: float = 0.03
    multiscale: bool = True
    rgbd_proposals: bool = True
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
        if self.leaf_stride_px < 1 or self.leaf_band_min_m <= 0 or not 0.0 < self.leaf_max_turn_rad <= math.pi / 2:
            raise ValueError("leaf_stride_px >= 1 px, leaf_band_min_m > 0 m and leaf_max_turn_rad in (0, pi/2] required")
        if not 0.0 < self.flush_min_depth_m < self.flush_max_depth_m or self.flush_smooth_px < 1:
            raise ValueError("flush_min_depth_m / flush_max_depth_m: need 0 < min < max [m], and flush_smooth_px >= 1 px")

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


def _subsample_uv(uv: np.ndarray, max_points: int = CLUSTER_UV_MAX) -> np.ndarray:
    """uv (N, 2) -> (<= max_points, 2) int32, every k-th pixel (keeps the cluster's spatial spread)."""
    step = max(1, -(-len(uv) // max_points))
    return np.ascontiguousarray(uv[::step], dtype=np.int32)


@dataclass(frozen=True)
class _FrameResult:
    estimate: FrameEstimate
    handle_type: str
    detector_name: str
    note: str
    cluster_uv: np.ndarray  # (N, 2) int32 [u, v] of the chosen cluster, <= CLUSTER_UV_MAX


# ----------------------------------------------------------------------------------------------
# stages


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


def _flush_frame(ctx: FrameContext, depth: np.ndarray, scale: float, intr: CameraIntrinsics,
                 box_i: tuple[int, int, int, int], box_w: np.ndarray, plane_fit: PlaneFit, config: DetectConfig,
                 timing: dict[str, float]) -> _FrameResult:
    """Nothing stands off the plane in the box (or the map says flush): the flush estimate."""
    t0 = perf_counter()
    plane = plane_fit.plane
    prior = ctx.X_CH_prior
    fl = estimate_flush(depth, scale, intr, box_i, plane, plane_fit.rms_m, ctx.up_C,
                        None if prior is None else prior[:3, 3], None if prior is None else prior[:3, 0], config)
    note = fl.note
    if ctx.handle is not None and ctx.handle.type != "flush":
        note += f" (the map says {ctx.handle.type})"
    R, t = ctx.X_WC[:3, :3], ctx.X_WC[:3, 3]
    estimate = FrameEstimate(p_W=R @ fl.p_C + t, x_W=R @ fl.x_C, n_W=R @ plane.normal,
                             plane_W=plane.transformed(ctx.X_WC).coefficients, sigma_m=fl.sigma_m,
                             frame_index=ctx.index, box_xyxy=box_w, n_points=fl.n_points)
    timing["refine"] += (perf_counter() - t0) * 1e3
    return _FrameResult(estimate, "flush", ctx.detector_name, "; ".join(n for n in (note, ctx.note) if n),
                        _subsample_uv(fl.uv))


def _flush_or(failure: str, ctx: FrameContext, depth: np.ndarray, scale: float, intr: CameraIntrinsics,
              box_i: tuple[int, int, int, int], box_w: np.ndarray, plane_fit: PlaneFit, config: DetectConfig,
              timing: dict[str, float]) -> _FrameResult | str:
    """No grip in the box where one was expected: a recess in the box makes it a flush handle (the
    failure is kept in the note), else the failure stands."""
    result = _flush_frame(ctx, depth, scale, intr, box_i, box_w, plane_fit, config, timing)
    if result.estimate.n_points == 0:
        return failure
    return replace(result, note=f"{result.note} ({failure})")


def _more_handle_boxes(detector: HandleDetector, dets: list[Detection], color: np.ndarray, depth: np.ndarray,
                       scale: float, intr: CameraIntrinsics, config: DetectConfig, ctx: FrameContext) -> list[Detection]:
    """Without a map, when the first pass boxed no handle: the other scales, then depth proposals."""
    names = getattr(detector, "class_names", ())
    if any(d.class_name == "handle" for d in dets) or "handle" not in names or not hasattr(detector, "predict"):
        return dets
    if config.multiscale:
        more = handles_at_scales(detector, color, dets)
        if more:
            ctx.note = f"no handle box at {detector.input_size} px; boxed at another scale or on a native tile"
            return dets + more
    if config.rgbd_proposals:
        boxes, strength = depth_proposals(depth, scale, intr, dets, ProposalConfig(seed=config.seed))
        more = score_proposals(detector, color, boxes, strength)
        if more:
            ctx.note = (f"no handle box from the network at any scale; boxed by a depth proposal "
                        f"(score {more[0].score:.2f} with the refiner's predicted IoU)")
            return dets + more
    return dets


def _detect_frame(capture: Capture, i: int, door: DoorSpec | None, detector: HandleDetector | None,
                  config: DetectConfig, intr: CameraIntrinsics, timing: dict[str, float]) -> _FrameResult | str:
    X_WC = capture.camera_pose(i)
    up_W = np.array([0.0, 0.0, 1.0])
    up_C = X_WC[:3, :3].T @ up_W if capture.X_WC is not None else np.array([0.0, -1.0, 0.0])
    ctx = FrameContext(index=i, X_WC=X_WC, up_C=up_C)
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
        result = plane_on_door(ctx, depth, scale, intr, door, config, rng)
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
        if door is None:
            dets = _more_handle_boxes(detector, dets, capture.color[i], depth, scale, intr, config, ctx)
        det = choose_detection(dets, ctx.prior_box, plane_fit.plane if plane_fit else None, depth, scale, intr)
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
        result = plane_around_box(depth, scale, intr, box_w, config, rng)
        timing["plane"] += (perf_counter() - t0) * 1e3
        if isinstance(result, str):
            return result
        plane_fit = result
    if config.leaf_plane:
        t0 = perf_counter()
        def on_leaf(points_C: np.ndarray) -> np.ndarray:
            return leaf_region_mask(points_C, ctx, door, config)
        plane_fit, _ = widen_to_leaf(plane_fit, depth, scale, intr, box_w, config, on_leaf if door is not None else None)
        timing["plane"] += (perf_counter() - t0) * 1e3
    plane = plane_fit.plane

    # ---- points
    t0 = perf_counter()
    box_i = box_int(box_w, intr.width, intr.height)
    x0, y0, x1, y1 = box_i
    if x1 - x0 < 2 or y1 - y0 < 2:
        return "no handle points: the handle box is empty"
    stride = max(1, int(math.ceil(math.sqrt((x1 - x0) * (y1 - y0) / config.max_box_pixels))))
    pts, uv = deproject_region(depth, scale, intr, x0, y0, x1, y1, stride)
    h = plane.signed_distance(pts)
    cand = (h > config.min_height_m) & (h < config.max_height_m)
    pts, uv = pts[cand], uv[cand]
    timing["points"] += (perf_counter() - t0) * 1e3
    if ctx.handle is not None and ctx.handle.type == "flush":
        return _flush_frame(ctx, depth, scale, intr, box_i, box_w, plane_fit, config, timing)
    if len(pts) < config.min_cluster_points:
        failure = (f"no handle points: {len(pts)} depth points {config.min_height_m * 1e3:.0f}-"
                   f"{config.max_height_m * 1e3:.0f} mm in front of the door plane in the box")
        if ctx.handle is not None:  # the map says it protrudes: flush only where a recess is seen
            return _flush_or(failure, ctx, depth, scale, intr, box_i, box_w, plane_fit, config, timing)
        return _flush_frame(ctx, depth, scale, intr, box_i, box_w, plane_fit, config, timing)

    # ---- cluster
    t0 = perf_counter()
    clusters = cluster_points(pts, config.clustering)
    p_prior_C = ctx.X_CH_prior[:3, 3] if ctx.X_CH_prior is not None else None
    mask = _choose_cluster(pts, uv, clusters.labels, clusters.largest, box_i, stride, p_prior_C, config,
                           loose_box=ctx.detector_name == "prior" or config.learned_box_margin_frac > 0)
    timing["cluster"] += (perf_counter() - t0) * 1e3
    if mask.sum() < config.min_cluster_points:
        return _flush_or(f"no handle points: the largest cluster has {int(mask.sum())} points",
                         ctx, depth, scale, intr, box_i, box_w, plane_fit, config, timing)
    P, uv_h = pts[mask], uv[mask]

    # ---- refine
    t0 = perf_counter()
    if ctx.handle is not None:
        handle_type = ctx.handle.type
    else:
        handle_type = guess_handle_type(P, plane, ctx.up_C)
    if config.method == "paper":
        p_C = P.mean(axis=0)
        x_C = sign_x_axis(grip_direction(P, plane, ctx), handle_type, plane, ctx, None)
        sigma = float(np.sqrt(np.sum(np.var(P, axis=0)) / len(P)) + robust_sigma(plane.signed_distance(P)))
    else:
        def dense(gx0: int, gy0: int, gx1: int, gy1: int, grip_stride: int):
            return deproject_region(depth, scale, intr, gx0, gy0, gx1, gy1, grip_stride)

        def depth_window(gx0: int, gy0: int, gx1: int, gy1: int) -> np.ndarray:
            return depth[gy0:gy1, gx0:gx1].astype(np.float64) * scale

        result = refine_grip(P, uv_h, plane, handle_type, ctx.handle, ctx, box_i, stride, intr, config, pts, uv, dense,
                             depth_window)
        if isinstance(result, str):
            timing["refine"] += (perf_counter() - t0) * 1e3
            return _flush_or(result, ctx, depth, scale, intr, box_i, box_w, plane_fit, config, timing)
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
