"""The shipped TorchHandleDetector: loads by default, backends agree, boxes lie in the image, and its
handle AP50 on the DoorDetect validation split stays near the measured figure (docs/detector.md)."""

import os
from pathlib import Path

import numpy as np
import pytest

from pipeline.perception.detectors.base import DOORDETECT_CLASSES, HandleDetector
from pipeline.perception.detectors.dataset import list_ids, load_samples, resolve_data_dir, split_ids
from pipeline.perception.detectors.torch_detector import DEFAULT_WEIGHTS, TorchHandleDetector, load_default_detector

DATA = resolve_data_dir(None)


@pytest.fixture(scope="module")
def detector():
    return load_default_detector()


def test_shipped_weights_exist_and_are_small():
    assert DEFAULT_WEIGHTS.exists()
    assert DEFAULT_WEIGHTS.stat().st_size < 20e6


def test_default_detector_implements_the_interface(detector):
    assert isinstance(detector, HandleDetector)
    assert detector.name == "torch"
    assert detector.class_names == DOORDETECT_CLASSES
    assert detector.input_size == detector.metadata["input_size"] == 416
    assert detector.metadata["split"] == {"val_fraction": 0.15, "seed": 0}


def test_backends_agree(detector):
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (360, 640, 3), dtype=np.uint8)
    torch_backend = TorchHandleDetector(backend="torch", num_threads=1)
    boxes_o, scores_o, _ = detector._dense(image)
    boxes_t, scores_t, _ = torch_backend._dense(image)
    np.testing.assert_allclose(scores_o, scores_t, atol=1e-4)
    np.testing.assert_allclose(boxes_o, boxes_t, atol=0.05)


def test_rejects_bad_images_and_settings(detector):
    with pytest.raises(ValueError, match="color"):
        detector.detect(np.zeros((10, 10), np.uint8))
    with pytest.raises(ValueError, match="color"):
        detector.detect(np.zeros((10, 10, 3), np.float32))
    with pytest.raises(ValueError, match="score_threshold"):
        TorchHandleDetector(score_threshold=2.0)
    with pytest.raises(ValueError, match="weights_path"):
        TorchHandleDetector("/nonexistent/weights.pt")


def test_boxes_on_validation_images_lie_in_the_image(detector, doordetect):
    _, val_ids = split_ids(list_ids(doordetect), 0.15, seed=0)
    samples = load_samples(doordetect, val_ids[:8])
    n_boxes = 0
    for sample in samples:
        h, w = sample.image.shape[:2]
        detections = detector.detect(sample.image)
        for d in detections:
            x0, y0, x1, y1 = d.box_xyxy
            assert 0 <= x0 <= x1 <= w and 0 <= y0 <= y1 <= h
            assert detector.score_threshold <= d.score <= 1.0
            assert d.class_name in DOORDETECT_CLASSES
        n_boxes += len(detections)
        scores = [d.score for d in detections]
        assert scores == sorted(scores, reverse=True)
    assert n_boxes > 0


def test_onnx_sidecar_is_used_only_while_it_matches_the_weights(tmp_path):
    from handlenet_files import write_random_handlenet
    from pipeline.perception.detectors.torch_detector import write_onnx_sidecar

    weights = write_random_handlenet(tmp_path / "w.pt", seed=2, input_size=64)
    write_onnx_sidecar(weights)
    image = np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8)
    with_sidecar = TorchHandleDetector(weights, num_threads=1)
    assert with_sidecar.onnx_source == str(weights.with_suffix(".onnx"))
    # New weights under the same name: the stale sidecar must be ignored.
    write_random_handlenet(weights, seed=5, input_size=64)
    fresh = TorchHandleDetector(weights, num_threads=1)
    assert fresh.onnx_source == "exported at load"
    reference = TorchHandleDetector(weights, backend="torch", num_threads=1)
    np.testing.assert_allclose(fresh._dense(image)[1], reference._dense(image)[1], atol=1e-4)
    assert np.abs(with_sidecar._dense(image)[1] - reference._dense(image)[1]).max() > 1e-3


