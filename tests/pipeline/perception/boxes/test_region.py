"""The with-map detection window: square, inside the frame, around the prior; the boxes found in it
are the handle's, in frame pixels, at about the place the whole-frame pass puts them."""

import numpy as np
import pytest

from pipeline.perception.boxes.region import RegionConfig, detect_in_region, region_window
from pipeline.perception.context import box_iou
from pipeline.perception.detectors.prior import PriorHandleDetector
from pipeline.perception.detectors.shipped import load_default_detector
from pipeline.sim import SimConfig, simulate


@pytest.mark.parametrize("box", [(600.0, 300.0, 660.0, 330.0), (5.0, 5.0, 40.0, 20.0), (1200.0, 690.0, 1279.0, 719.0),
                                 (100.0, 50.0, 700.0, 650.0)])
def test_the_window_is_a_square_in_the_frame_holding_the_prior_box(box):
    config = RegionConfig()
    x0, y0, x1, y1 = region_window(np.array(box), 1280, 720, config)
    assert x1 - x0 == y1 - y0
    assert 0 <= x0 and 0 <= y0 and x1 <= 1280 and y1 <= 720
    side = x1 - x0
    assert side == min(720, max(config.min_window_px, round(config.context * max(box[2] - box[0], box[3] - box[1]))))
    if side < 720:  # a window smaller than the frame holds the whole prior box
        assert x0 <= box[0] and y0 <= box[1] and x1 >= box[2] and y1 >= box[3]


def test_bad_settings_and_boxes_are_refused():
    with pytest.raises(ValueError, match="context"):
        RegionConfig(context=0.5)
    with pytest.raises(ValueError, match="min_input_px"):
        RegionConfig(min_input_px=100)
    with pytest.raises(ValueError, match="prior_box"):
        region_window(np.array([0.0, np.nan, 1.0, 1.0]), 640, 480, RegionConfig())


class _FixedSizeDetector:
    """A detector that runs only at its own input size (an ONNX model exported at a fixed square)."""
    name = "fixed"
    class_names = ("handle",)
    input_size = 320
    any_input_size = False

    def predict(self, color, score_threshold=None, input_size=None):  # pragma: no cover - must not be called
        raise AssertionError("a fixed-size detector is not run on a window")


def test_a_detector_that_takes_one_size_is_left_to_the_whole_frame():
    assert detect_in_region(_FixedSizeDetector(), np.zeros((720, 1280, 3), np.uint8), np.array([600, 300, 660, 330.0])) is None


def test_the_shipped_detector_finds_the_handle_in_the_window_where_the_frame_pass_does():
    detector = load_default_detector()
    hits = 0
    for seed in range(6):
        result = simulate(7_000 + seed, SimConfig(background="clutter", textures=True, render_color="full"))
        truth = result.truth
        capture = result.capture
        color = np.asarray(capture.color)[0]
        intr = capture.intrinsics
        prior = PriorHandleDetector(truth.door, truth.face, intr, capture.camera_pose(0), 0.04).project_box()
        in_window = [d for d in detect_in_region(detector, color, prior) if d.class_name == "handle"]
        assert all(np.all(np.isfinite(d.box_xyxy)) for d in in_window)
        assert all(d.score >= detector.score_threshold for d in in_window)
        true_box = np.asarray(truth.box_xyxy)[0]
        if in_window and box_iou(np.asarray(in_window[0].box_xyxy), true_box) >= 0.5:
            hits += 1
    assert hits >= 5, f"the window pass boxed the true handle in {hits} of 6 frames"
