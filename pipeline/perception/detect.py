"""``detect_handle``: find the door handle's grasp frame in an RGB-D capture.

Stages (``timing_ms`` keys, summed over the frames used): ``select`` frame selection;
``plane`` RANSAC door plane in C; ``box`` detector box; ``points`` off-plane points in the
widened box; ``cluster``; ``refine`` the centroid (paper) or shape fit (refined); ``fuse`` the
frames in W; ``total``.

With a door spec the plane is fitted on the a-priori leaf around the mapped handle, the face seen
follows from the camera's side of the door, and the handle's type and dims come from the spec.
Without one (``door=None``) a detector must be given: the boxes of all its sources (first pass,
other scales, tiles, depth proposals) are ranked on colour and geometry (``boxes/rank.py``) and the
best tried in turn, the plane is fitted on a ring around the box and the type is guessed from the
cluster's shape; the estimate's ``confidence`` is the winning box's calibrated score. Captures
without X_WC are taken as W = C.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from time import perf_counter

import numpy as np

from pipeline.geometry.camera import CameraIntrinsics
from pipeline.geometry.se3 import invert
from pipeline.io.capture import Capture
from pipeline.io.door_spec import DoorSpec

from .boxes.box_stage import choose_detection
from .boxes.rank import collect_and_rank, explain
from .boxes.region import detect_in_region
from .cluster.choose import choose_cluster
from .cluster.clustering import cluster_points
from .config import DetectConfig
from .context import DepthReader, FrameContext, box_int, deproject_region
from .detectors.base import HandleDetector, widen_box
from .detectors.prior import PriorHandleDetector
from .estimate import CLUSTER_UV_MAX, HandleEstimate
from .frames.frames import select_frames
from .fuse.fuse import FrameEstimate, fuse_estimates
from .plane.door_plane import handle_disc_of, leaf_mask_of, plane_around_box, plane_on_door, widen_to_leaf
from .plane.leaf_normal import leaf_plane
from .plane.ransac import PlaneFit
from .refine.flush import estimate_flush
from .refine.handle import guess_handle_type, robust_sigma
from .refine.refine import grip_direction, refine_grip, sign_x_axis

__all__ = ["detect_handle", "STAGES"]

STAGES = ("select", "plane", "box", "points", "cluster", "refine", "fuse", "total")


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
    box_source: str | None = None  # "prior", "detector", "scale:640", "tile", "depth-proposal"
    box_score: float | None = None
    confidence: float | None = None  # without a map: the ranking's calibrated score


# ----------------------------------------------------------------------------------------------
# stages


def _flush_frame(ctx: FrameContext, depth: np.ndarray, scale: float, intr: CameraIntrinsics,
                 box_i: tuple[int, int, int, int], box_w: np.ndarray, plane_fit: PlaneFit, config: DetectConfig,
                 timing: dict[str, float]) -> _FrameResult | str:
    """Nothing stands off the plane in the box (or the map says flush): the flush estimate. Without
    a map, a box with no recess in it has nothing to support a point: that is a failure, not the
    box's centre (a guess is not a find)."""
    t0 = perf_counter()
    plane = plane_fit.plane
    prior = ctx.X_CH_prior
    fl = estimate_flush(depth, scale, intr, box_i, plane, plane_fit.rms_m, ctx.up_C,
                        None if prior is None else prior[:3, 3], None if prior is None else prior[:3, 0], config)
    if ctx.handle is None and fl.n_points == 0:
        timing["refine"] += (perf_counter() - t0) * 1e3
        return ("no handle points: nothing stands off the plane and no recess lies behind it in the box "
                "(its centre on the plane would be a guess, not a find)")
    note = fl.note
    if ctx.handle is not None and ctx.handle.type != "flush":
        note += f" (the map says {ctx.handle.type})"
    R, t = ctx.X_WC[:3, :3], ctx.X_WC[:3, 3]
    estimate = FrameEstimate(p_W=R @ fl.p_C + t, x_W=R @ fl.x_C, n_W=R @ plane.normal,
                             plane_W=plane.transformed(ctx.X_WC).coefficients, sigma_m=fl.sigma_m,
                             frame_index=ctx.index, box_xyxy=box_w, n_points=fl.n_points,
                             sigma_n_rad=plane_fit.sigma_n_rad, normal_source=plane_fit.normal_source)
    timing["refine"] += (perf_counter() - t0) * 1e3
    return _FrameResult(estimate, "flush", ctx.detector_name, "; ".join(n for n in (note, ctx.note) if n),
                        _subsample_uv(fl.uv))


