"""The ``box`` stage's choice among a learned detector's boxes: the one handle box that agrees with the
map's prior and lies on the door plane; without a map, when the first pass boxed no handle, more
boxes from the other scales and from depth proposals.

(Running the network on its own thread while the plane stage ran was tried: on two cores the two
only slowed each other, 38.2 against 36.8 ms median per frame, so the stages run in turn.)
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.geometry.camera import CameraIntrinsics
from pipeline.geometry.plane import Plane

from ..config import DetectConfig
from ..context import FrameContext, box_int, box_iou, deproject_region
from ..detectors.base import Detection, HandleDetector
from ..detectors.multiscale import handles_at_scales
from .proposals import ProposalConfig, depth_proposals, score_proposals

__all__ = ["choose_detection", "more_handle_boxes"]

def choose_detection(dets: list[Detection], prior_box: np.ndarray | None, plane: Plane | None,
                     depth: np.ndarray, scale: float, intr: CameraIntrinsics) -> Detection | None:
    """Best handle box: agrees with the projected prior (when there is one) and lies on the door
    plane (most of its depth within [-3 cm, +20 cm] of it, when the plane is known).

    The boxes are scored first and checked against the plane best first, so only the winner's
    depth is usually read (the first of equal scores wins, as in a scan in list order)."""
    scored: list[tuple[float, Detection]] = []
    for det in dets:
        if det.class_name != "handle":
            continue
        box = np.asarray(det.box_xyxy, dtype=float)
        score = float(det.score)
        if prior_box is not None:
            cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
            centre_in = prior_box[0] <= cx <= prior_box[2] and prior_box[1] <= cy <= prior_box[3]
            iou = box_iou(box, prior_box)
            if not centre_in and iou < 0.1:
                continue
            score *= 0.5 + iou + (0.5 if centre_in else 0.0)
        scored.append((score, det))
    scored.sort(key=lambda pair: -pair[0])  # stable: list order among equal scores
    for score, det in scored:
        if plane is None:
            return det
        x0, y0, x1, y1 = box_int(np.asarray(det.box_xyxy, dtype=float), intr.width, intr.height)
        stride = max(1, int(math.sqrt(max((x1 - x0) * (y1 - y0), 1) / 2000)))
        pts, _ = deproject_region(depth, scale, intr, x0, y0, x1, y1, stride)
        if len(pts) == 0:
            continue
        h = plane.signed_distance(pts)
        if np.mean((h > -0.03) & (h < 0.20)) >= 0.5:
            return det
    return None


def more_handle_boxes(detector: HandleDetector, dets: list[Detection], color: np.ndarray, depth: np.ndarray,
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
