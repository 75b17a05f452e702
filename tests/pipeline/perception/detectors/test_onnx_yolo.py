"""OnnxYoloDetector on real ONNX files: our own network exported in both YOLO layouts, and a
hand-built YOLOv8-layout graph with known boxes."""

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from handlenet_files import write_random_handlenet
from pipeline.perception.detectors.base import DOORDETECT_CLASSES
from pipeline.perception.detectors.boxes import letterbox
from pipeline.perception.detectors.onnx_yolo import OnnxYoloDetector, decode_yolo_output
from pipeline.perception.detectors.torch_detector import TorchHandleDetector


@pytest.fixture(scope="module")
def torch_detector(tmp_path_factory):
    path = write_random_handlenet(tmp_path_factory.mktemp("w") / "random.pt", seed=3)
    return TorchHandleDetector(path, score_threshold=0.4, backend="torch")


@pytest.mark.parametrize("layout", ["v8", "v5"])
def test_exported_handlenet_loads_back_with_same_boxes(torch_detector, tmp_path, layout):
    onnx_path = torch_detector.export_onnx(tmp_path / f"handlenet_{layout}.onnx", layout=layout)
    model = onnx.load(str(onnx_path))
    out_shape = [d.dim_value for d in model.graph.output[0].type.tensor_type.shape.dim]
    size = torch_detector.input_size
    n_cells = sum((size // s) ** 2 for s in (8, 16, 32))
    assert out_shape == ([1, 8, n_cells] if layout == "v8" else [1, n_cells, 9])
    detector = OnnxYoloDetector(onnx_path, DOORDETECT_CLASSES, score_threshold=0.4, iou_threshold=0.5)
    assert detector.input_size == size
    # Square noise: no padding, whose identical cells would tie scores and make the order arbitrary.
    image = np.random.default_rng(1).integers(0, 255, (600, 600, 3), dtype=np.uint8)
    ref_boxes, ref_scores, ref_ids = torch_detector.predict(image)
    boxes, scores, ids = detector.predict(image)
    assert len(ref_boxes) > 3
    assert detector.layout == layout
    # Same final detections (as a set: near-tied scores of an untrained net may swap order).
    assert len(boxes) == len(ref_boxes)
    for box, score, class_id in zip(boxes, scores, ids):
        same = (ref_ids == class_id) & (np.abs(ref_boxes - box).max(axis=1) < 0.05)
        assert same.any() and np.abs(ref_scores[same] - score).min() < 1e-4
    # And the same dense predictions before NMS.
    from pipeline.perception.detectors.boxes import letterbox
    padded, _ = letterbox(image, size)
    raw = detector._session.run(None, {"images": padded.transpose(2, 0, 1)[None].astype(np.float32) / 255})[0]
    dense_boxes, dense_scores, _ = decode_yolo_output(raw, 4)
    ref_dense_boxes, ref_dense_scores, _ = torch_detector._dense(image)
    np.testing.assert_allclose(dense_scores, ref_dense_scores, atol=1e-4)
    np.testing.assert_allclose(dense_boxes, ref_dense_boxes, atol=0.05)
    dets = detector.detect(image)
    assert [d.class_name for d in dets] == [DOORDETECT_CLASSES[i] for i in ids]


def _constant_yolo_model(path, rows: np.ndarray, input_size: int):
    """An ONNX graph whose output is the constant ``rows`` (plus 0 x the input, so it is used)."""
    const = helper.make_tensor("rows", TensorProto.FLOAT, rows.shape, rows.astype(np.float32).ravel())
    nodes = [
        helper.make_node("Constant", [], ["c"], value=const),
        helper.make_node("ReduceSum", ["images"], ["s"], keepdims=0),
        helper.make_node("Mul", ["s", "zero"], ["z"]),
        helper.make_node("Add", ["c", "z"], ["output0"]),
    ]
    graph = helper.make_graph(
        nodes, "constant_yolo",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, input_size, input_size])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(rows.shape))],
        initializer=[helper.make_tensor("zero", TensorProto.FLOAT, [], [0.0])])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(path))
    return path


def test_hand_built_v8_and_v5_graphs_decode_to_known_boxes(tmp_path):
    size, classes = 64, ("door", "handle")
    # Input-pixel boxes (cx, cy, w, h): A handle, B overlapping A (same class, lower), C a door.
    cxcywh = np.array([[20, 30, 10, 8], [21, 30, 10, 8], [40, 32, 30, 50]], dtype=float)
    cls = np.array([[0.1, 0.9], [0.05, 0.7], [0.8, 0.1]])
    v8 = np.concatenate([cxcywh, cls], axis=1).T[None]  # (1, 6, 3)
    detector = OnnxYoloDetector(_constant_yolo_model(tmp_path / "v8.onnx", v8, size), classes,
                                score_threshold=0.5, iou_threshold=0.5)
    # A 128 x 64 image letterboxes at scale 0.5 with 16 px of padding above and below.
    image = np.zeros((64, 128, 3), np.uint8)
    _, mapping = letterbox(image, size)
    assert (mapping.scale, mapping.pad_x, mapping.pad_y) == (0.5, 0.0, 16.0)
    boxes, scores, ids = detector.predict(image)
    assert ids.tolist() == [1, 0]  # B suppressed by A
    np.testing.assert_allclose(scores, [0.9, 0.8], atol=1e-6)
    expected_a = np.array([15, 26 - 16, 25, 34 - 16]) / 0.5
    expected_c = np.clip(np.array([25, 7 - 16, 55, 57 - 16]) / 0.5, 0, [128, 64, 128, 64])
    np.testing.assert_allclose(boxes, [expected_a, expected_c], atol=1e-4)

    # YOLOv5 layout: score = objectness x class probability.
    objectness = np.array([[1.0], [1.0], [0.5]])
    v5 = np.concatenate([cxcywh, objectness, cls], axis=1)[None]  # (1, 3, 7)
    detector5 = OnnxYoloDetector(_constant_yolo_model(tmp_path / "v5.onnx", v5, size), classes,
                                 score_threshold=0.3, iou_threshold=0.5)
    boxes5, scores5, ids5 = detector5.predict(image)
    assert ids5.tolist() == [1, 0]
    np.testing.assert_allclose(scores5, [0.9, 0.4], atol=1e-6)
    np.testing.assert_allclose(boxes5, [expected_a, expected_c], atol=1e-4)


def test_decode_rejects_unknown_layouts():
    with pytest.raises(ValueError, match="output"):
        decode_yolo_output(np.zeros((1, 7, 11)), num_classes=4)
    with pytest.raises(ValueError, match="layout"):
        decode_yolo_output(np.zeros((1, 100, 9)), num_classes=4, layout="v9")
    with pytest.raises(ValueError, match="path"):
        OnnxYoloDetector("/nonexistent/model.onnx", DOORDETECT_CLASSES)
