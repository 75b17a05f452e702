"""The prior detector boxes the projected mapped handle; the box covers the rendered handle."""

import numpy as np
import pytest

from perception_scenes import make_scene, render_depth, intrinsics_K
from pipeline.perception.detectors import PriorHandleDetector, widen_box


@pytest.mark.parametrize("handle_type", ["lever", "knob", "pull_bar", "push_bar"])
def test_prior_box_covers_the_true_handle(handle_type):
    scene = make_scene(handle_type, distance=0.7, noise=False)
    X_WC = scene.capture.camera_pose(0)
    det = PriorHandleDetector(scene.door, scene.face, scene.capture.intrinsics, X_WC, uncertainty_m=0.0)
    (d,) = det.detect(scene.capture.color[0])
    assert d.class_name == "handle" and d.score == 1.0
    with_handle = scene.capture.depth_m(0)  # exact ray cast, quantised to 1 mm
    without = render_depth(scene.door, X_WC, intrinsics_K(), handle_present=False)
    rows, cols = np.nonzero(np.abs(with_handle - without) > 0.002)
    tight = np.array([cols.min(), rows.min(), cols.max() + 1, rows.max() + 1], float)
    # exact geometry, no margin: the outline sample covers the truth to within two pixels
    assert d.box_xyxy[0] <= tight[0] + 2 and d.box_xyxy[1] <= tight[1] + 2
    assert d.box_xyxy[2] >= tight[2] - 2 and d.box_xyxy[3] >= tight[3] - 2
    # and is not much larger than it
    area = lambda b: (b[2] - b[0]) * (b[3] - b[1])  # noqa: E731
    assert area(d.box_xyxy) < 2.0 * area(tight)


def test_uncertainty_grows_the_box_and_widen_clips():
    scene = make_scene("lever", noise=False, distance=0.7)
    args = (scene.door, scene.face, scene.capture.intrinsics, scene.capture.camera_pose(0))
    small = PriorHandleDetector(*args, uncertainty_m=0.0).project_box()
    big = PriorHandleDetector(*args, uncertainty_m=0.03).project_box()
    assert big[0] < small[0] and big[1] < small[1] and big[2] > small[2] and big[3] > small[3]
    wide = widen_box(small, 5, scene.capture.width, scene.capture.height)
    np.testing.assert_allclose(wide, small + np.array([-5, -5, 5, 5]))
    np.testing.assert_allclose(widen_box(np.array([2.0, 3.0, 630.0, 355.0]), 10, 640, 360), [0, 0, 640, 360])


def test_handle_behind_camera_gives_no_box():
    scene = make_scene("lever", noise=False, distance=0.7)
    X_WC = scene.capture.camera_pose(0).copy()
    X_WC[:3, :2] *= -1  # turn the camera around (rotation by pi about its y axis)
    X_WC[:3, 2] *= -1
    X_WC[:3, 0] *= -1
    det = PriorHandleDetector(scene.door, scene.face, scene.capture.intrinsics, X_WC)
    assert det.detect(None) == []


def test_missing_face_raises():
    scene = make_scene("lever", noise=False, distance=0.7)
    det = PriorHandleDetector(scene.door, "-y", scene.capture.intrinsics, scene.capture.camera_pose(0))
    with pytest.raises(ValueError, match="face"):
        det.detect(None)
