"""The shipped ImageNet-pretrained network (``network="lite0"``): small float16 weights, an ONNX
sidecar that matches them and gives the torch boxes, the recorded pretrained source, and its handle
AP50 on the held-out DoorDetect splits near the measured figures (docs/detector.md)."""

import numpy as np
import pytest

from pipeline.perception.detectors.dataset import list_ids, load_samples, split_ids_with_test
from pipeline.perception.detectors.metrics import ImageBoxes, evaluate_detections
from pipeline.perception.detectors.runtime import RuntimeHandleDetector, shipped_network_files
from pipeline.perception.detectors.shipped import load_default_detector
from pipeline.perception.detectors.torch_detector import TorchHandleDetector, load_handlenet

WEIGHTS, _ = shipped_network_files("lite0")


@pytest.fixture(scope="module")
def lite0():
    return load_default_detector(network="lite0")


def test_the_weights_are_small_float16_from_imagenet_and_the_sidecar_is_used(lite0):
    assert WEIGHTS.stat().st_size < 20e6 and WEIGHTS.with_suffix(".onnx").stat().st_size < 20e6
    net, meta = load_handlenet(WEIGHTS)
    assert net.config.backbone == "efficientnet_lite0" and net.config.neck == "pan" and net.config.input_size == 640
    assert meta["stored_as"] == "float16" and meta["pretrained"]["source"].startswith("PyPI efficientnet-lite0")
    assert meta["n_test"] == 99 and meta["split"]["test_fraction"] == 0.1
    assert isinstance(lite0, RuntimeHandleDetector)  # the sidecar matched: no torch at load
    assert lite0.refiner is None  # the residual network's refiner learnt another network's boxes


def test_the_sidecar_gives_the_torch_boxes(lite0, doordetect):
    image = load_samples(doordetect, list_ids(doordetect)[:1])[0].image
    eager = TorchHandleDetector(WEIGHTS, backend="torch", num_threads=1)
    (b_onnx, s_onnx, c_onnx) = lite0.predict(image, score_threshold=0.05)
    (b_torch, s_torch, c_torch) = eager.predict(image, score_threshold=0.05)
    assert len(s_onnx) == len(s_torch) > 0
    np.testing.assert_allclose(s_onnx, s_torch, atol=2e-3)
    np.testing.assert_allclose(b_onnx, b_torch, atol=0.5)
    np.testing.assert_array_equal(c_onnx, c_torch)


@pytest.mark.parametrize("split, floor", [("val", 0.30), ("test", 0.24)])
def test_handle_ap50_on_the_held_out_splits(lite0, doordetect, split, floor):
    train, val, test = split_ids_with_test(list_ids(doordetect), 0.15, 0.10, seed=0)
    samples = load_samples(doordetect, val if split == "val" else test)
    predictions = [ImageBoxes(*_reordered(lite0.predict(s.image, score_threshold=0.001))) for s in samples]
    truths = [ImageBoxes(s.boxes, s.class_ids) for s in samples]
    handle = evaluate_detections(predictions, truths, lite0.class_names).by_name("handle")
    # Measured 22 Dec 2026 with eval-detector (docs/detector.md): val 0.320, test 0.258; deterministic,
    # so the floors sit just below.
    assert handle.ap50 >= floor, handle


def _reordered(predicted):
    boxes, scores, class_ids = predicted
    return boxes, class_ids, scores
