"""The torch-free runtime (runtime.py): the ONNX sidecars give the torch detector's boxes, stale or
mismatched sidecars are refused (the caller falls back to torch), and the shipped detector loads
without importing torch."""

import json
import subprocess
import sys

import numpy as np
import pytest

from pipeline.perception.detectors.refiner import save_refiner, write_refiner_sidecar
from pipeline.perception.detectors.runtime import (CONFIG_KEY, DETECTOR_SHA_KEY, SHA_KEY, RuntimeHandleDetector,
                                                   file_sha256, load_runtime_detector)
from pipeline.perception.detectors.torch_detector import TorchHandleDetector, write_onnx_sidecar


def _random_refiner(seed=0):
    from test_refiner import _random_refiner as make

    return make(seed)


def _files(tmp_path, seed=1):
    from handlenet_files import write_random_handlenet

    weights = write_random_handlenet(tmp_path / "w.pt", seed=seed, input_size=128)
    write_onnx_sidecar(weights)
    refiner = tmp_path / "r.pt"
    save_refiner(refiner, _random_refiner(seed), {"detector_sha256": file_sha256(weights)})
    write_refiner_sidecar(refiner)
    return weights, refiner


def test_sidecars_give_the_torch_detectors_boxes(tmp_path):
    weights, refiner = _files(tmp_path)
    fast = load_runtime_detector(weights, refiner, num_threads=1)
    assert isinstance(fast, RuntimeHandleDetector) and fast.refiner is not None
    slow = TorchHandleDetector(weights, refiner=refiner, num_threads=1, max_detections=100)
    image = np.random.default_rng(4).integers(0, 255, (180, 320, 3), dtype=np.uint8)
    b0, s0, c0 = slow.predict(image, score_threshold=0.415)
    b1, s1, c1 = fast.predict(image, score_threshold=0.415)
    handle = slow.class_names.index("handle")
    assert len(b0) > 0 and (c0 == handle).any()
    np.testing.assert_array_equal(c1, c0)
    np.testing.assert_allclose(b1, b0, atol=1e-3)
    np.testing.assert_allclose(s1, s0, atol=1e-5)
    assert [d.class_name for d in fast.detect(image)] == [d.class_name for d in slow.detect(image)]
    with pytest.raises(ValueError, match="score_threshold"):
        load_runtime_detector(weights, refiner, score_threshold=1.5, num_threads=1)
    with pytest.raises(ValueError, match="color"):
        fast.predict(np.zeros((10, 10), np.uint8))


def test_stale_or_mismatched_sidecars_are_refused(tmp_path):
    from handlenet_files import write_random_handlenet

    weights, refiner = _files(tmp_path)
    assert load_runtime_detector(weights, refiner, num_threads=1) is not None
    # the refiner's sidecar is from other refiner weights: stale
    save_refiner(refiner, _random_refiner(7), {"detector_sha256": file_sha256(weights)})
    assert load_runtime_detector(weights, refiner, num_threads=1) is None
    write_refiner_sidecar(refiner)
    assert load_runtime_detector(weights, refiner, num_threads=1) is not None
    # new HandleNet weights under the same name: its sidecar is stale
    write_random_handlenet(weights, seed=9, input_size=128)
    assert load_runtime_detector(weights, refiner, num_threads=1) is None
    # fresh HandleNet sidecar, but the refiner was trained on the old weights: refused too
    write_onnx_sidecar(weights)
    assert load_runtime_detector(weights, refiner, num_threads=1) is None
    # no refiner at all: HandleNet alone
    alone = load_runtime_detector(weights, tmp_path / "none.pt", num_threads=1)
    assert alone is not None and alone.refiner is None
    # no sidecar: None
    weights.with_suffix(".onnx").unlink()
    assert load_runtime_detector(weights, tmp_path / "none.pt", num_threads=1) is None


def test_shipped_sidecars_match_the_shipped_weights_and_load_without_torch():
    import onnx

    from pipeline.perception.detectors.runtime import WEIGHTS_DIR

    net_meta = {p.key: p.value for p in onnx.load(str(WEIGHTS_DIR / "handlenet.onnx")).metadata_props}
    ref_meta = {p.key: p.value for p in onnx.load(str(WEIGHTS_DIR / "handle_refiner.onnx")).metadata_props}
    assert net_meta[SHA_KEY] == file_sha256(WEIGHTS_DIR / "handlenet.pt")
    assert ref_meta[SHA_KEY] == file_sha256(WEIGHTS_DIR / "handle_refiner.pt")
    assert ref_meta[DETECTOR_SHA_KEY] == net_meta[SHA_KEY]
    assert json.loads(net_meta[CONFIG_KEY])["input_size"] == 416
    for name in ("handlenet.onnx", "handle_refiner.onnx"):
        assert (WEIGHTS_DIR / name).stat().st_size < 20e6
    code = ("import sys; from pipeline.perception.detectors.shipped import load_default_detector as f; "
            "d = f(); print(type(d).__name__, d.refiner is not None, 'torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["RuntimeHandleDetector", "True", "False"]

