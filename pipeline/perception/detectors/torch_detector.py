"""``TorchHandleDetector``: doorkit's own learned detector (HandleNet, trained here, weights shipped).

The image is letterboxed to the network's square input (416 px for the shipped weights), the
network predicts class scores and boxes per cell at strides 8/16/32, and per-class NMS keeps the
final boxes, mapped back to the original image. Handle boxes then go through the second stage
(refiner.py), which re-boxes and re-scores each on a crop of the original image. On the CPU both
networks run through onnxruntime by default (HandleNet from its ONNX sidecar, else exported at
load): about 4x faster than eager torch for these small nets.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import warnings
from pathlib import Path

import numpy as np
import torch

from .base import Detection, detections_from_arrays
from .boxes import letterbox, select_detections
from .model import DetectorConfig, HandleNet, YoloLayoutExport

__all__ = ["TorchHandleDetector", "load_default_detector", "DEFAULT_WEIGHTS", "load_handlenet",
           "write_onnx_sidecar"]

DEFAULT_WEIGHTS = Path(__file__).resolve().parent / "weights" / "handlenet.pt"
WEIGHTS_FORMAT = "doorkit-handlenet-v1"


def load_handlenet(weights_path: str | Path) -> tuple[HandleNet, dict]:
    """Build HandleNet from a weights file written by ``doorkit train-detector``.

    Returns the network in eval mode and the file's metadata (training provenance, val metrics).
    """
    path = Path(weights_path)
    if not path.exists():
        raise ValueError(f"weights_path: no weights file at {path}")
    # TorchVersion: older files recorded torch.__version__ unconverted in their metadata.
    with torch.serialization.safe_globals([torch.torch_version.TorchVersion]):
        blob = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(blob, dict) or blob.get("format") != WEIGHTS_FORMAT:
        raise ValueError(f"weights_path: {path} is not a {WEIGHTS_FORMAT} weights file")
    net = HandleNet(DetectorConfig.from_dict(blob["config"]))
    net.load_state_dict(blob["state_dict"])
    return net.eval(), dict(blob.get("metadata", {}))


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _export_onnx_bytes(net: HandleNet, layout: str) -> bytes:
    buffer = io.BytesIO()
    size = net.config.input_size
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(YoloLayoutExport(net, layout), torch.zeros(1, 3, size, size), buffer,
                          input_names=["images"], output_names=["output0"], opset_version=17, dynamo=False)
    return buffer.getvalue()


def write_onnx_sidecar(weights_path: str | Path) -> Path:
    """Write ``<weights>.onnx`` (YOLOv5 layout, BN folded) beside a weights file, tagged with the
    weights' SHA-256 so a detector uses it only while it matches; saves the export at load time."""
    import onnx

    weights_path = Path(weights_path)
    net, _ = load_handlenet(weights_path)
    model = onnx.load_from_string(_export_onnx_bytes(_fuse_conv_bn(net), "v5"))
    entry = model.metadata_props.add()
    entry.key, entry.value = "doorkit_weights_sha256", file_sha256(weights_path)
    out = weights_path.with_suffix(".onnx")
    onnx.save(model, str(out))
    return out


def _fuse_conv_bn(net: torch.nn.Module) -> torch.nn.Module:
    """Fold each BatchNorm into the convolution before it (inference only)."""
    for module in net.modules():
        if isinstance(module, torch.nn.Sequential) and len(module) >= 2 \
                and isinstance(module[0], torch.nn.Conv2d) and isinstance(module[1], torch.nn.BatchNorm2d):
            conv, bn = module[0], module[1]
            scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
            fused = torch.nn.Conv2d(conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride,
                                    conv.padding, groups=conv.groups, bias=True)
            with torch.no_grad():
                fused.weight.copy_(conv.weight * scale[:, None, None, None])
                bias = conv.bias if conv.bias is not None else torch.zeros_like(bn.running_mean)
                fused.bias.copy_((bias - bn.running_mean) * scale + bn.bias)
            module[0] = fused
            module[1] = torch.nn.Identity()
    return net


