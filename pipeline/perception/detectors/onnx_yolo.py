"""``OnnxYoloDetector``: a YOLOv5 or YOLOv8 ONNX export a user brings, run through onnxruntime.

Both common output layouts are decoded:

- YOLOv5 (and v7): ``(1, N, 5 + C)`` rows ``cx, cy, w, h, objectness, class scores``; a box's
  class score is objectness x class probability;
- YOLOv8 (and v11): ``(1, 4 + C, N)`` rows ``cx, cy, w, h, class scores`` (no objectness).

Boxes are in input pixels (the Ultralytics convention). The image is letterboxed (grey 114,
centred) to the model's square input, fed as RGB float in [0, 1] NCHW, and the boxes are mapped
back after per-class NMS.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .base import Detection, detections_from_arrays
from .boxes import letterbox, select_detections

__all__ = ["OnnxYoloDetector", "decode_yolo_output"]


def decode_yolo_output(output: np.ndarray, num_classes: int, layout: str | None = None
                       ) -> tuple[np.ndarray, np.ndarray, str]:
    """Raw YOLO output -> (boxes_xyxy (N, 4) input px, class scores (N, C), layout used).

    output: (1, N, 5 + C) for "v5" or (1, 4 + C, N) for "v8"; ``layout=None`` tells them apart
    by which axis has 5 + C or 4 + C entries.
    """
    out = np.asarray(output, dtype=np.float32)
    if out.ndim == 3:
        if out.shape[0] != 1:
            raise ValueError(f"output: expected batch size 1, got shape {out.shape}")
        out = out[0]
    if out.ndim != 2:
        raise ValueError(f"output: expected (1, N, 5+C) or (1, 4+C, N), got shape {np.shape(output)}")
    if layout is None:
        if out.shape[1] == 5 + num_classes:
            layout = "v5"
        elif out.shape[0] == 4 + num_classes:
            layout = "v8"
        elif out.shape[1] == 4 + num_classes:  # a v8 head exported already transposed
            layout = "v8t"
        else:
            raise ValueError(f"output: shape {out.shape} fits neither YOLOv5 (N, {5 + num_classes}) "
                             f"nor YOLOv8 ({4 + num_classes}, N) for {num_classes} classes")
    if layout == "v5":
        if out.shape[1] != 5 + num_classes:
            raise ValueError(f"output: v5 layout needs (N, {5 + num_classes}), got {out.shape}")
        rows, scores = out, out[:, 5:] * out[:, 4:5]
    elif layout in ("v8", "v8t"):
        rows = out.T if layout == "v8" else out
        if rows.shape[1] != 4 + num_classes:
            raise ValueError(f"output: v8 layout needs ({4 + num_classes}, N), got {out.shape}")
        scores = rows[:, 4:]
        layout = "v8"
    else:
        raise ValueError(f"layout: expected 'v5', 'v8' or None, got {layout!r}")
    cxcy, wh = rows[:, :2], rows[:, 2:4]
    return np.concatenate([cxcy - wh / 2, cxcy + wh / 2], axis=1), scores, layout


class OnnxYoloDetector:
    """HandleDetector over a YOLOv5/YOLOv8 ONNX model.

    path: the .onnx file; class_names: the model's classes in output order (e.g.
    DOORDETECT_CLASSES); score_threshold, iou_threshold: as usual; input_size: square input
    side [px] when the model's input is dynamic (else read from the model); layout: "v5", "v8"
    or None (detect); num_threads: onnxruntime intra-op threads.
    """

    name = "onnx"

    def __init__(self, path: str | Path, class_names: tuple[str, ...] | list[str],
                 score_threshold: float = 0.25, iou_threshold: float = 0.45, input_size: int = 640,
                 layout: str | None = None, num_threads: int = 2, max_detections: int = 100) -> None:
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.exists():
            raise ValueError(f"path: no ONNX model at {self.path}")
        self.class_names = tuple(class_names)
        if not self.class_names:
            raise ValueError("class_names: at least one class name is needed")
        if not 0.0 <= score_threshold <= 1.0:
            raise ValueError(f"score_threshold: must be in [0, 1], got {score_threshold}")
        if layout not in (None, "v5", "v8"):
            raise ValueError(f"layout: expected 'v5', 'v8' or None, got {layout!r}")
        self.score_threshold = float(score_threshold)
        self.iou_threshold = float(iou_threshold)
        self.max_detections = int(max_detections)
        self.layout = layout
        options = ort.SessionOptions()
        options.intra_op_num_threads = int(num_threads)
        options.inter_op_num_threads = 1
        options.log_severity_level = 3
        self._session = ort.InferenceSession(str(self.path), options, providers=["CPUExecutionProvider"])
        model_input = self._session.get_inputs()[0]
        self._input_name = model_input.name
        shape = list(model_input.shape)
        if len(shape) != 4:
            raise ValueError(f"path: model input must be (1, 3, H, W), got {shape}")
        h, w = shape[2], shape[3]
        if isinstance(h, int) and isinstance(w, int):
            if h != w:
                raise ValueError(f"path: only square inputs are supported, model has {h}x{w}")
            self.input_size = h
        else:
            self.input_size = int(input_size)

    def predict(self, color: np.ndarray, score_threshold: float | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """color (H, W, 3) uint8 RGB -> (boxes (K, 4) original px, scores (K,), class_ids (K,))."""
        if not isinstance(color, np.ndarray) or color.ndim != 3 or color.shape[2] != 3 or color.dtype != np.uint8:
            raise ValueError(f"color: expected an (H, W, 3) uint8 RGB image, got "
                             f"{getattr(color, 'shape', type(color))} {getattr(color, 'dtype', '')}")
        image, box = letterbox(color, self.input_size)
        batch = np.ascontiguousarray(image.transpose(2, 0, 1)[None], dtype=np.float32) / np.float32(255.0)
        output = self._session.run(None, {self._input_name: batch})[0]
        boxes, scores, self.layout = decode_yolo_output(output, len(self.class_names), self.layout)
        threshold = self.score_threshold if score_threshold is None else score_threshold
        kept_boxes, kept_scores, kept_ids = select_detections(boxes, scores, threshold, self.iou_threshold,
                                                              self.max_detections)
        return box.to_original(kept_boxes), kept_scores, kept_ids

    def detect(self, color: np.ndarray) -> list[Detection]:
        boxes, scores, ids = self.predict(color)
        return detections_from_arrays(boxes, scores, ids, self.class_names)
