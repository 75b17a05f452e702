"""The network behind ``TorchHandleDetector``: a compact anchor-free single-stage detector.

Layout (input ``S x S`` RGB, S = 320 by default):

- backbone: ``residual``, a plain CNN written here (five stride-2 stages, trained from random
  weights), or ``efficientnet_lite0`` (backbones.py, started from ImageNet weights); either gives
  C3/C4/C5 at strides 8/16/32, with an SPPF block on C5 for a wide receptive field (doors fill
  the frame, handles are ~10-30 px);
- neck: an FPN top-down path to ``neck_channels`` at each stride;
- head: one small decoupled head per stride (depthwise-separable convs), predicting per cell the
  class logits (C) and a box (dx, dy, log w, log h) in units of the stride (YOLOX-style, so a
  cell may predict a box it is not inside - important for handles smaller than a cell).

Training targets: FCOS-style centre sampling with size ranges per stride, quality focal loss
(classification target = IoU of the predicted box) and GIoU box loss.
"""

from __future__ import annotations

import json
import pickle
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from .backbones import EfficientNetLite0
from .base import DOORDETECT_CLASSES
from .configs import JsonConfig

__all__ = ["BACKBONES", "NECKS", "backbone_name", "DetectorConfig", "HandleNet", "LossConfig", "detection_loss", "count_parameters", "pairwise_giou",
           "JsonConfig", "save_network", "load_torch_file", "plain_data"]


BACKBONES = ("residual", "efficientnet_lite0")
NECKS = ("fpn", "pan")


def backbone_name(name: str) -> str:
    """A backbone name as stored in configs: ``efficientnet-lite0`` (the PyPI spelling) and
    ``efficientnet_lite0`` are one backbone. Raises ValueError naming an unknown one."""
    canonical = str(name).strip().lower().replace("-", "_")
    if canonical not in BACKBONES:
        raise ValueError(f"backbone: no backbone named {name!r}; expected one of "
                         f"{', '.join(b.replace('_', '-') for b in BACKBONES)}")
    return canonical


def load_torch_file(path: str | Path, what: str, map_location: str = "cpu") -> Any:
    """``torch.load(weights_only=True)``: tensors and plain data (dicts, lists, numbers, strings)
    come back; a file that pickles anything else (a class, a function: what could run code) is refused
    with ValueError naming ``what``, and nothing in it runs."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{what}: no file at {path}")
    try:
        # TorchVersion: older weights files recorded torch.__version__ unconverted in their metadata.
        with torch.serialization.safe_globals([torch.torch_version.TorchVersion]):
            return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        unsafe = re.search(r"Unsupported global: GLOBAL (\S+)", str(exc))
        if unsafe:  # torch's own text goes on to suggest weights_only=False: not repeated here
            raise ValueError(f"{what}: {path} holds more than tensors and plain data ({unsafe.group(1)}), "
                             "refused unread: loading it could run code") from None
        raise ValueError(f"{what}: {path} is not a torch weights file (not plain tensors and data)") from None
    except (RuntimeError, EOFError, OSError) as exc:
        raise ValueError(f"{what}: {path} is not a torch file ({str(exc)[:200]})") from None


def plain_data(value: Any) -> Any:
    """``value`` as JSON-able plain data (numpy scalars to numbers, paths and the rest to strings), so a
    checkpoint's metadata loads back with ``weights_only=True``."""
    return json.loads(json.dumps(value, default=lambda o: o.item() if hasattr(o, "item") else str(o)))


