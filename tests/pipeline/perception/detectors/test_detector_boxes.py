"""Letterbox mapping, IoU and NMS on hand-made and seeded random boxes."""

import numpy as np
import pytest

from pipeline.perception.detectors.boxes import batched_nms, box_iou, downscale, letterbox, nms, select_detections


@pytest.mark.parametrize("height,width,size", [(480, 640, 320), (720, 1280, 320), (300, 200, 416), (50, 80, 320)])
def test_letterbox_round_trip_and_content(height, width, size):
    rng = np.random.default_rng(height + width)
    x0, y0 = int(rng.uniform(0, width * 0.5)), int(rng.uniform(0, height * 0.5))
    box = np.array([x0, y0, x0 + int(width * 0.3), y0 + int(height * 0.3)], dtype=float)
    image = np.zeros((height, width, 3), np.uint8)
    image[int(box[1]):int(box[3]), int(box[0]):int(box[2])] = 255
    padded, mapping = letterbox(image, size)
    assert padded.shape == (size, size, 3)
    mapped = mapping.to_input(box)[0]
    # The white rectangle lands where the mapping says (within interpolation blur).
    ys, xs = np.nonzero(padded[..., 0] > 127)
    found = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=float)
    assert np.abs(found - mapped).max() <= 1.5
    # Round trip back to original pixels.
    np.testing.assert_allclose(mapping.to_original(mapping.to_input(box))[0], box, atol=1e-9)
    # The padding is grey 114 and the image is centred.
    assert mapping.pad_x == (size - round(width * mapping.scale)) // 2
    assert mapping.pad_y == (size - round(height * mapping.scale)) // 2


def test_letterbox_rejects_bad_input():
    with pytest.raises(ValueError, match="image"):
        letterbox(np.zeros((10, 10), np.uint8), 32)
    with pytest.raises(ValueError, match="size"):
        letterbox(np.zeros((10, 10, 3), np.uint8), 0)


def test_box_iou_known_values():
    a = np.array([[0, 0, 10, 10]])
    b = np.array([[0, 0, 10, 10], [5, 0, 15, 10], [20, 20, 30, 30], [0, 0, 5, 5]])
    np.testing.assert_allclose(box_iou(a, b)[0], [1.0, 50 / 150, 0.0, 0.25])


def _reference_nms(boxes, scores, threshold):
    order = sorted(range(len(boxes)), key=lambda i: -scores[i])
    keep = []
    for i in order:
        if all(box_iou(boxes[i:i + 1], boxes[k:k + 1])[0, 0] <= threshold for k in keep):
            keep.append(i)
    return keep


def test_nms_hand_made():
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [50, 50, 60, 60], [0, 0, 10, 10.5]])
    scores = np.array([0.9, 0.8, 0.7, 0.95])
    keep = nms(boxes, scores, 0.5)
    # Box 3 (best) suppresses 0 and 1 (IoU > 0.5); box 2 is disjoint.
    assert keep.tolist() == [3, 2]
    assert nms(boxes, scores, 0.99).tolist() == [3, 0, 1, 2]


def test_nms_matches_reference_on_random_boxes():
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 100, (60, 2))
    boxes = np.concatenate([xy, xy + rng.uniform(5, 40, (60, 2))], axis=1)
    scores = rng.uniform(0, 1, 60)
    for threshold in (0.3, 0.5, 0.7):
        assert nms(boxes, scores, threshold).tolist() == _reference_nms(boxes, scores, threshold)


def test_batched_nms_keeps_other_classes():
    boxes = np.array([[0, 0, 10, 10], [0, 0, 10, 10], [0, 0, 10, 10]])
    scores = np.array([0.9, 0.8, 0.7])
    classes = np.array([0, 1, 0])
    assert sorted(batched_nms(boxes, scores, classes, 0.5).tolist()) == [0, 1]