def _flush_or(failure: str, ctx: FrameContext, depth: np.ndarray, scale: float, intr: CameraIntrinsics,
              box_i: tuple[int, int, int, int], box_w: np.ndarray, plane_fit: PlaneFit, config: DetectConfig,
              timing: dict[str, float]) -> _FrameResult | str:
    """No grip in the box where one was expected: a recess in the box makes it a flush handle (the
    failure is kept in the note), else the failure stands."""
    result = _flush_frame(ctx, depth, scale, intr, box_i, box_w, plane_fit, config, timing)
    if isinstance(result, str) or result.estimate.n_points == 0:
        return failure
    return replace(result, note=f"{result.note} ({failure})")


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
        ctx.detector_name = "prior"
        timing["box"] += (perf_counter() - t0) * 1e3
        return _estimate_in_box(capture, i, ctx, door, ctx.prior_box, ("prior", 1.0, None), plane_fit, config,
                                intr, rng, timing)
    dets, source_name = None, "detector"
    if ctx.prior_box is not None and config.learned_region:  # with a map: only where the handle can be
        dets = detect_in_region(detector, capture.color[i], ctx.prior_box, config.region)
        source_name = "window"
    if dets is None:
        dets, source_name = list(detector.detect(capture.color[i])), "detector"
    name = getattr(detector, "name", type(detector).__name__)
    if door is None:
        return _ranked_frame(capture, i, ctx, detector, name, dets, config, intr, rng, timing, t0)
    det = choose_detection(dets, ctx.prior_box, plane_fit.plane if plane_fit else None, depth, scale, intr)
    if det is not None:
        box, source = _padded(det.box_xyxy, config), (source_name, float(det.score), None)
        ctx.detector_name = name
    elif ctx.prior_box is not None:
        box, source = ctx.prior_box, ("prior", 1.0, None)
        ctx.detector_name = "prior"
        ctx.note = f"detector {name!r} boxed no handle agreeing with the map; used the prior box"
    else:
        return f"no handle: detector {name!r} found no handle box"
    timing["box"] += (perf_counter() - t0) * 1e3
    return _estimate_in_box(capture, i, ctx, door, box, source, plane_fit, config, intr, rng, timing)


def _padded(box_xyxy: np.ndarray, config: DetectConfig) -> np.ndarray:
    """A learned detector's box widened by ``learned_box_margin_frac`` (its boxes are loosely fitted)."""
    box = np.asarray(box_xyxy, dtype=float)
    if config.learned_box_margin_frac > 0:
        pad = config.learned_box_margin_frac * np.array([box[2] - box[0], box[3] - box[1]])
        box = box + np.r_[-pad, pad]
    return box


def _ranked_frame(capture: Capture, i: int, ctx: FrameContext, detector: HandleDetector, name: str,
                  dets: list, config: DetectConfig, intr: CameraIntrinsics, rng: np.random.Generator,
                  timing: dict[str, float], t0: float) -> _FrameResult | str:
    """Without a map: every source's boxes ranked together (boxes/rank.py); the best ``max_tries``
    tried in turn, the first that yields a supported estimate wins and ``reason`` says why."""
    depth, scale = capture.depth[i], capture.depth_scale
    ranked, ran = collect_and_rank(detector, dets, capture.color[i], depth, scale, intr, config.rank,
                                   multiscale=config.multiscale, proposals=config.rgbd_proposals)
    timing["box"] += (perf_counter() - t0) * 1e3
    tries = [k for k, r in enumerate(ranked) if r.score >= config.rank.min_score][:config.rank.max_tries]
    if not tries:
        if not ranked:
            return f"no handle: detector {name!r} found no handle box ({', '.join(ran)})"
        return (f"no handle: the best of {len(ranked)} boxes ({', '.join(ran)}) ranked {ranked[0].score:.4f}, "
                f"below min_score {config.rank.min_score} ({explain(ranked, 0, config.rank)})")
    failures: list[str] = []
    for k in tries:
        r = ranked[k]
        ctx_r = replace(ctx, detector_name=name)
        result = _estimate_in_box(capture, i, ctx_r, None, _padded(r.box_xyxy, config),
                                  (r.source, r.score, r.score), None, config, intr, rng, timing)
        if isinstance(result, str):
            failures.append(f"{result} (the {r.source} box ranked {r.score:.2f})")
            continue
        why = explain(ranked, k, config.rank)
        if failures:
            why += f"; {len(failures)} better-ranked box(es) gave no estimate ({'; '.join(failures)})"
        return replace(result, note="; ".join(n for n in (why, result.note) if n))
    return failures[0] if len(failures) == 1 else f"{failures[0]} (and {len(failures) - 1} more ranked boxes: " \
        + "; ".join(failures[1:]) + ")"


