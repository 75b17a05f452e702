"""``DarknetYoloDetector``: a Darknet ``.cfg`` + ``.weights`` YOLO model (v3, v3-tiny, v4-tiny
style), the format of Arduengo et al.'s DoorDetect YOLOv3 that the paper's authors ran through
``cv2.dnn.readNetFromDarknet``.

OpenCV 5 (installed here) removed its Darknet importer, so doorkit reads the cfg and the binary
weights itself, builds the same network in torch, and hands it to ``cv2.dnn`` as ONNX
(``cv2.dnn.readNetFromONNX``): the network still runs in cv2.dnn, as in the paper
(``engine="torch"`` runs the torch graph instead).

Supported sections: ``[net]``, ``[convolutional]`` (batch_normalize, filters, size, stride, pad /
padding, groups, activation leaky | linear | relu | mish | swish | logistic), ``[maxpool]``,
``[upsample]``, ``[route]`` (layers, groups, group_id), ``[shortcut]`` (from, linear) and
``[yolo]`` (mask, anchors, classes, scale_x_y). Output rows follow OpenCV's YOLO layer:
``cx, cy, w, h`` normalised to the network input, objectness, and objectness x class
probability; ordered by YOLO layer, then cell (row-major), then anchor.

Weights file: int32 major, minor, revision; "seen" as uint64 when major*10+minor >= 2 (else
uint32); then per convolutional layer in cfg order: with batch norm, beta, gamma, running mean,
running variance (each ``filters`` float32), else the biases; then the kernel
(filters, in/groups, size, size) float32.

Like the usual cv2.dnn recipe (and AlexeyAB's Darknet) the image is resized to the network
input without letterboxing by default; ``letterbox=True`` pads instead.
"""

from __future__ import annotations

import io
import warnings
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .base import Detection, detections_from_arrays
from .boxes import letterbox as letterbox_image
from .boxes import select_detections

__all__ = ["DarknetYoloDetector", "parse_darknet_cfg", "DarknetNet", "load_darknet"]

# Darknet's batch-norm epsilon (normalize_cpu).
_BN_EPS = 1e-6


def parse_darknet_cfg(cfg_path: str | Path) -> list[tuple[str, dict[str, str]]]:
    """A Darknet cfg as a list of (section name, {key: value}) in file order."""
    sections: list[tuple[str, dict[str, str]]] = []
    for number, raw in enumerate(Path(cfg_path).read_text().splitlines(), start=1):
        line = raw.split("#", 1)[0].split(";", 1)[0].strip()
        if not line:
            continue
        if line.startswith("["):
            if not line.endswith("]"):
                raise ValueError(f"cfg: {cfg_path}:{number}: malformed section header {raw!r}")
            sections.append((line[1:-1].strip().lower(), {}))
        elif "=" in line:
            if not sections:
                raise ValueError(f"cfg: {cfg_path}:{number}: key outside a section")
            key, value = line.split("=", 1)
            sections[-1][1][key.strip()] = value.strip()
        else:
            raise ValueError(f"cfg: {cfg_path}:{number}: expected key=value, got {raw!r}")
    if not sections or sections[0][0] not in ("net", "network"):
        raise ValueError(f"cfg: {cfg_path} must start with a [net] section")
    return sections


def _ints(value: str) -> list[int]:
    return [int(v) for v in value.replace(" ", "").split(",") if v != ""]


def _activation(name: str) -> nn.Module:
    table = {"leaky": lambda: nn.LeakyReLU(0.1), "linear": nn.Identity, "relu": nn.ReLU, "mish": nn.Mish,
             "swish": nn.SiLU, "logistic": nn.Sigmoid}
    if name not in table:
        raise ValueError(f"cfg: unsupported activation {name!r}")
    return table[name]()


@dataclass(frozen=True)
class _YoloSpec:
    anchors_px: tuple[tuple[float, float], ...]
    num_classes: int
    scale_x_y: float