def test_input_size_override_runs_the_network_at_that_side(tmp_path):
    from handlenet_files import write_random_handlenet
    from pipeline.perception.detectors.torch_detector import write_onnx_sidecar

    weights = write_random_handlenet(tmp_path / "w.pt", seed=3, input_size=64)
    write_onnx_sidecar(weights)  # dynamic height and width: the 64-px network's sidecar serves any side
    image = np.random.default_rng(1).integers(0, 255, (72, 128, 3), dtype=np.uint8)
    onnx = TorchHandleDetector(weights, num_threads=1, input_size=96)
    assert onnx.input_size == 96 and onnx.onnx_source == str(weights.with_suffix(".onnx"))
    eager = TorchHandleDetector(weights, backend="torch", num_threads=1, input_size=96)
    dense_boxes, dense_scores, box = onnx._dense(image)
    # the rectangular letterbox: 128 x 72 -> 96 x 54, padded to 96 x 64 (a multiple of stride 32)
    assert (box.scale, box.pad_x, box.pad_y) == (0.75, 0.0, 5.0)
    assert len(dense_scores) == (12 * 8 + 6 * 4 + 3 * 2)  # cells at strides 8, 16, 32 of 96 x 64 px
    np.testing.assert_allclose(dense_scores, eager._dense(image)[1], atol=1e-4)
    assert TorchHandleDetector(weights, num_threads=1).onnx_source == str(weights.with_suffix(".onnx"))
    with pytest.raises(ValueError, match="input_size"):
        TorchHandleDetector(weights, num_threads=1, input_size=100)


def test_default_detector_uses_the_shipped_refiner_made_for_its_weights(detector):
    from pipeline.perception.detectors.refiner import DEFAULT_REFINER_WEIGHTS
    from pipeline.perception.detectors.torch_detector import file_sha256

    assert DEFAULT_REFINER_WEIGHTS.exists() and DEFAULT_REFINER_WEIGHTS.stat().st_size < 5e6
    assert detector.refiner is not None and detector.refiner.source == str(DEFAULT_REFINER_WEIGHTS)
    assert detector.refiner.metadata["detector_sha256"] == file_sha256(DEFAULT_WEIGHTS)
    assert TorchHandleDetector(refiner=None).refiner is None


def test_shipped_refiner_raises_handle_ap_on_the_validation_split(detector, doordetect):
    from pipeline.perception.detectors.metrics import ImageBoxes, evaluate_detections

    _, val_ids = split_ids(list_ids(doordetect), 0.15, seed=0)
    samples = load_samples(doordetect, val_ids)
    refiner = detector.refiner
    runs = {"stage1": [], "two_stage": []}
    try:
        for sample in samples:
            dense = detector._dense(sample.image)  # the network once, both selections on it
            detector.refiner = None
            runs["stage1"].append(ImageBoxes(*_reorder(detector._select(sample.image, *dense, 0.001))))
            detector.refiner = refiner
            runs["two_stage"].append(ImageBoxes(*_reorder(detector._select(sample.image, *dense, 0.001))))
    finally:
        detector.refiner = refiner
    truths = [ImageBoxes(s.boxes, s.class_ids) for s in samples]
    ap = {k: evaluate_detections(v, truths, detector.class_names).by_name("handle") for k, v in runs.items()}
    # Measured (22 Dec 2026, the shipped pair, 148 validation images): handle AP50 0.351 -> 0.448, AP50:95
    # 0.094 -> 0.141 (docs/detector.md); the evaluation is deterministic, so the floors sit just below
    assert ap["two_stage"].ap50 >= 0.43 and ap["two_stage"].ap50_95 >= 0.13, ap
    assert ap["stage1"].ap50 >= 0.33, ap
    assert ap["two_stage"].ap50 > ap["stage1"].ap50 + 0.08
    assert ap["two_stage"].ap50_95 > ap["stage1"].ap50_95 + 0.03


def _reorder(selected):
    boxes, scores, ids = selected
    return boxes, ids, scores