class TorchHandleDetector:
    """HandleDetector over HandleNet.

    weights_path: a ``train-detector`` weights file (default: the shipped
    ``weights/handlenet.pt``); score_threshold: minimum class score of a returned box [0, 1];
    iou_threshold: per-class NMS overlap; device: "cpu" or a torch device; backend:
    "onnxruntime" (CPU default, faster) or "torch"; num_threads: CPU threads for inference;
    input_size: network input side [px] (a multiple of 32; default: the one stored with the
    weights) - the network is fully convolutional, so a smaller side trades accuracy for time;
    refiner: second stage for handle boxes (refiner.py) - "default" uses the shipped
    ``weights/handle_refiner.pt`` when it was trained on these weights' candidates, a path loads
    that file, a ``BoxRefiner`` is used as given, None runs HandleNet alone.
    """

    name = "torch"

    def __init__(self, weights_path: str | Path | None = None, score_threshold: float = 0.3,
                 device: str = "cpu", iou_threshold: float = 0.5, backend: str | None = None,
                 num_threads: int = 2, max_detections: int = 100, input_size: int | None = None,
                 refiner="default") -> None:
        if not 0.0 <= score_threshold <= 1.0:
            raise ValueError(f"score_threshold: must be in [0, 1], got {score_threshold}")
        if not 0.0 < iou_threshold <= 1.0:
            raise ValueError(f"iou_threshold: must be in (0, 1], got {iou_threshold}")
        backend = backend or ("onnxruntime" if device == "cpu" else "torch")
        if backend not in ("onnxruntime", "torch"):
            raise ValueError(f"backend: expected 'onnxruntime' or 'torch', got {backend!r}")
        if backend == "onnxruntime" and device != "cpu":
            raise ValueError("backend: onnxruntime runs on the CPU here; use backend='torch' for other devices")
        self.weights_path = Path(weights_path) if weights_path is not None else DEFAULT_WEIGHTS
        self.score_threshold = float(score_threshold)
        self.iou_threshold = float(iou_threshold)
        self.max_detections = int(max_detections)
        self.device = device
        self.backend = backend
        self.num_threads = int(num_threads)
        net, self.metadata = load_handlenet(self.weights_path)
        self._weights_sha256 = file_sha256(self.weights_path)  # pairs the ONNX sidecar and the refiner
        if input_size is not None and input_size != net.config.input_size:
            net.config = dataclasses.replace(net.config, input_size=int(input_size))  # validates the side
        self.config: DetectorConfig = net.config
        self.class_names: tuple[str, ...] = tuple(net.config.class_names)
        self.input_size = net.config.input_size
        self._net = _fuse_conv_bn(net).to(device).to(memory_format=torch.channels_last)
        self.refiner = self._load_refiner(refiner)
        self._session = self._make_session() if backend == "onnxruntime" else None

    def _load_refiner(self, refiner):
        from .refiner import DEFAULT_REFINER_WEIGHTS, BoxRefiner, load_refiner

        if refiner is None or isinstance(refiner, BoxRefiner):
            return refiner
        backend = "onnxruntime" if self.device == "cpu" else "torch"
        if isinstance(refiner, str) and refiner == "default":
            if not DEFAULT_REFINER_WEIGHTS.exists():
                return None
            loaded = load_refiner(DEFAULT_REFINER_WEIGHTS, backend=backend, num_threads=self.num_threads)
            # A refiner learnt the score scale and box errors of one stage-1 network.
            return loaded if loaded.metadata.get("detector_sha256") == self._weights_sha256 else None
        if isinstance(refiner, (str, Path)):
            return load_refiner(refiner, backend=backend, num_threads=self.num_threads)
        raise ValueError(f"refiner: expected 'default', None, a path or a BoxRefiner, got {type(refiner).__name__}")

    def _make_session(self):
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.intra_op_num_threads = self.num_threads
        options.inter_op_num_threads = 1
        options.log_severity_level = 3
        if self.refiner is not None:
            # Two sessions take turns on the same cores: spinning idle threads would slow the other.
            options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        sidecar = self.weights_path.with_suffix(".onnx")
        if sidecar.exists():
            session = ort.InferenceSession(str(sidecar), options, providers=["CPUExecutionProvider"])
            tag = session.get_modelmeta().custom_metadata_map.get("doorkit_weights_sha256")
            if tag == self._weights_sha256 and session.get_inputs()[0].shape[-1] == self.input_size:
                self.onnx_source = str(sidecar)
                return session
        self.onnx_source = "exported at load"
        return ort.InferenceSession(_export_onnx_bytes(self._net, "v5"), options, providers=["CPUExecutionProvider"])

    def export_onnx(self, path: str | Path, layout: str = "v8") -> Path:
        """Write the network as a YOLO-layout ONNX model (input (1, 3, S, S) RGB in [0, 1])."""
        path = Path(path)
        dummy = torch.zeros(1, 3, self.input_size, self.input_size)
        net = self._net.to("cpu")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(YoloLayoutExport(net, layout), dummy, str(path), input_names=["images"],
                              output_names=["output0"], opset_version=17, dynamo=False)
        self._net = net.to(self.device)
        return path

    def _dense(self, color: np.ndarray):
        """Letterboxed forward pass: (boxes (N, 4) input px, scores (N, C), letterbox)."""
        if not isinstance(color, np.ndarray) or color.ndim != 3 or color.shape[2] != 3:
            raise ValueError(f"color: expected an (H, W, 3) uint8 RGB image, got "
                             f"{getattr(color, 'shape', type(color))}")
        if color.dtype != np.uint8:
            raise ValueError(f"color: expected dtype uint8, got {color.dtype}")
        image, box = letterbox(color, self.input_size)
        batch = np.ascontiguousarray(image.transpose(2, 0, 1)[None], dtype=np.float32) / np.float32(255.0)
        if self._session is not None:
            out = self._session.run(None, {"images": batch})[0][0]  # (N, 5 + C) cx cy w h obj cls
            cxcy, wh = out[:, :2], out[:, 2:4]
            boxes = np.concatenate([cxcy - wh / 2, cxcy + wh / 2], axis=1)
            scores = out[:, 5:]
        else:
            previous = torch.get_num_threads()
            torch.set_num_threads(self.num_threads)
            try:
                with torch.inference_mode():
                    tensor = torch.from_numpy(batch).to(self.device).contiguous(memory_format=torch.channels_last)
                    boxes_t, scores_t = self._net.predict(tensor)
                boxes, scores = boxes_t[0].cpu().numpy(), scores_t[0].cpu().numpy()
            finally:
                torch.set_num_threads(previous)
        return boxes, scores, box

    def predict(self, color: np.ndarray, score_threshold: float | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """color (H, W, 3) uint8 RGB -> (boxes (K, 4) original px, scores (K,), class_ids (K,))."""
        boxes, scores, box = self._dense(color)
        threshold = self.score_threshold if score_threshold is None else score_threshold
        return self._select(color, boxes, scores, box, threshold)

    def _select(self, color: np.ndarray, boxes: np.ndarray, scores: np.ndarray, box, threshold: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Dense outputs -> final boxes in original pixels; handle boxes through the refiner."""
        if self.refiner is None or "handle" not in self.class_names:
            kept_boxes, kept_scores, kept_ids = select_detections(boxes, scores, threshold, self.iou_threshold,
                                                                  self.max_detections)
            return box.to_original(kept_boxes), kept_scores, kept_ids
        handle = self.class_names.index("handle")
        others = scores.copy()
        others[:, handle] = 0.0
        kept_boxes, kept_scores, kept_ids = select_detections(boxes, others, max(threshold, 1e-9), self.iou_threshold,
                                                              self.max_detections)
        # Handle candidates on their own (many cabinet doors must not crowd them out), below the
        # operating threshold too: the refiner's score may lift them over it.
        handles_only = np.zeros_like(scores)
        handles_only[:, handle] = scores[:, handle]
        cap = self.refiner.config.max_candidates
        lowest = max(self.refiner.min_candidate_score(threshold), 1e-9)  # > 0: zeroed columns never pass
        cand_boxes, cand_scores, _ = select_detections(boxes, handles_only, lowest, self.iou_threshold, cap,
                                                       max_candidates=8 * cap)
        handle_boxes, handle_scores = self.refiner.refine(color, box.to_original(cand_boxes), cand_scores,
                                                          score_threshold=threshold)
        all_boxes = np.concatenate([box.to_original(kept_boxes), handle_boxes])
        all_scores = np.concatenate([kept_scores, handle_scores])
        all_ids = np.concatenate([kept_ids, np.full(len(handle_scores), handle, dtype=kept_ids.dtype)])
        order = np.argsort(-all_scores, kind="stable")[:self.max_detections]
        return all_boxes[order], all_scores[order], all_ids[order]

    def detect(self, color: np.ndarray) -> list[Detection]:
        """Boxes of all classes scoring >= score_threshold, best first."""
        boxes, scores, ids = self.predict(color)
        return detections_from_arrays(boxes, scores, ids, self.class_names)


def load_default_detector(score_threshold: float = 0.3) -> TorchHandleDetector:
    """The shipped HandleNet weights (``weights/handlenet.pt``) on the CPU through onnxruntime."""
    return TorchHandleDetector(DEFAULT_WEIGHTS, score_threshold=score_threshold)