def save_network(path: str | Path, file_format: str, net: nn.Module, config: JsonConfig, metadata: dict) -> None:
    """Write {format, config, state_dict (CPU copies), metadata}: the file layout every doorkit
    network shares (HandleNet, the refiner), loadable with ``torch.load(weights_only=True)``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}
    torch.save({"format": file_format, "config": config.to_dict(), "state_dict": state, "metadata": metadata}, path)


@dataclass(frozen=True)
class DetectorConfig(JsonConfig):
    """Architecture of ``HandleNet``.

    input_size: inference input side [px], a multiple of 32 (the letterbox's longer side; training
    may use smaller crops at the same scale); widths: channels of the five backbone stages; depths:
    residual blocks in stages 2..5; neck_channels: FPN/PAN channels; neck: "fpn" (top-down only) or
    "pan" (top-down then bottom-up, as in PANet / YOLOX, so the stride-8 detail reaches the coarser
    heads);
    class_names: output classes in order; strides: output strides [px] (fixed at 8, 16, 32);
    backbone: "residual" (the plain CNN below, sized by widths/depths) or "efficientnet_lite0"
    (backbones.EfficientNetLite0, which can start from ImageNet weights; widths/depths unused).
    """

    input_size: int = 320
    widths: tuple[int, int, int, int, int] = (16, 32, 64, 128, 192)
    depths: tuple[int, int, int, int] = (1, 2, 2, 1)
    neck_channels: int = 64
    class_names: tuple[str, ...] = DOORDETECT_CLASSES
    strides: tuple[int, int, int] = (8, 16, 32)
    backbone: str = "residual"
    neck: str = "fpn"

    def __post_init__(self) -> None:
        if self.backbone not in BACKBONES:
            raise ValueError(f"backbone: expected one of {BACKBONES}, got {self.backbone!r}")
        if self.neck not in NECKS:
            raise ValueError(f"neck: expected one of {NECKS}, got {self.neck!r}")
        if self.input_size <= 0 or self.input_size % 32:
            raise ValueError(f"input_size: must be a positive multiple of 32, got {self.input_size}")
        if len(self.widths) != 5 or len(self.depths) != 4:
            raise ValueError("widths/depths: expected 5 widths and 4 depths")
        if tuple(self.strides) != (8, 16, 32):
            raise ValueError(f"strides: only (8, 16, 32) is supported, got {self.strides}")
        if not self.class_names:
            raise ValueError("class_names: at least one class is needed")

    @property
    def num_classes(self) -> int:
        return len(self.class_names)


def _conv_bn(c_in: int, c_out: int, kernel: int = 3, stride: int = 1, groups: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, kernel, stride, kernel // 2, groups=groups, bias=False),
        nn.BatchNorm2d(c_out),
        nn.SiLU(inplace=True),
    )


def _dw_separable(channels: int) -> nn.Sequential:
    return nn.Sequential(_conv_bn(channels, channels, 3, groups=channels), _conv_bn(channels, channels, 1))


class _Residual(nn.Module):
    """Bottleneck residual: 1x1 halving the channels, 3x3 back, plus the input."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.reduce = _conv_bn(channels, channels // 2, 1)
        self.expand = _conv_bn(channels // 2, channels, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.expand(self.reduce(x))


class _SPPF(nn.Module):
    """Spatial pyramid pooling (fast): three chained 5x5 max-pools, concatenated."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        hidden = channels // 2
        self.reduce = _conv_bn(channels, hidden, 1)
        self.fuse = _conv_bn(hidden * 4, channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.reduce(x)
        p1 = F.max_pool2d(x, 5, 1, 2)
        p2 = F.max_pool2d(p1, 5, 1, 2)
        p3 = F.max_pool2d(p2, 5, 1, 2)
        return self.fuse(torch.cat([x, p1, p2, p3], dim=1))


class _Head(nn.Module):
    """Decoupled head at one stride: a shared block, then a class branch and a box branch."""

    def __init__(self, channels: int, num_classes: int) -> None:
        super().__init__()
        self.stem = _dw_separable(channels)
        self.cls_branch = _dw_separable(channels)
        self.box_branch = _dw_separable(channels)
        self.cls_out = nn.Conv2d(channels, num_classes, 1)
        self.box_out = nn.Conv2d(channels, 4, 1)
        # Start every class near probability 0.01 so early focal-style losses are not swamped
        # by the thousands of background cells.
        nn.init.constant_(self.cls_out.bias, -4.6)
        nn.init.zeros_(self.box_out.weight)
        nn.init.zeros_(self.box_out.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.stem(x)
        return torch.cat([self.box_out(self.box_branch(x)), self.cls_out(self.cls_branch(x))], dim=1)


class HandleNet(nn.Module):
    """The detector network. ``forward`` returns raw maps; ``decode`` turns them into boxes.

    forward(images (B, 3, S, S) float in [0, 1]) -> list of 3 tensors (B, 4 + C, S/s, S/s).
    """

    # Largest log-size predicted, so exp() cannot overflow on a bad input.
    MAX_LOG_SIZE = 6.0

    def __init__(self, config: DetectorConfig = DetectorConfig()) -> None:
        super().__init__()
        self.config = config
        if config.backbone == "efficientnet_lite0":
            self.backbone = EfficientNetLite0()
            c3, c4, c5 = EfficientNetLite0.out_channels
        else:
            w, d = config.widths, config.depths
            self.stem = _conv_bn(3, w[0], 3, 2)
            stages = []
            for i in range(4):
                blocks = [_conv_bn(w[i], w[i + 1], 3, 2)] + [_Residual(w[i + 1]) for _ in range(d[i])]
                stages.append(nn.Sequential(*blocks))
            self.stage2, self.stage3, self.stage4, self.stage5 = stages
            c3, c4, c5 = w[2], w[3], w[4]
        self.sppf = _SPPF(c5)
        n = config.neck_channels
        self.lateral3 = _conv_bn(c3, n, 1)
        self.lateral4 = _conv_bn(c4, n, 1)
        self.lateral5 = _conv_bn(c5, n, 1)
        self.smooth3 = _dw_separable(n)
        self.smooth4 = _dw_separable(n)
        if config.neck == "pan":
            self.down3 = _conv_bn(n, n, 3, 2, groups=n)
            self.down4 = _conv_bn(n, n, 3, 2, groups=n)
            self.bottom_up4 = _dw_separable(n)
            self.bottom_up5 = _dw_separable(n)
        self.heads = nn.ModuleList(_Head(n, config.num_classes) for _ in config.strides)

    def features(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Backbone features C3, C4, C5 at strides 8, 16, 32."""
        if self.config.backbone == "efficientnet_lite0":
            return self.backbone(images)
        c3 = self.stage3(self.stage2(self.stem(images)))
        c4 = self.stage4(c3)
        return c3, c4, self.stage5(c4)

    def forward(self, images: torch.Tensor) -> list[torch.Tensor]:
        c3, c4, c5 = self.features(images)
        c5 = self.sppf(c5)
        p5 = self.lateral5(c5)
        p4 = self.smooth4(self.lateral4(c4) + F.interpolate(p5, scale_factor=2.0, mode="nearest"))
        p3 = self.smooth3(self.lateral3(c3) + F.interpolate(p4, scale_factor=2.0, mode="nearest"))
        if self.config.neck == "pan":
            p4 = self.bottom_up4(p4 + self.down3(p3))
            p5 = self.bottom_up5(p5 + self.down4(p4))
        return [head(p) for head, p in zip(self.heads, (p3, p4, p5))]

    def flatten(self, outputs: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Raw maps -> (box_raw (B, N, 4), cls_logits (B, N, C), centres (N, 2) px, strides (N,) px)."""
        raws, centres, strides = [], [], []
        for out, stride in zip(outputs, self.config.strides):
            b, ch, h, w = out.shape
            raws.append(out.flatten(2).transpose(1, 2))
            ys = torch.arange(h, dtype=out.dtype, device=out.device)
            xs = torch.arange(w, dtype=out.dtype, device=out.device)
            gy, gx = torch.meshgrid(ys, xs, indexing="ij")
            centres.append((torch.stack([gx, gy], dim=-1).reshape(-1, 2) + 0.5) * stride)
            strides.append(torch.full((h * w,), float(stride), dtype=out.dtype, device=out.device))
        raw = torch.cat(raws, dim=1)
        return raw[..., :4], raw[..., 4:], torch.cat(centres), torch.cat(strides)

    @classmethod
    def decode_boxes(cls, box_raw: torch.Tensor, centres: torch.Tensor, strides: torch.Tensor) -> torch.Tensor:
        """(B, N, 4) raw (dx, dy, log w, log h) -> (B, N, 4) boxes [x0, y0, x1, y1] in input px."""
        s = strides[:, None]
        cxy = centres + box_raw[..., :2] * s
        wh = torch.exp(box_raw[..., 2:].clamp(max=cls.MAX_LOG_SIZE)) * s
        return torch.cat([cxy - wh / 2, cxy + wh / 2], dim=-1)

    def predict(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """images (B, 3, S, S) -> (boxes_xyxy (B, N, 4) input px, class scores (B, N, C) in [0, 1])."""
        box_raw, logits, centres, strides = self.flatten(self(images))
        return self.decode_boxes(box_raw, centres, strides), logits.sigmoid()


class YoloLayoutExport(nn.Module):
    """Wraps ``HandleNet`` so its ONNX export has a YOLO output layout.

    layout "v8": (1, 4 + C, N) rows cx, cy, w, h, class scores (Ultralytics YOLOv8 export);
    layout "v5": (1, N, 5 + C) columns cx, cy, w, h, objectness, class scores (YOLOv5 export),
    with objectness = 1 so score = class score. The input is (1, 3, S, S) RGB in [0, 1].
    """

    def __init__(self, net: HandleNet, layout: str = "v8") -> None:
        super().__init__()
        if layout not in ("v5", "v8"):
            raise ValueError(f"layout: expected 'v5' or 'v8', got {layout!r}")
        self.net = net
        self.layout = layout

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        boxes, scores = self.net.predict(images)
        cxcywh = torch.cat([(boxes[..., :2] + boxes[..., 2:]) / 2, boxes[..., 2:] - boxes[..., :2]], dim=-1)
        if self.layout == "v8":
            return torch.cat([cxcywh, scores], dim=-1).transpose(1, 2)
        objectness = torch.ones_like(scores[..., :1])
        return torch.cat([cxcywh, objectness, scores], dim=-1)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


# --------------------------------------------------------------------------------------------
# Training loss


@dataclass(frozen=True)
class LossConfig:
    """Target assignment and loss weights.

    centre_radius: positives lie within this many strides of a box centre (and inside the box);
    size_ranges_px: per stride, the [min, max] longest box side [input px] it is responsible for
    (overlapping, so boundary sizes get positives at two strides); box_weight: GIoU loss weight;
    qfl_beta: quality focal loss exponent; quality_floor: a positive cell's class target is
    quality_floor + (1 - quality_floor) * IoU(predicted box, truth) - 0 is pure QFL, whose targets
    stay tiny while small boxes are still badly regressed, starving the handle classifier early on;
    balance_objects: weigh objects, not cells (see detection_loss).
    """

    centre_radius: float = 2.5
    size_ranges_px: tuple[tuple[float, float], ...] = field(
        default=((0.0, 64.0), (32.0, 160.0), (96.0, 1e9)))
    box_weight: float = 2.0
    qfl_beta: float = 2.0
    quality_floor: float = 0.5
    balance_objects: bool = True


def pairwise_giou(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Element-wise IoU and GIoU of matching boxes a, b (K, 4)."""
    area_a = (a[:, 2] - a[:, 0]).clamp(min=0) * (a[:, 3] - a[:, 1]).clamp(min=0)
    area_b = (b[:, 2] - b[:, 0]).clamp(min=0) * (b[:, 3] - b[:, 1]).clamp(min=0)
    lt = torch.maximum(a[:, :2], b[:, :2])
    rb = torch.minimum(a[:, 2:], b[:, 2:])
    inter = (rb - lt).clamp(min=0).prod(dim=1)
    union = area_a + area_b - inter + 1e-7
    iou = inter / union
    hull = (torch.maximum(a[:, 2:], b[:, 2:]) - torch.minimum(a[:, :2], b[:, :2])).clamp(min=0).prod(dim=1) + 1e-7
    return iou, iou - (hull - union) / hull


def assign_targets(gt_boxes: torch.Tensor, centres: torch.Tensor, strides: torch.Tensor,
                   config: LossConfig, grid: int | tuple[tuple[int, int], ...]) -> tuple[torch.Tensor, torch.Tensor]:
    """Assign each cell to at most one ground-truth box.

    gt_boxes (G, 4) input px; centres (N, 2); strides (N,); grid: the (rows, cols) of the map at
    strides 8, 16, 32, or a square input's side [px]. Returns (positive (N,) bool,
    gt_index (N,) long, meaningful where positive). The cell containing a box's centre at each
    stride whose size range fits is always positive, so even a 5-px handle gets a target.
    """
    n = len(centres)
    if len(gt_boxes) == 0:
        return torch.zeros(n, dtype=torch.bool), torch.zeros(n, dtype=torch.long)
    wh = (gt_boxes[:, 2:] - gt_boxes[:, :2]).clamp(min=1e-3)
    centre_gt = (gt_boxes[:, :2] + gt_boxes[:, 2:]) / 2
    longest = wh.max(dim=1).values
    unique_strides = torch.tensor([8.0, 16.0, 32.0])
    ranges = torch.tensor(config.size_ranges_px, dtype=torch.float32)
    level_of_point = torch.bucketize(strides, unique_strides)  # 0, 1, 2
    lo, hi = ranges[level_of_point, 0], ranges[level_of_point, 1]
    scale_ok = (longest[None, :] >= lo[:, None]) & (longest[None, :] <= hi[:, None])  # (N, G)
    delta = (centres[:, None, :] - centre_gt[None, :, :]).abs()  # (N, G, 2)
    near_centre = (delta < config.centre_radius * strides[:, None, None]).all(dim=-1)
    inside = ((centres[:, None, :] > gt_boxes[None, :, :2]) & (centres[:, None, :] < gt_boxes[None, :, 2:])).all(dim=-1)
    candidate = scale_ok & near_centre & inside
    # Force the centre cell of every box at every fitting stride.
    shapes = tuple((grid // s, grid // s) for s in (8, 16, 32)) if isinstance(grid, int) else tuple(grid)
    offset = 0
    for level, stride in enumerate((8, 16, 32)):
        rows, cols = shapes[level]
        col = (centre_gt[:, 0] / stride).floor().long().clamp(0, cols - 1)
        row = (centre_gt[:, 1] / stride).floor().long().clamp(0, rows - 1)
        idx = offset + row * cols + col
        fits = (longest >= ranges[level, 0]) & (longest <= ranges[level, 1])
        g = torch.nonzero(fits).flatten()
        candidate[idx[g], g] = True
        offset += rows * cols
    area = (wh[:, 0] * wh[:, 1])[None, :].expand(n, -1)
    area = torch.where(candidate, area, torch.full_like(area, float("inf")))
    best_area, gt_index = area.min(dim=1)
    return torch.isfinite(best_area), gt_index


def detection_loss(net: HandleNet, outputs: list[torch.Tensor], targets: list[torch.Tensor],
                   config: LossConfig = LossConfig()) -> tuple[torch.Tensor, dict[str, float]]:
    """Loss of a batch. targets[b] is (G_b, 5) float rows [class, x0, y0, x1, y1] in input px.

    With ``config.balance_objects`` every object weighs the same in both terms, however many
    cells it covers: a door spans dozens of positive cells, a handle one or two, and unbalanced
    the handles' few cells barely move the loss.
    """
    box_raw, logits, centres, strides = net.flatten(outputs)
    grid = tuple((int(o.shape[-2]), int(o.shape[-1])) for o in outputs)
    pred_boxes = net.decode_boxes(box_raw, centres, strides)
    cls_target = torch.zeros_like(logits)
    cls_weight = torch.ones_like(logits)
    pos_pred, pos_gt, pos_weight, pos_where = [], [], [], []
    n_pos, n_objects = 0, 0
    for b, target in enumerate(targets):
        positive, gt_index = assign_targets(target[:, 1:5], centres, strides, config, grid)
        if positive.any():
            idx = torch.nonzero(positive).flatten()
            gt = target[gt_index[idx]]
            pos_pred.append(pred_boxes[b, idx])
            pos_gt.append(gt[:, 1:5])
            counts = torch.bincount(gt_index[idx], minlength=len(target)).to(pred_boxes.dtype)
            pos_weight.append(1.0 / counts[gt_index[idx]])
            pos_where.append((b, idx, gt[:, 0].long()))
            n_pos += len(idx)
            n_objects += int((counts > 0).sum())
            with torch.no_grad():
                iou, _ = pairwise_giou(pred_boxes[b, idx], gt[:, 1:5])
            quality = config.quality_floor + (1.0 - config.quality_floor) * iou.clamp(min=0.0)
            cls_target[b, idx, gt[:, 0].long()] = quality.to(cls_target.dtype)
    if config.balance_objects and n_pos:
        # Positive cells of one object share that object's weight; the mean weight stays 1.
        for (b, idx, cls), w in zip(pos_where, pos_weight):
            cls_weight[b, idx, cls] = w * (n_pos / n_objects)
    prob = logits.sigmoid()
    qfl = F.binary_cross_entropy_with_logits(logits, cls_target, reduction="none")
    qfl = (cls_weight * qfl * (prob - cls_target).abs().pow(config.qfl_beta)).sum() / max(n_pos, 1)
    if n_pos:
        _, giou = pairwise_giou(torch.cat(pos_pred), torch.cat(pos_gt))
        if config.balance_objects:
            box = ((1.0 - giou) * torch.cat(pos_weight)).sum() / n_objects
        else:
            box = (1.0 - giou).mean()
    else:
        box = pred_boxes.sum() * 0.0
    total = qfl + config.box_weight * box
    return total, {"cls": float(qfl.detach()), "box": float(box.detach()), "n_pos": float(n_pos)}