def _estimate_in_box(capture: Capture, i: int, ctx: FrameContext, door: DoorSpec | None, box: np.ndarray,
                     source: tuple[str, float, float | None], plane_fit: PlaneFit | None, config: DetectConfig,
                     intr: CameraIntrinsics, rng: np.random.Generator, timing: dict[str, float]) -> _FrameResult | str:
    """The stages after the box: plane (without a map), points, cluster, refine (or flush).
    ``source``: (box_source, box_score, confidence) for the estimate."""
    depth = capture.depth[i]
    scale = capture.depth_scale
    box_w = widen_box(box, config.box_margin_px, intr.width, intr.height)
    if plane_fit is None:
        t0 = perf_counter()
        result = plane_around_box(depth, scale, intr, box_w, config, rng)
        timing["plane"] += (perf_counter() - t0) * 1e3
        if isinstance(result, str):
            return result
        plane_fit = result
    if config.leaf_plane and config.leaf_normal:  # the normal from the leaf around the handle
        t0 = perf_counter()
        on_leaf = leaf_mask_of(ctx, door, config, config.leaf_margin_m) if door is not None else None
        keep_out = handle_disc_of(ctx, door, config.leaf_keepout_m) if door is not None else None
        plane_fit = leaf_plane(plane_fit, depth, scale, intr, box_w, config, rng, on_leaf, keep_out)
        timing["plane"] += (perf_counter() - t0) * 1e3
    elif config.leaf_plane:
        t0 = perf_counter()
        on_leaf = leaf_mask_of(ctx, door, config) if door is not None else None
        plane_fit, _ = widen_to_leaf(plane_fit, depth, scale, intr, box_w, config, on_leaf)
        timing["plane"] += (perf_counter() - t0) * 1e3
    result = _points_onward(capture, i, ctx, box_w, plane_fit, config, intr, timing)
    if isinstance(result, str):
        return result
    return replace(result, box_source=source[0], box_score=source[1], confidence=source[2])


def _points_onward(capture: Capture, i: int, ctx: FrameContext, box_w: np.ndarray, plane_fit: PlaneFit,
                   config: DetectConfig, intr: CameraIntrinsics, timing: dict[str, float]) -> _FrameResult | str:
    X_WC = ctx.X_WC
    depth = capture.depth[i]
    scale = capture.depth_scale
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
        flush = _flush_frame(ctx, depth, scale, intr, box_i, box_w, plane_fit, config, timing)
        return flush if not isinstance(flush, str) else f"{failure}, and {flush.removeprefix('no handle points: ')}"

    # ---- cluster
    t0 = perf_counter()
    clusters = cluster_points(pts, config.clustering)
    p_prior_C = ctx.X_CH_prior[:3, 3] if ctx.X_CH_prior is not None else None
    mask = choose_cluster(pts, uv, clusters.labels, clusters.largest, box_i, stride, p_prior_C, config,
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
        reader = DepthReader(depth, scale, intr)
        result = refine_grip(P, uv_h, plane, handle_type, ctx.handle, ctx, box_i, stride, intr, config, pts, uv,
                             reader.region, reader.window)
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
                             box_xyxy=box_w, n_points=int(len(P)), sigma_n_rad=plane_fit.sigma_n_rad,
                             normal_source=plane_fit.normal_source)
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
        frame_index=fused.frame_index, sigma_n_rad=fused.sigma_n_rad, normal_source=fused.normal_source,
        cluster_uv=ref.cluster_uv, box_source=ref.box_source, box_score=ref.box_score, confidence=ref.confidence,
    )
