"""A paper-faithful baseline of the handle localisation, for ``doorkit bench``.

As in the authors' public code: the door plane is fitted with scikit-learn's ``RANSACRegressor``
(z regressed on x, y) on all valid pixels of the frame, the detector box (here the same
prior-projection box as ours, widened by the same margin) selects the points, points within
``plane_threshold_m`` of the plane are dropped, scikit-learn ``DBSCAN(eps=0.02, min_samples=3)``
clusters the rest and the largest cluster's centroid is the handle position.
"""

from __future__ import annotations

from dataclasses import dataclass
from time import perf_counter

import numpy as np

from pipeline.geometry.camera import deproject_depth
from pipeline.geometry.se3 import invert
from pipeline.io.capture import Capture
from pipeline.io.door_spec import DoorSpec

__all__ = ["BaselineConfig", "BaselineResult", "paper_baseline", "seen_face"]


@dataclass(frozen=True)
class BaselineConfig:
    """residual / plane thresholds [m]; DBSCAN eps [m] and min_samples as in the authors' code;
    box_margin_px [px] and prior_uncertainty_m [m] as in DetectConfig; seed for RANSAC."""

    ransac_residual_m: float = 0.01
    plane_threshold_m: float = 0.01
    dbscan_eps_m: float = 0.02
    dbscan_min_samples: int = 3
    box_margin_px: float = 5.0
    prior_uncertainty_m: float = 0.04
    seed: int = 0


@dataclass(frozen=True)
class BaselineResult:
    """p_WH (3,) or None; timing_ms per stage (plane, box, points, cluster, refine, total)."""

    found: bool
    p_WH: np.ndarray | None
    timing_ms: dict


def seen_face(door: DoorSpec, X_WC: np.ndarray) -> str:
    """The door face the camera is on (sign of the camera's y in D)."""
    y = (invert(door.X_WD) @ X_WC)[1, 3]
    return "+y" if y >= 0 else "-y"


def paper_baseline(capture: Capture, door: DoorSpec, frame: int = 0, config: BaselineConfig = BaselineConfig()) -> BaselineResult:
    from sklearn.cluster import DBSCAN
    from sklearn.linear_model import RANSACRegressor

    from pipeline.perception.detectors.base import widen_box
    from pipeline.perception.detectors.prior import PriorHandleDetector

    timing = {}
    t_start = perf_counter()
    intr = capture.intrinsics
    X_WC = capture.camera_pose(frame)
    t0 = perf_counter()
    points_C, flat = deproject_depth(capture.depth_m(frame), intr)
    ransac = RANSACRegressor(residual_threshold=config.ransac_residual_m, random_state=config.seed)
    ransac.fit(points_C[:, :2], points_C[:, 2])
    a, b = ransac.estimator_.coef_
    c = ransac.estimator_.intercept_
    normal = np.array([a, b, -1.0])
    scale = np.linalg.norm(normal)
    normal, offset = normal / scale, c / scale  # n . p + d = 0
    if offset < 0:  # camera on the positive side
        normal, offset = -normal, -offset
    timing["plane"] = (perf_counter() - t0) * 1e3

    t0 = perf_counter()
    detector = PriorHandleDetector(door=door, face=seen_face(door, X_WC), intrinsics=intr, X_WC=X_WC,
                                   uncertainty_m=config.prior_uncertainty_m)
    dets = detector.detect(capture.color[frame])
    timing["box"] = (perf_counter() - t0) * 1e3
    if not dets:
        timing["total"] = (perf_counter() - t_start) * 1e3
        return BaselineResult(False, None, timing)
    x0, y0, x1, y1 = widen_box(dets[0].box_xyxy, config.box_margin_px, intr.width, intr.height)

    t0 = perf_counter()
    u = flat % intr.width
    v = flat // intr.width
    in_box = (u >= x0) & (u < x1) & (v >= y0) & (v < y1)
    height = points_C @ normal + offset
    candidates = points_C[in_box & (height > config.plane_threshold_m)]
    timing["points"] = (perf_counter() - t0) * 1e3

    t0 = perf_counter()
    if len(candidates) < config.dbscan_min_samples:
        timing["cluster"] = (perf_counter() - t0) * 1e3
        timing["total"] = (perf_counter() - t_start) * 1e3
        return BaselineResult(False, None, timing)
    labels = DBSCAN(eps=config.dbscan_eps_m, min_samples=config.dbscan_min_samples).fit(candidates).labels_
    timing["cluster"] = (perf_counter() - t0) * 1e3
    t0 = perf_counter()
    good = labels[labels >= 0]
    if len(good) == 0:
        timing["total"] = (perf_counter() - t_start) * 1e3
        return BaselineResult(False, None, timing)
    largest = np.bincount(good).argmax()
    p_C = candidates[labels == largest].mean(axis=0)
    p_WH = X_WC[:3, :3] @ p_C + X_WC[:3, 3]
    timing["refine"] = (perf_counter() - t0) * 1e3
    timing["total"] = (perf_counter() - t_start) * 1e3
    return BaselineResult(True, p_WH, timing)