def test_select_detections_threshold_multilabel_and_cap():
    boxes = np.array([[0, 0, 10, 10], [100, 100, 120, 120], [0, 0, 10, 10.2]])
    scores = np.array([[0.9, 0.6], [0.2, 0.1], [0.8, 0.05]])
    kept_boxes, kept_scores, kept_ids = select_detections(boxes, scores, 0.5, 0.5)
    # Box 0 as class 0 and class 1 (multi-label), box 2 suppressed by box 0 in class 0, box 1 too weak.
    assert kept_ids.tolist() == [0, 1]
    np.testing.assert_allclose(kept_scores, [0.9, 0.6])
    np.testing.assert_allclose(kept_boxes, boxes[[0, 0]])
    assert len(select_detections(boxes, scores, 0.0, 0.99, max_detections=2)[0]) == 2
    with pytest.raises(ValueError, match="class_scores"):
        select_detections(boxes, scores[:2], 0.5)


@pytest.mark.parametrize("height,width,size", [(720, 1280, 416), (480, 640, 416), (1280, 720, 416), (50, 80, 320)])
def test_rectangular_letterbox_pads_the_short_side_to_the_stride_only(height, width, size):
    rng = np.random.default_rng(height * width)
    x0, y0 = int(rng.uniform(0, width * 0.5)), int(rng.uniform(0, height * 0.5))
    box = np.array([x0, y0, x0 + int(width * 0.3), y0 + int(height * 0.3)], dtype=float)
    image = np.zeros((height, width, 3), np.uint8)
    image[int(box[1]):int(box[3]), int(box[0]):int(box[2])] = 255
    padded, mapping = letterbox(image, size, stride=32)
    new_h, new_w = round(height * mapping.scale), round(width * mapping.scale)
    assert max(padded.shape[:2]) == size
    assert padded.shape[0] % 32 == 0 and padded.shape[1] % 32 == 0
    assert padded.shape[0] - new_h < 32 and padded.shape[1] - new_w < 32  # no more than one stride of padding
    ys, xs = np.nonzero(padded[..., 0] > 127)
    found = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=float)
    assert np.abs(found - mapping.to_input(box)[0]).max() <= 1.5
    np.testing.assert_allclose(mapping.to_original(mapping.to_input(box))[0], box, atol=1e-9)
    assert (padded[:int(mapping.pad_y)] == 114).all()  # centred, grey
    if height == 720 and width == 1280:
        assert padded.shape[:2] == (256, 416)  # 16:9 at 416: 38 % fewer pixels than the square
    with pytest.raises(ValueError, match="stride"):
        letterbox(image, size, stride=30)


def test_downscale_is_close_to_area_averaging_and_keeps_pixel_centres():
    import cv2

    rng = np.random.default_rng(4)
    # a smooth photo-like image: blurred noise plus edges
    image = cv2.GaussianBlur(rng.integers(0, 255, (720, 1280, 3)).astype(np.uint8), (0, 0), 3)
    image[200:400, 300:700] = 240
    ours = downscale(image, 416, 234).astype(float)
    area = cv2.resize(image, (416, 234), interpolation=cv2.INTER_AREA).astype(float)
    assert ours.shape == area.shape
    assert np.abs(ours - area).mean() < 1.0
    # a bright square's centroid lands where a direct resize's pixel-centre mapping puts it
    dot = np.zeros((720, 1280, 3), np.uint8)
    dot[396:404, 636:644] = 255
    small = downscale(dot, 416, 234)[..., 0].astype(float)
    ys, xs = np.mgrid[0:234, 0:416]
    sx, sy = 416 / 1280, 234 / 720
    assert (small * xs).sum() / small.sum() == pytest.approx((639.5 + 0.5) * sx - 0.5, abs=0.05)  # index centroid 639.5
    assert (small * ys).sum() / small.sum() == pytest.approx((399.5 + 0.5) * sy - 0.5, abs=0.05)
    assert downscale(image, 1280, 720) is image  # same size: untouched
