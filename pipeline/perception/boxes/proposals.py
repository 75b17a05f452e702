"""RGB-D handle proposals for frames without a map: depth structure on the door plane, scored by the network.

When no pass of the learned detector boxes a handle (a pull bar seen from 0.3 m runs off the frame;
a flush pull in a dark leaf has little colour contrast), the depth still shows it: a grip stands
12-150 mm proud of the leaf, a recessed pull lies a few mm to 4 cm behind it. ``depth_proposals``
fits the dominant plane (inside the best door box the network found, else over the frame), labels
the pixels standing off it and lying behind it, and keeps the connected regions with a handle's
size and shape as boxes. ``score_proposals`` hands those boxes to the handle-box refiner, which
corrects each on the colour crop and predicts its IoU with a true handle: that prediction is the
proposal's score, so a box that the depth found and the colour confirms wins even where the
first stage's colour score was too weak to propose it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.geometry.camera import CameraIntrinsics

from ..context import box_int, deproject_region, oriented_to_camera, strided_points
from ..detectors.base import Detection
from ..detectors.multiscale import DOOR_CLASSES
from ..plane.ransac import RansacConfig, fit_plane_ransac

__all__ = ["ProposalConfig", "depth_proposals", "score_proposals"]


@dataclass(frozen=True)
class ProposalConfig:
    """stride_px: depth pixel stride of the labelling [px]; plane_max_points: RANSAC input cap;
    ransac_threshold_m: inlier distance [m]; protrude_m (lo, hi): a grip's points stand this far
    proud of the plane [m]; recess_m (lo, hi): a recessed pull's lie this far behind it [m];
    length_m (lo, hi): a proud region's long side [m]; width_max_m: its short side at most [m];
    recess_length_m / recess_width_max_m: the same for a region behind the plane (a recessed
    pull, not a door panel's moulding); min_pixels: fewest labelled pixels (at the stride) in a
    region; max_proposals: the largest this many regions are scored; depth_rms_at_1m_m: the
    depth noise at 1 m [m] (it grows with z^2; the D435's 0.08 px subpixel over its 50 mm
    baseline at 1280 px); significance (lo, hi): a region's median offset from the plane in
    those noise units that counts as no / full evidence; min_score: a proposal's score must
    reach this (the detector's operating threshold); geometry_weight: how far geometry alone can
    score a proposal the refiner does not recognise (it learnt few flush pulls, and no grip cut
    off by the frame's edge); seed: RANSAC seed."""

    stride_px: int = 4
    plane_max_points: int = 3000
    ransac_threshold_m: float = 0.01
    protrude_m: tuple[float, float] = (0.012, 0.15)
    recess_m: tuple[float, float] = (0.005, 0.04)
    length_m: tuple[float, float] = (0.03, 0.70)
    width_max_m: float = 0.08
    min_pixels: int = 12
    recess_length_m: tuple[float, float] = (0.04, 0.30)
    recess_width_max_m: float = 0.06
    max_proposals: int = 8
    depth_rms_at_1m_m: float = 0.0024
    significance: tuple[float, float] = (3.0, 6.0)
    min_score: float = 0.3
    geometry_weight: float = 0.5
    seed: int = 0

    def __post_init__(self) -> None:
        if self.stride_px < 1 or self.min_pixels < 1 or self.max_proposals < 1:
            raise ValueError("stride_px, min_pixels and max_proposals must be >= 1")
        for name in ("protrude_m", "recess_m", "length_m"):
            lo, hi = getattr(self, name)
            if not 0.0 <= lo < hi:
                raise ValueError(f"{name}: need 0 <= lo < hi [m], got {(lo, hi)}")
        if not 0.0 <= self.min_score <= 1.0:
            raise ValueError(f"min_score: must be in [0, 1], got {self.min_score}")


def _plane_region(dets: list[Detection], intr: CameraIntrinsics) -> tuple[int, int, int, int]:
    """Where to fit the door plane: the best-scoring door box of the first pass, else the frame."""
    doors = [d for d in dets if d.class_name in DOOR_CLASSES]
    if not doors:
        return 0, 0, intr.width, intr.height
    best = max(doors, key=lambda d: d.score)
    return box_int(np.asarray(best.box_xyxy, dtype=float), intr.width, intr.height)


def _compactness(mask: np.ndarray, cv2) -> float:
    """How fully the region ``mask`` (h, w) bool, its holes filled, covers its smallest rotated
    rectangle, in (0, 1]: a bar or a recessed pull seen with some roll is still a full rectangle."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    filled = np.zeros(mask.shape, np.uint8)
    cv2.drawContours(filled, contours, -1, 1, thickness=cv2.FILLED)
    inside = float(np.count_nonzero(filled | mask))
    (_, _), (rw, rh), _ = cv2.minAreaRect(np.concatenate(contours).reshape(-1, 2))
    # the rectangle through the outline pixels' centres misses half a pixel on every side
    return min(1.0, inside / max((rw + 1.0) * (rh + 1.0), 1.0))


def depth_proposals(depth: np.ndarray, depth_scale: float, intr: CameraIntrinsics, dets: list[Detection],
                    config: ProposalConfig = ProposalConfig()) -> tuple[np.ndarray, np.ndarray]:
    """Candidate handle boxes (K, 4) px from ``depth`` (H, W) raw units, and each one's geometric
    strength (K,) in [0, 1]: connected regions standing off or lying behind the dominant plane
    (fitted in the best door box of ``dets``, else the whole frame) with a handle's length and
    width, largest first. Strength = how fully the region (its holes filled: a recess around a
    swing plate is a ring) covers its smallest rotated rectangle x how far off the plane it lies in
    depth-noise units."""
    s = config.stride_px
    x0, y0, x1, y1 = _plane_region(dets, intr)
    pts, _ = deproject_region(depth, depth_scale, intr, x0, y0, x1, y1, s * 2)
    rng = np.random.default_rng(config.seed)
    if len(pts) > config.plane_max_points:
        pts = pts[rng.integers(0, len(pts), config.plane_max_points)]
    fit = fit_plane_ransac(pts, RansacConfig(distance_threshold_m=config.ransac_threshold_m, seed=config.seed))
    if fit is None:
        return np.zeros((0, 4)), np.zeros(0)
    plane = oriented_to_camera(fit.plane)
    points, z = strided_points(depth, depth_scale, intr, s)
    n = plane.normal
    h = points[..., 0] * n[0] + points[..., 1] * n[1] + points[..., 2] * n[2] + plane.offset
    valid = z > 0
    masks = (valid & (h > config.protrude_m[0]) & (h < config.protrude_m[1]),
             valid & (h < -config.recess_m[0]) & (h > -config.recess_m[1]))
    import cv2

    boxes, sizes, strength = [], [], []
    for kind, mask in enumerate(masks):
        length, width_max = (config.length_m, config.width_max_m) if kind == 0 else \
            (config.recess_length_m, config.recess_width_max_m)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
        for k in range(1, n):
            area = int(stats[k, cv2.CC_STAT_AREA])
            if area < config.min_pixels:
                continue
            # the region within its pixel box (the whole grid per region would cost grid x regions)
            bx, by, bw, bh = (int(stats[k, c]) for c in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP,
                                                          cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT))
            window = np.s_[by:by + bh, bx:bx + bw]
            region = labels[window] == k
            zm = float(np.median(z[window][region]))
            # the region's extent in metres, from its pixel box at its median depth
            long_m = max(bw * s / intr.fx, bh * s / intr.fy) * zm
            short_m = min(bw * s / intr.fx, bh * s / intr.fy) * zm
            if not length[0] <= long_m <= length[1] or short_m > width_max:
                continue
            # geometric evidence: how compactly the region's outline fills its rotated rectangle (a
            # pull's outline is a bar or a rectangle, noise and shadows are ragged; a recess around
            # a swing plate lying in it is a ring, so its holes count as inside), times how far off
            # the plane it lies in noise units
            compact = _compactness(region, cv2)
            sig = float(np.median(np.abs(h[window][region]))) / (config.depth_rms_at_1m_m * zm * zm)
            lo, hi = config.significance
            evidence = compact * float(np.clip((sig - lo) / (hi - lo), 0.0, 1.0))
            boxes.append([bx * s, by * s, min(intr.width, (bx + bw) * s), min(intr.height, (by + bh) * s)])
            sizes.append(area)
            strength.append(evidence)
    if not boxes:
        return np.zeros((0, 4)), np.zeros(0)
    order = np.argsort(-np.asarray(sizes), kind="stable")[:config.max_proposals]
    return np.asarray(boxes, dtype=float)[order], np.asarray(strength, dtype=float)[order]


def score_proposals(detector, color: np.ndarray, boxes: np.ndarray, strength: np.ndarray,
                    config: ProposalConfig = ProposalConfig()) -> list[Detection]:
    """The proposals (K, 4) px through the detector's handle-box refiner on ``color``: each scored
    max(g^(1-w) q^w, geometry_weight g), with q the refiner's predicted IoU with a true handle, g
    its geometric strength (K,) and w the refiner's own score weight (as it fuses a first-stage
    score); the refined box where the first term wins, the depth outline where geometry alone
    does; those >= ``min_score``, best first. Empty when the detector has no refiner."""
    refiner = getattr(detector, "refiner", None)
    if refiner is None or len(boxes) == 0:
        return []
    refined, quality = refiner.run(color, np.asarray(boxes, dtype=float))
    w = float(refiner.config.score_weight)
    g = np.clip(np.asarray(strength, dtype=float), 0.0, 1.0)
    fused = g ** (1.0 - w) * np.clip(quality, 0.0, 1.0) ** w
    alone = config.geometry_weight * g
    score = np.maximum(fused, alone)
    # a box the network does not recognise keeps its depth outline rather than the refiner's correction
    out = np.where((fused >= alone)[:, None], refined, np.asarray(boxes, dtype=float))
    order = np.argsort(-score, kind="stable")
    return [Detection(box_xyxy=out[k], score=float(score[k]), class_name="handle")
            for k in order if score[k] >= config.min_score and math.isfinite(float(score[k]))]
