"""The ``box`` stage's choice among a learned detector's boxes with a map: the one handle box that
agrees with the map's prior and lies on the door plane. (Without a map every source's boxes are
ranked together instead: ``rank.py``.)

(Running the network on its own thread while the plane stage ran was tried: on two cores the two
only slowed each other, 38.2 against 36.8 ms median per frame, so the stages run in turn.)
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.geometry.camera import CameraIntrinsics
from pipeline.geometry.plane import Plane

from ..context import box_int, box_iou, deproject_region
from ..detectors.base import Detection

__all__ = ["choose_detection"]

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
