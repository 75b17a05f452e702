"""DarknetYoloDetector on a Darknet cfg + binary weights written here, against a numpy reference."""

import numpy as np
import pytest

import darknet_files
from pipeline.perception.detectors.base import DOORDETECT_CLASSES
from pipeline.perception.detectors.boxes import select_detections
from pipeline.perception.detectors.darknet import DarknetYoloDetector, load_darknet, parse_darknet_cfg


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    return darknet_files.write_model(tmp_path_factory.mktemp("darknet"), seed=0)


@pytest.mark.parametrize("engine", ["cv2", "torch"])
def test_tiny_yolo_matches_numpy_reference(tiny_model, engine):
    cfg, weights, params = tiny_model
    detector = DarknetYoloDetector(cfg, weights, DOORDETECT_CLASSES, score_threshold=0.3, engine=engine)
    assert (detector.input_width, detector.input_height) == (32, 32)
    image = np.random.default_rng(1).integers(0, 255, (32, 32, 3), dtype=np.uint8)
    rows = detector.raw_output(image)
    reference = darknet_files.reference_output(image, params)
    assert rows.shape == reference.shape == (16 * 16 * 3, 9)
    np.testing.assert_allclose(rows, reference, rtol=1e-4, atol=1e-5)


def test_detector_boxes_follow_reference_decoding(tiny_model):
    cfg, weights, params = tiny_model
    detector = DarknetYoloDetector(cfg, weights, DOORDETECT_CLASSES, score_threshold=0.3, iou_threshold=0.45)
    # A 96 x 64 image is stretched to 32 x 32 (no letterbox, as cv2.dnn users do).
    image = np.random.default_rng(2).integers(0, 255, (64, 96, 3), dtype=np.uint8)
    import cv2
    small = cv2.resize(image, (32, 32), interpolation=cv2.INTER_LINEAR)
    reference = darknet_files.reference_output(small, params)
    cx, cy, w, h = reference[:, 0] * 96, reference[:, 1] * 64, reference[:, 2] * 96, reference[:, 3] * 64
    ref_boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
    kb, ks, kc = select_detections(ref_boxes, reference[:, 5:], 0.3, 0.45)
    kb[:, [0, 2]] = kb[:, [0, 2]].clip(0, 96)
    kb[:, [1, 3]] = kb[:, [1, 3]].clip(0, 64)
    boxes, scores, ids = detector.predict(image)
    assert len(boxes) > 0
    np.testing.assert_array_equal(ids, kc)
    np.testing.assert_allclose(scores, ks, atol=1e-4)
    np.testing.assert_allclose(boxes, kb, atol=1e-2)


YOLOV3_TINY_LIKE = """[net]
width=64
height=64
channels=3

[convolutional]
batch_normalize=1
filters=8
size=3
stride=1
pad=1
activation=leaky

[maxpool]
size=2
stride=2

[convolutional]
batch_normalize=1
filters=16
size=3
stride=1
pad=1
activation=leaky

[maxpool]
size=2
stride=1

[convolutional]
batch_normalize=1
filters=16
size=1
stride=1
pad=1
activation=leaky

[shortcut]
from=-2
activation=linear

[convolutional]
size=1
stride=1
pad=1
filters=18
activation=linear

[yolo]
mask=3,4,5
anchors=4,4, 8,8, 12,12, 16,16, 24,24, 32,32
classes=1
num=6

[route]
layers=-4

[upsample]
stride=2

[route]
layers=-1,0

[convolutional]
size=1
stride=1
pad=1
filters=18
activation=linear

[yolo]
mask=0,1,2
anchors=4,4, 8,8, 12,12, 16,16, 24,24, 32,32
classes=1
num=6
"""


def _write_weights(path, net, seed, truncate=0):
    rng = np.random.default_rng(seed)
    values = []
    for layer, kind, extra in zip(net.layers, net.kinds, net.params):
        if kind != "convolutional":
            continue
        conv = layer[0]
        n = conv.out_channels
        if extra["batch_normalize"]:
            values += [rng.normal(0, 0.1, n), rng.uniform(0.5, 1.5, n), rng.normal(0, 0.1, n), rng.uniform(0.5, 1.5, n)]
        else:
            values.append(rng.normal(0, 0.3, n))
        values.append(rng.normal(0, 0.3, conv.weight.numel()))
    flat = np.concatenate(values).astype(np.float32)
    with open(path, "wb") as fh:
        np.array([0, 2, 5], dtype=np.int32).tofile(fh)
        np.array([12345], dtype=np.uint64).tofile(fh)
        flat[:len(flat) - truncate].tofile(fh)


def test_tiny_v3_layers_run_identically_in_cv2_and_torch(tmp_path):
    cfg = tmp_path / "tiny3.cfg"
    cfg.write_text(YOLOV3_TINY_LIKE)
    sections = parse_darknet_cfg(cfg)
    assert [s[0] for s in sections][:3] == ["net", "convolutional", "maxpool"]
    from pipeline.perception.detectors.darknet import DarknetNet
    weights = tmp_path / "tiny3.weights"
    _write_weights(weights, DarknetNet(sections), seed=4)
    image = np.random.default_rng(5).integers(0, 255, (64, 64, 3), dtype=np.uint8)
    rows_cv2 = DarknetYoloDetector(cfg, weights, ["handle"], engine="cv2").raw_output(image)
    rows_torch = DarknetYoloDetector(cfg, weights, ["handle"], engine="torch").raw_output(image)
    # Two YOLO layers: 32x32 cells (a stride-2 pool, then a stride-1 pool that keeps the size)
    # and 64x64 after upsampling.
    assert rows_cv2.shape == ((32 * 32 + 64 * 64) * 3, 6)
    np.testing.assert_allclose(rows_cv2, rows_torch, rtol=1e-4, atol=1e-5)
    assert (rows_cv2[:, 4] >= 0).all() and (rows_cv2[:, 4] <= 1).all()
    assert (rows_cv2[:, 5] <= rows_cv2[:, 4] + 1e-6).all()  # class score = objectness x probability

    truncated = tmp_path / "short.weights"
    _write_weights(truncated, DarknetNet(sections), seed=4, truncate=10)
    with pytest.raises(ValueError, match="weights"):
        load_darknet(cfg, truncated)


def test_bad_cfg_and_class_count_are_reported(tmp_path, tiny_model):
    cfg, weights, _ = tiny_model
    with pytest.raises(ValueError, match="class_names"):
        DarknetYoloDetector(cfg, weights, ["door", "handle"])
    bad = tmp_path / "bad.cfg"
    bad.write_text("[convolutional]\nfilters=3\n")
    with pytest.raises(ValueError, match="cfg"):
        parse_darknet_cfg(bad)
    with pytest.raises(ValueError, match="weights"):
        DarknetYoloDetector(cfg, tmp_path / "missing.weights", DOORDETECT_CLASSES)
