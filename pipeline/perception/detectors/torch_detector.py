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
import io
import json
import warnings
from pathlib import Path

import numpy as np
import torch

from .base import Detection, detections_from_arrays
from .boxes import letterbox
from .model import DetectorConfig, HandleNet, YoloLayoutExport, load_torch_file
from .runtime import (CONFIG_KEY, RECT_STRIDE, SHA_KEY, SHIPPED_NETWORKS, WEIGHTS_DIR, check_color, file_sha256,
                      input_is_dynamic, ort_session, run_letterboxed, select_boxes, shipped_network_files)

__all__ = ["TorchHandleDetector", "load_default_detector", "DEFAULT_WEIGHTS", "load_handlenet", "write_half_weights",
           "write_onnx_sidecar"]

DEFAULT_WEIGHTS = shipped_network_files()[0]
WEIGHTS_FORMAT = "doorkit-handlenet-v1"


def load_handlenet(weights_path: str | Path) -> tuple[HandleNet, dict]:
    """Build HandleNet from a weights file written by ``doorkit train-detector``.

    Returns the network in eval mode and the file's metadata (training provenance, val metrics).
    """
    path = Path(weights_path)
    blob = load_torch_file(path, "weights_path")
    if not isinstance(blob, dict) or blob.get("format") != WEIGHTS_FORMAT:
        raise ValueError(f"weights_path: {path} is not a {WEIGHTS_FORMAT} weights file")
    try:
        config = DetectorConfig.from_dict(blob["config"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"weights_path: {path} records an architecture doorkit cannot build ({str(exc)[:200]})") from None
    net = HandleNet(config)
    state = blob.get("state_dict")
    if not isinstance(state, dict):
        raise ValueError(f"weights_path: {path} holds no state_dict")
    expected = net.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = sorted(k for k in set(expected) & set(state) if tuple(state[k].shape) != tuple(expected[k].shape))
    if missing or unexpected or wrong:
        first = (f"no tensor {missing[0]}" if missing else f"an unknown tensor {unexpected[0]}" if unexpected else
                 f"{wrong[0]} of shape {tuple(state[wrong[0]].shape)}, expected {tuple(expected[wrong[0]].shape)}")
        raise ValueError(f"weights_path: {path} does not match its recorded architecture (backbone "
                         f"{config.backbone}, neck {config.neck}): {first} "
                         f"({len(missing)} missing, {len(unexpected)} unknown, {len(wrong)} of another shape)")
    net.load_state_dict(state)
    return net.eval(), dict(blob.get("metadata", {}))


def _export_onnx_bytes(net: HandleNet, layout: str) -> bytes:
    buffer = io.BytesIO()
    size = net.config.input_size
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # Dynamic height and width: the runtime feeds the rectangular letterbox (416 x 256 for 16:9).
        torch.onnx.export(YoloLayoutExport(net, layout), torch.zeros(1, 3, size, size), buffer,
                          input_names=["images"], output_names=["output0"], opset_version=17, dynamo=False,
                          dynamic_axes={"images": {2: "height", 3: "width"}, "output0": {1: "anchors"}})
    return buffer.getvalue()


def write_onnx_sidecar(weights_path: str | Path) -> Path:
    """Write ``<weights>.onnx`` (YOLOv5 layout, BN folded) beside a weights file, tagged with the
    weights' SHA-256 so a detector uses it only while it matches; saves the export at load time."""
    import onnx

    weights_path = Path(weights_path)
    net, _ = load_handlenet(weights_path)
    model = onnx.load_from_string(_export_onnx_bytes(_fuse_conv_bn(net), "v5"))
    for key, value in ((SHA_KEY, file_sha256(weights_path)), (CONFIG_KEY, json.dumps(net.config.to_dict()))):
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    out = weights_path.with_suffix(".onnx")
    onnx.save(model, str(out))
    return out


def write_half_weights(source: str | Path, out: str | Path) -> Path:
    """Copy a HandleNet weights file with its floating-point tensors as float16 (loading casts them
    back to float32); the metadata records it. Returns ``out``."""
    source, out = Path(source), Path(out)
    load_handlenet(source)  # refuses a file that is not HandleNet weights
    blob = load_torch_file(source, "weights")
    state = {k: v.half() if v.is_floating_point() else v for k, v in blob["state_dict"].items()}
    metadata = {**blob.get("metadata", {}), "stored_as": "float16", "stored_from_sha256": file_sha256(source)}
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save({**blob, "state_dict": state, "metadata": metadata}, out)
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
        from .refiner import BoxRefiner, load_refiner

        if refiner is None or isinstance(refiner, BoxRefiner):
            return refiner
        backend = "onnxruntime" if self.device == "cpu" else "torch"
        if isinstance(refiner, str) and refiner == "default":
            # A refiner learnt the score scale and box errors of one stage-1 network: the shipped
            # refiner trained on these weights, if any.
            for path in (WEIGHTS_DIR / r for _, r in SHIPPED_NETWORKS.values()):
                if path.exists():
                    loaded = load_refiner(path, backend=backend, num_threads=self.num_threads)
                    if loaded.metadata.get("detector_sha256") == self._weights_sha256:
                        return loaded
            return None
        if isinstance(refiner, (str, Path)):
            return load_refiner(refiner, backend=backend, num_threads=self.num_threads)
        raise ValueError(f"refiner: expected 'default', None, a path or a BoxRefiner, got {type(refiner).__name__}")

    def _make_session(self):
        sidecar = self.weights_path.with_suffix(".onnx")
        spinning = self.refiner is None
        if sidecar.exists():
            session = ort_session(sidecar, self.num_threads, spinning)
            tag = session.get_modelmeta().custom_metadata_map.get(SHA_KEY)
            if tag == self._weights_sha256 and (input_is_dynamic(session)
                                                or session.get_inputs()[0].shape[-1] == self.input_size):
                self.onnx_source = str(sidecar)
                return session
        self.onnx_source = "exported at load"
        return ort_session(_export_onnx_bytes(self._net, "v5"), self.num_threads, spinning)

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

    def _dense(self, color: np.ndarray, input_size: int | None = None):
        """Letterboxed forward pass (longer side ``input_size``, default the network's):
        (boxes (N, 4) input px, scores (N, C), letterbox)."""
        size = self.input_size if input_size is None else int(input_size)
        if self._session is not None:
            return run_letterboxed(self._session, color, size)
        check_color(color)
        image, box = letterbox(color, size, stride=RECT_STRIDE)  # as the dynamic sidecar runs
        batch = np.ascontiguousarray(image.transpose(2, 0, 1)[None], dtype=np.float32) / np.float32(255.0)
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

    @property
    def any_input_size(self) -> bool:
        """Whether ``predict`` takes another ``input_size`` (eager torch, or a sidecar with dynamic axes)."""
        return self._session is None or input_is_dynamic(self._session)

    def predict(self, color: np.ndarray, score_threshold: float | None = None, input_size: int | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """color (H, W, 3) uint8 RGB -> (boxes (K, 4) original px, scores (K,), class_ids (K,)).
        ``input_size``: the letterbox's longer side [px, a multiple of 32] (default: the network's)."""
        boxes, scores, box = self._dense(color, input_size)
        threshold = self.score_threshold if score_threshold is None else score_threshold
        return self._select(color, boxes, scores, box, threshold)

    def _select(self, color: np.ndarray, boxes: np.ndarray, scores: np.ndarray, box, threshold: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Dense outputs -> final boxes in original pixels; handle boxes through the refiner."""
        return select_boxes(color, boxes, scores, box, threshold, self.class_names, self.iou_threshold,
                            self.max_detections, self.refiner)

    def detect(self, color: np.ndarray) -> list[Detection]:
        """Boxes of all classes scoring >= score_threshold, best first."""
        boxes, scores, ids = self.predict(color)
        return detections_from_arrays(boxes, scores, ids, self.class_names)


def load_default_detector(score_threshold: float = 0.3, network: str | None = None) -> TorchHandleDetector:
    """A shipped network's HandleNet weights (``runtime.SHIPPED_NETWORKS``) on the CPU through onnxruntime."""
    return TorchHandleDetector(shipped_network_files(network)[0], score_threshold=score_threshold)
