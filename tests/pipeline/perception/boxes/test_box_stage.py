"""The box stage (box_stage.py): the chosen handle box agrees with the prior and lies on the door
plane, best score first, as a scan of the boxes in list order would choose."""

import numpy as np
import pytest

from pipeline.geometry.camera import CameraIntrinsics
from pipeline.geometry.plane import Plane
from pipeline.perception.boxes.box_stage import choose_detection
from pipeline.perception.detectors.base import Detection

INTR = CameraIntrinsics(fx=600.0, fy=600.0, cx=320.0, cy=240.0, width=640, height=480)
DOOR = Plane(np.array([0.0, 0.0, -1.0]), 1.0)  # z = 1 m, camera on its positive side


def _depth_with_hole_behind(box):
    """uint16 mm depth: the door at 1 m, and 3 m (a wall far behind an open gap) inside ``box``."""
    depth = np.full((INTR.height, INTR.width), 1000, np.uint16)
    x0, y0, x1, y1 = box
    depth[y0:y1, x0:x1] = 3000
    return depth


def _reference(dets, prior_box, plane, depth):
    """The scan in list order that choose_detection must agree with."""
    best, best_score = None, -1.0
    for det in dets:
        if det.class_name != "handle":
            continue
        b = np.asarray(det.box_xyxy, float)
        score = det.score
        if prior_box is not None:
            cx, cy = (b[0] + b[2]) / 2, (b[1] + b[3]) / 2
            centre_in = prior_box[0] <= cx <= prior_box[2] and prior_box[1] <= cy <= prior_box[3]
            from pipeline.perception.context import box_iou
            iou = box_iou(b, prior_box)
            if not centre_in and iou < 0.1:
                continue
            score *= 0.5 + iou + (0.5 if centre_in else 0.0)
        if plane is not None:
            x0, y0, x1, y1 = (int(v) for v in b)
            z = depth[y0:y1, x0:x1] * 1e-3
            if np.mean((1.0 - z > -0.03) & (1.0 - z < 0.20)) < 0.5:
                continue
        if score > best_score:
            best, best_score = det, score
    return best


def test_the_best_box_on_the_plane_and_near_the_prior_wins():
    off_plane = (400, 100, 480, 160)
    depth = _depth_with_hole_behind(off_plane)
    dets = [Detection(np.array(off_plane, float), 0.95, "handle"),  # best score, but over a gap
            Detection(np.array([100.0, 100.0, 180.0, 140.0]), 0.9, "door"),  # not a handle
            Detection(np.array([200.0, 300.0, 260.0, 330.0]), 0.6, "handle"),
            Detection(np.array([205.0, 302.0, 262.0, 331.0]), 0.7, "handle")]
    assert choose_detection(dets, None, DOOR, depth, 1e-3, INTR) is dets[3]
    assert choose_detection(dets, None, None, depth, 1e-3, INTR) is dets[0]
    prior = np.array([150.0, 280.0, 240.0, 340.0])  # holds the first's centre better than the second's
    assert choose_detection(dets, prior, DOOR, depth, 1e-3, INTR) is _reference(dets, prior, DOOR, depth)
    assert choose_detection(dets, np.array([0.0, 0.0, 50.0, 50.0]), DOOR, depth, 1e-3, INTR) is None


@pytest.mark.parametrize("seed", range(5))
def test_choice_equals_a_scan_in_list_order(seed):
    rng = np.random.default_rng(seed)
    depth = _depth_with_hole_behind((300, 200, 420, 300))
    xy = rng.uniform([0, 0], [560, 420], (12, 2))
    wh = rng.uniform(20, 80, (12, 2))
    scores = rng.choice([0.4, 0.5, 0.6], 12)  # ties: the first in the list wins
    dets = [Detection(np.r_[p, p + s], float(c), "handle" if k % 4 else "door")
            for k, (p, s, c) in enumerate(zip(xy, wh, scores))]
    prior = np.r_[rng.uniform([100, 100], [300, 250]), 0, 0]
    prior[2:] = prior[:2] + rng.uniform(100, 250, 2)
    for box in (prior, None):
        assert choose_detection(dets, box, DOOR, depth, 1e-3, INTR) is _reference(dets, box, DOOR, depth)