class _MaxPool(nn.Module):
    """Darknet max-pool: total padding size - 1, split left/top first (as Darknet does)."""

    def __init__(self, size: int, stride: int) -> None:
        super().__init__()
        self.size, self.stride = size, stride
        total = size - 1
        self.pad = (total // 2, total - total // 2, total // 2, total - total // 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.pad(x, self.pad, value=float("-inf")) if any(self.pad) else x
        return F.max_pool2d(x, self.size, self.stride)


class DarknetNet(nn.Module):
    """The network of a Darknet cfg. forward(images (1, 3, H, W) RGB in [0, 1]) -> (N, 5 + C)."""

    def __init__(self, sections: list[tuple[str, dict[str, str]]]) -> None:
        super().__init__()
        net = sections[0][1]
        try:
            self.input_width, self.input_height = int(net["width"]), int(net["height"])
        except KeyError as exc:
            raise ValueError(f"cfg: [net] lacks {exc.args[0]}") from None
        channels = [int(net.get("channels", 3))]  # output channels of each layer (index -1 = input)
        self.layers = nn.ModuleList()
        self.kinds: list[str] = []
        self.params: list[dict] = []
        self.yolo: dict[int, _YoloSpec] = {}
        out_channels: list[int] = []
        for index, (kind, opts) in enumerate(sections[1:]):
            previous = out_channels[-1] if out_channels else channels[0]
            extra: dict = {}
            if kind == "convolutional":
                filters, size = int(opts["filters"]), int(opts.get("size", 1))
                stride, groups = int(opts.get("stride", 1)), int(opts.get("groups", 1))
                pad = size // 2 if int(opts.get("pad", 0)) else int(opts.get("padding", 0))
                bn = int(opts.get("batch_normalize", 0)) == 1
                layer = nn.Sequential(nn.Conv2d(previous, filters, size, stride, pad, groups=groups, bias=True),
                                      _activation(opts.get("activation", "logistic")))
                extra = {"batch_normalize": bn}
                c = filters
            elif kind == "maxpool":
                size = int(opts.get("size", 2))
                layer = _MaxPool(size, int(opts.get("stride", size)))
                c = previous
            elif kind == "upsample":
                layer = nn.Upsample(scale_factor=int(opts.get("stride", 2)), mode="nearest")
                c = previous
            elif kind == "route":
                refs = [r if r >= 0 else index + r for r in _ints(opts["layers"])]
                groups, group_id = int(opts.get("groups", 1)), int(opts.get("group_id", 0))
                extra = {"refs": refs, "groups": groups, "group_id": group_id}
                layer = nn.Identity()
                c = sum(out_channels[r] for r in refs) // groups
            elif kind == "shortcut":
                ref = int(opts["from"])
                extra = {"ref": ref if ref >= 0 else index + ref}
                if opts.get("activation", "linear") != "linear":
                    raise ValueError("cfg: only linear [shortcut] activations are supported")
                layer = nn.Identity()
                c = previous
            elif kind in ("yolo", "region"):
                if kind == "region":
                    raise ValueError("cfg: YOLOv2 [region] layers are not supported; use a YOLOv3/v4 cfg")
                anchors = _ints(opts["anchors"])
                pairs = [(float(anchors[2 * i]), float(anchors[2 * i + 1])) for i in range(len(anchors) // 2)]
                mask = _ints(opts.get("mask", ",".join(str(i) for i in range(len(pairs)))))
                spec = _YoloSpec(tuple(pairs[m] for m in mask), int(opts["classes"]),
                                 float(opts.get("scale_x_y", 1.0)))
                if previous != len(spec.anchors_px) * (5 + spec.num_classes):
                    raise ValueError(f"cfg: layer {index} [yolo] expects {len(spec.anchors_px) * (5 + spec.num_classes)} "
                                     f"input channels, got {previous}")
                self.yolo[index] = spec
                layer = nn.Identity()
                c = previous
            else:
                raise ValueError(f"cfg: unsupported section [{kind}] (layer {index})")
            self.layers.append(layer)
            self.kinds.append(kind)
            self.params.append(extra)
            out_channels.append(c)
        if not self.yolo:
            raise ValueError("cfg: no [yolo] layer")
        self.num_classes = next(iter(self.yolo.values())).num_classes

    def load_weights(self, weights_path: str | Path) -> None:
        data = Path(weights_path).read_bytes()
        if len(data) < 16:
            raise ValueError(f"weights: {weights_path} is too short for a Darknet header")
        major, minor, _ = np.frombuffer(data[:12], dtype=np.int32)
        offset = 12 + (8 if major * 10 + minor >= 2 else 4)
        values = np.frombuffer(data[offset:], dtype=np.float32)
        position = 0

        def take(n: int) -> torch.Tensor:
            nonlocal position
            if position + n > len(values):
                raise ValueError(f"weights: {weights_path} ends early (needs more than {len(values)} floats)")
            chunk = torch.from_numpy(values[position:position + n].copy())
            position += n
            return chunk

        with torch.no_grad():
            for layer, kind, extra in zip(self.layers, self.kinds, self.params):
                if kind != "convolutional":
                    continue
                conv: nn.Conv2d = layer[0]
                n = conv.out_channels
                if extra["batch_normalize"]:
                    beta, gamma, mean, var = take(n), take(n), take(n), take(n)
                    kernel = take(conv.weight.numel()).view_as(conv.weight)
                    scale = gamma / torch.sqrt(var + _BN_EPS)  # fold BN into the conv
                    conv.weight.copy_(kernel * scale[:, None, None, None])
                    conv.bias.copy_(beta - mean * scale)
                else:
                    conv.bias.copy_(take(n))
                    conv.weight.copy_(take(conv.weight.numel()).view_as(conv.weight))
        if position != len(values):
            raise ValueError(f"weights: {weights_path} has {len(values) - position} floats more than the cfg needs")

    def _decode(self, x: torch.Tensor, spec: _YoloSpec) -> torch.Tensor:
        b, _, rows, cols = x.shape
        a = len(spec.anchors_px)
        x = x.view(b, a, 5 + spec.num_classes, rows, cols).permute(0, 3, 4, 1, 2)  # (b, rows, cols, a, 5+C)
        ys = torch.arange(rows, dtype=x.dtype).view(1, rows, 1, 1)
        xs = torch.arange(cols, dtype=x.dtype).view(1, 1, cols, 1)
        anchors = torch.tensor(spec.anchors_px, dtype=x.dtype)
        s = spec.scale_x_y
        sig = torch.sigmoid(x)
        cx = (xs + sig[..., 0] * s - (s - 1) / 2) / cols
        cy = (ys + sig[..., 1] * s - (s - 1) / 2) / rows
        w = torch.exp(x[..., 2]) * anchors[:, 0] / self.input_width
        h = torch.exp(x[..., 3]) * anchors[:, 1] / self.input_height
        obj = sig[..., 4]
        cls = sig[..., 5:] * obj[..., None]
        return torch.cat([torch.stack([cx, cy, w, h, obj], dim=-1), cls], dim=-1).reshape(-1, 5 + spec.num_classes)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        outputs: list[torch.Tensor] = []
        detections = []
        x = images
        for index, (layer, kind, extra) in enumerate(zip(self.layers, self.kinds, self.params)):
            if kind == "route":
                parts = []
                for r in extra["refs"]:
                    t = outputs[r]
                    if extra["groups"] > 1:
                        t = t.chunk(extra["groups"], dim=1)[extra["group_id"]]
                    parts.append(t)
                x = torch.cat(parts, dim=1) if len(parts) > 1 else parts[0]
            elif kind == "shortcut":
                x = x + outputs[extra["ref"]]
            elif kind == "yolo":
                detections.append(self._decode(x, self.yolo[index]))
            else:
                x = layer(x)
            outputs.append(x)
        return torch.cat(detections, dim=0)


def load_darknet(cfg: str | Path, weights: str | Path) -> DarknetNet:
    """Build the torch network of a Darknet cfg and load its binary weights."""
    net = DarknetNet(parse_darknet_cfg(cfg))
    net.load_weights(weights)
    return net.eval()


class DarknetYoloDetector:
    """HandleDetector over a Darknet YOLO model run by ``cv2.dnn`` (via ONNX) or torch.

    cfg, weights: the Darknet files; class_names: classes in output order (``obj.names``);
    score_threshold: minimum objectness x class score; iou_threshold: per-class NMS overlap;
    letterbox: pad instead of stretching to the input; engine: "cv2" or "torch".
    """

    name = "darknet"

    def __init__(self, cfg: str | Path, weights: str | Path, class_names: tuple[str, ...] | list[str],
                 score_threshold: float = 0.25, iou_threshold: float = 0.45, letterbox: bool = False,
                 engine: str = "cv2", max_detections: int = 100) -> None:
        self.cfg, self.weights = Path(cfg), Path(weights)
        for field_name, path in (("cfg", self.cfg), ("weights", self.weights)):
            if not path.exists():
                raise ValueError(f"{field_name}: no file at {path}")
        if engine not in ("cv2", "torch"):
            raise ValueError(f"engine: expected 'cv2' or 'torch', got {engine!r}")
        self.class_names = tuple(class_names)
        if not 0.0 <= score_threshold <= 1.0:
            raise ValueError(f"score_threshold: must be in [0, 1], got {score_threshold}")
        self.score_threshold = float(score_threshold)
        self.iou_threshold = float(iou_threshold)
        self.max_detections = int(max_detections)
        self.letterbox = bool(letterbox)
        self.engine = engine
        self._torch_net = load_darknet(self.cfg, self.weights)
        if self._torch_net.num_classes != len(self.class_names):
            raise ValueError(f"class_names: the cfg has {self._torch_net.num_classes} classes, "
                             f"{len(self.class_names)} names given")
        self.input_width, self.input_height = self._torch_net.input_width, self._torch_net.input_height
        if self.letterbox and self.input_width != self.input_height:
            raise ValueError("letterbox: needs a square network input")
        self._cv_net = self._to_cv2(self._torch_net) if engine == "cv2" else None

    def _to_cv2(self, net: DarknetNet):
        buffer = io.BytesIO()
        dummy = torch.zeros(1, 3, self.input_height, self.input_width)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(net, dummy, buffer, input_names=["images"], output_names=["rows"],
                              opset_version=17, dynamo=False)
        cv_net = cv2.dnn.readNetFromONNX(np.frombuffer(buffer.getvalue(), dtype=np.uint8))
        cv_net.setPreferableBackend(cv2.dnn.DNN_BACKEND_OPENCV)
        return cv_net

    def raw_output(self, color: np.ndarray) -> np.ndarray:
        """All YOLO rows (N, 5 + C), normalised to the network input, for ``color`` (H, W, 3) RGB."""
        if not isinstance(color, np.ndarray) or color.ndim != 3 or color.shape[2] != 3 or color.dtype != np.uint8:
            raise ValueError(f"color: expected an (H, W, 3) uint8 RGB image, got "
                             f"{getattr(color, 'shape', type(color))} {getattr(color, 'dtype', '')}")
        image = letterbox_image(color, self.input_width)[0] if self.letterbox else color
        # The image is already RGB, which Darknet models expect: no channel swap.
        blob = cv2.dnn.blobFromImage(image, 1.0 / 255.0, (self.input_width, self.input_height),
                                     swapRB=False, crop=False)
        if self._cv_net is not None:
            self._cv_net.setInput(blob)
            out = self._cv_net.forward()
        else:
            with torch.inference_mode():
                out = self._torch_net(torch.from_numpy(blob)).numpy()
        return np.asarray(out, dtype=np.float32).reshape(-1, 5 + len(self.class_names))

    def predict(self, color: np.ndarray, score_threshold: float | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """color (H, W, 3) uint8 RGB -> (boxes (K, 4) original px, scores (K,), class_ids (K,))."""
        out = self.raw_output(color)
        height, width = color.shape[:2]
        if self.letterbox:
            _, box = letterbox_image(np.zeros((height, width, 3), np.uint8), self.input_width)
            scale_x = scale_y = float(self.input_width)
        else:
            box, scale_x, scale_y = None, float(width), float(height)
        cx, cy, w, h = out[:, 0] * scale_x, out[:, 1] * scale_y, out[:, 2] * scale_x, out[:, 3] * scale_y
        boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
        threshold = self.score_threshold if score_threshold is None else score_threshold
        kept_boxes, kept_scores, kept_ids = select_detections(boxes, out[:, 5:], threshold, self.iou_threshold,
                                                              self.max_detections)
        if box is not None:
            kept_boxes = box.to_original(kept_boxes)
        else:
            kept_boxes[:, [0, 2]] = kept_boxes[:, [0, 2]].clip(0, width)
            kept_boxes[:, [1, 3]] = kept_boxes[:, [1, 3]].clip(0, height)
        return kept_boxes, kept_scores, kept_ids

    def detect(self, color: np.ndarray) -> list[Detection]:
        boxes, scores, ids = self.predict(color)
        return detections_from_arrays(boxes, scores, ids, self.class_names)
