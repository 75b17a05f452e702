"""Second stage for handle boxes: re-localise and re-score HandleNet's handle candidates on crops
of the full-resolution image.

Why: HandleNet sees the frame letterboxed to ~416 px, where half of DoorDetect's handles are under
22 px long and a one-pixel edge error already costs a thin lever handle a quarter of its IoU. On
the validation split its handle AP is 0.38 at IoU 0.5 but 0.54 at IoU 0.3: the boxes are found
but placed too coarsely. The camera and the photos have 2-3x more pixels than the network input,
so each candidate is cut out of the original image around its box (a square window ``context``
times its longest side), resized to ``crop_size``, and a small CNN predicts corrections of the
four box edges and the IoU the corrected box will have with the true handle (the new score).

Coordinates: a window is ``[x0, y0, side]`` in original pixels; boxes inside it are normalised as
``(box - [x0, y0, x0, y0]) / side`` (0..1 across the crop).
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

from .boxes import PAD_VALUE, box_iou, nms
from .model import JsonConfig, pairwise_giou, save_network

__all__ = ["RefinerConfig", "HandleRefinerNet", "BoxRefiner", "candidate_windows", "extract_crops",
           "normalise_boxes", "denormalise_boxes", "refiner_loss", "load_refiner", "save_refiner",
           "match_candidates", "REFINER_FORMAT", "DEFAULT_REFINER_WEIGHTS"]

REFINER_FORMAT = "doorkit-handle-refiner-v1"
DEFAULT_REFINER_WEIGHTS = Path(__file__).resolve().parent / "weights" / "handle_refiner.pt"


@dataclass(frozen=True)
class RefinerConfig(JsonConfig):
    """The refiner network and how candidates become crops.

    crop_size: crop side fed to the network [px]; context: window side / candidate box longest
    side [-]; min_window_px: smallest window side in the original image [px]; widths: channels of
    the four stride-2 stages; hidden: width of the fully connected layer; max_candidates: handle
    candidates refined per image, best stage-1 score first; candidate_threshold: stage-1 score a
    handle box needs to be refined [0, 1]; score_weight: final score = stage-1 score^(1 - w) x
    predicted IoU^w [-]; nms_iou: overlap above which refined handle boxes suppress each other.
    """

    crop_size: int = 64
    context: float = 2.0
    min_window_px: float = 16.0
    widths: tuple[int, int, int, int] = (16, 32, 48, 64)
    hidden: int = 256
    max_candidates: int = 30
    candidate_threshold: float = 0.02
    score_weight: float = 0.5
    nms_iou: float = 0.5

    def __post_init__(self) -> None:
        if self.crop_size < 32 or self.crop_size % 16:
            raise ValueError(f"crop_size: must be a multiple of 16 and >= 32, got {self.crop_size}")
        if self.context < 1.0:
            raise ValueError(f"context: the window must hold the box (>= 1), got {self.context}")
        if self.min_window_px <= 0:
            raise ValueError(f"min_window_px: must be positive, got {self.min_window_px}")
        if len(self.widths) != 4:
            raise ValueError(f"widths: expected 4 stage widths, got {self.widths}")
        if self.max_candidates < 1:
            raise ValueError(f"max_candidates: must be >= 1, got {self.max_candidates}")
        if not 0.0 <= self.candidate_threshold <= 1.0 or not 0.0 <= self.score_weight <= 1.0:
            raise ValueError("candidate_threshold and score_weight: must be in [0, 1]")
        if not 0.0 < self.nms_iou <= 1.0:
            raise ValueError(f"nms_iou: must be in (0, 1], got {self.nms_iou}")


def candidate_windows(boxes_xyxy: np.ndarray, context: float, min_window_px: float) -> np.ndarray:
    """Square windows centred on boxes (K, 4) px -> (K, 3) [x0, y0, side], integer pixels."""
    boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    longest = np.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1])
    side = np.ceil(np.maximum(longest * context, min_window_px))
    centre = (boxes[:, :2] + boxes[:, 2:]) / 2
    origin = np.floor(centre - side[:, None] / 2)
    return np.concatenate([origin, side[:, None]], axis=1)


def normalise_boxes(boxes_xyxy: np.ndarray, windows: np.ndarray) -> np.ndarray:
    """Boxes (K, 4) original px -> (K, 4) in their window's [0, 1] coordinates."""
    boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    origin = np.tile(windows[:, :2], 2)
    return (boxes - origin) / windows[:, 2:3]


def denormalise_boxes(norm_xyxy: np.ndarray, windows: np.ndarray) -> np.ndarray:
    """Inverse of :func:`normalise_boxes`."""
    norm = np.asarray(norm_xyxy, dtype=np.float64).reshape(-1, 4)
    return norm * windows[:, 2:3] + np.tile(windows[:, :2], 2)


def extract_crops(image: np.ndarray, windows: np.ndarray, crop_size: int) -> np.ndarray:
    """Cut each window (K, 3) out of image (H, W, 3) uint8, grey-padded where it leaves the image,
    resized to (crop_size, crop_size) -> (K, crop_size, crop_size, 3) uint8.

    A window more than twice the crop is read from the image pyramid level (``cv2.pyrDown``,
    Gaussian-filtered) where it is 1-2 crops wide, then warped bilinearly: area-quality
    anti-aliasing at a tenth of ``INTER_AREA``'s cost. Only the window's neighbourhood is
    pyramided (aligned to the level's pixel grid, with a margin wider than the filters reach), so
    a crop costs what its window's area costs and equals the one from a whole-image pyramid.
    """
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image: expected (H, W, 3), got shape {image.shape}")
    windows = np.asarray(windows, dtype=np.float64).reshape(-1, 3)
    levels = np.floor(np.log2(np.maximum(windows[:, 2] / crop_size, 1.0))).astype(np.int64)
    height, width = image.shape[:2]
    crops = np.empty((len(windows), crop_size, crop_size, 3), dtype=np.uint8)
    for k, ((x0, y0, side), level) in enumerate(zip(windows, levels)):  # one warp per crop
        step = 2 ** int(level)
        margin = 4 * step  # the 5-tap filters of L levels reach < 2 * 2^L source pixels
        rx0 = int(min(max(0, np.floor((x0 - margin) / step) * step), width))
        ry0 = int(min(max(0, np.floor((y0 - margin) / step) * step), height))
        rx1 = int(min(width, max(rx0, np.ceil((x0 + side + margin) / step) * step)))
        ry1 = int(min(height, max(ry0, np.ceil((y0 + side + margin) / step) * step)))
        if rx1 <= rx0 or ry1 <= ry0:  # the window lies wholly outside the image
            crops[k] = PAD_VALUE
            continue
        source = image[ry0:ry1, rx0:rx1]
        for _ in range(int(level)):
            source = cv2.pyrDown(source)
        f = 1.0 / step  # level pixels per original pixel
        a = crop_size / (side * f)
        # pyrDown centres level pixel i on source pixel 2i, so level L's continuous coordinate is
        # u = f (x - rx0) + (1 - f) / 2; crop = a (u - (1 - f) / 2) - a f (x0 - rx0), centres at +0.5.
        shift = 0.5 * a * f - 0.5
        matrix = np.array([[a, 0.0, shift - a * f * (x0 - rx0)], [0.0, a, shift - a * f * (y0 - ry0)]])
        crops[k] = cv2.warpAffine(source, matrix, (crop_size, crop_size), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_CONSTANT, borderValue=(PAD_VALUE,) * 3)
    return crops


def _conv_bn_relu(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class _Block(nn.Module):
    """Stride-2 conv then a residual 3x3 pair."""

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.down = _conv_bn_relu(c_in, c_out, 2)
        self.body = nn.Sequential(_conv_bn_relu(c_out, c_out),
                                  nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False), nn.BatchNorm2d(c_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.down(x)
        return F.relu(x + self.body(x))


class HandleRefinerNet(nn.Module):
    """forward(crops (B, 3, S, S) float [0, 1], candidate (B, 4) normalised box) ->
    (refined (B, 4) normalised box, IoU logit (B,)).

    Four stride-2 stages keep a 1/16-resolution map that is flattened (not pooled: where an edge
    lies is the point), joined with the candidate box, and mapped to edge corrections.
    """

    def __init__(self, config: RefinerConfig = RefinerConfig()) -> None:
        super().__init__()
        self.config = config
        w = config.widths
        self.stem = _conv_bn_relu(3, w[0], 2)
        self.stages = nn.Sequential(_Block(w[0], w[1]), _Block(w[1], w[2]), _Block(w[2], w[3]))
        self.reduce = _conv_bn_relu(w[3], w[3] // 2)
        cells = (config.crop_size // 16) ** 2
        self.fc = nn.Sequential(nn.Linear(cells * (w[3] // 2) + 4, config.hidden), nn.ReLU(inplace=True),
                                nn.Linear(config.hidden, config.hidden), nn.ReLU(inplace=True))
        self.box_out = nn.Linear(config.hidden, 4)
        self.iou_out = nn.Linear(config.hidden, 1)
        nn.init.zeros_(self.box_out.weight)  # start as the identity: refined = candidate
        nn.init.zeros_(self.box_out.bias)

    def forward(self, crops: torch.Tensor, candidate: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.reduce(self.stages(self.stem(crops)))
        h = self.fc(torch.cat([x.flatten(1), candidate.to(x.dtype)], dim=1))
        # Edge shifts in units of the window side; a window is 2x the box, so 0.5 is a box length.
        refined = candidate + 0.5 * torch.tanh(self.box_out(h).float())
        return refined, self.iou_out(h).float().squeeze(1)


def refiner_loss(refined: torch.Tensor, iou_logit: torch.Tensor, target: torch.Tensor,
                 positive: torch.Tensor) -> tuple[torch.Tensor, dict]:
    """Box loss (GIoU + L1, positives only) + IoU-score loss (BCE towards the refined box's IoU
    with its truth on positives, 0 on negatives).

    refined (B, 4), iou_logit (B,), target (B, 4) normalised truth (any value where not positive),
    positive (B,) bool.
    """
    score_target = torch.zeros_like(iou_logit)
    box = refined.new_zeros(())
    if positive.any():
        iou, giou = pairwise_giou(refined[positive], target[positive])
        box = (1.0 - giou).mean() + 5.0 * F.l1_loss(refined[positive], target[positive])
        score_target[positive] = iou.detach()
    score = F.binary_cross_entropy_with_logits(iou_logit, score_target)
    return box + score, {"box": float(box.detach()), "score": float(score.detach())}


class BoxRefiner:
    """Inference wrapper: handle candidates in, corrected boxes and re-ranked scores out.

    net: a trained HandleRefinerNet (eval mode); backend: "onnxruntime" (CPU default) or
    "torch"; num_threads: CPU threads.
    """

    def __init__(self, net: HandleRefinerNet, metadata: dict | None = None, backend: str = "onnxruntime",
                 num_threads: int = 2, source: str = "in memory") -> None:
        if backend not in ("onnxruntime", "torch"):
            raise ValueError(f"backend: expected 'onnxruntime' or 'torch', got {backend!r}")
        self.net = net.eval()
        self.config: RefinerConfig = net.config
        self.metadata = dict(metadata or {})
        self.backend = backend
        self.num_threads = int(num_threads)
        self.source = source
        self._session = self._make_session() if backend == "onnxruntime" else None

    def _make_session(self):
        import onnxruntime as ort

        size = self.config.crop_size
        buffer = io.BytesIO()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(self.net, (torch.zeros(2, 3, size, size), torch.zeros(2, 4)), buffer,
                              input_names=["crops", "candidate"], output_names=["refined", "iou_logit"],
                              dynamic_axes={"crops": {0: "n"}, "candidate": {0: "n"},
                                            "refined": {0: "n"}, "iou_logit": {0: "n"}},
                              opset_version=17, dynamo=False)
        options = ort.SessionOptions()
        options.intra_op_num_threads = self.num_threads
        options.inter_op_num_threads = 1
        options.log_severity_level = 3
        # Idle threads must not spin: HandleNet's session runs right after on the same cores.
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        return ort.InferenceSession(buffer.getvalue(), options, providers=["CPUExecutionProvider"])

    def run(self, image: np.ndarray, boxes_xyxy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Refine boxes (K, 4) original px on image (H, W, 3) uint8 -> (boxes (K, 4) px,
        predicted IoU (K,) in [0, 1])."""
        boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
        if len(boxes) == 0:
            return boxes, np.zeros(0)
        cfg = self.config
        windows = candidate_windows(boxes, cfg.context, cfg.min_window_px)
        crops = extract_crops(image, windows, cfg.crop_size)
        batch = np.ascontiguousarray(crops.transpose(0, 3, 1, 2), dtype=np.float32) / np.float32(255.0)
        candidate = normalise_boxes(boxes, windows).astype(np.float32)
        if self._session is not None:
            refined, logit = self._session.run(None, {"crops": batch, "candidate": candidate})
        else:
            previous = torch.get_num_threads()
            torch.set_num_threads(self.num_threads)
            try:
                with torch.inference_mode():
                    r, lg = self.net(torch.from_numpy(batch), torch.from_numpy(candidate))
                refined, logit = r.numpy(), lg.numpy()
            finally:
                torch.set_num_threads(previous)
        out = denormalise_boxes(refined, windows)
        height, width = image.shape[:2]
        out[:, [0, 2]] = out[:, [0, 2]].clip(0.0, width)  # like stage 1's boxes: inside the image
        out[:, [1, 3]] = out[:, [1, 3]].clip(0.0, height)
        out[:, 2:] = np.maximum(out[:, 2:], out[:, :2])  # x1 >= x0, y1 >= y0
        return out, 1.0 / (1.0 + np.exp(-np.asarray(logit, dtype=np.float64)))

    def min_candidate_score(self, score_threshold: float) -> float:
        """Lowest stage-1 score worth refining: ``candidate_threshold``, or higher where even a
        predicted IoU of 1 could not lift the fused score to ``score_threshold``."""
        w = self.config.score_weight
        reachable = score_threshold ** (1.0 / (1.0 - w)) if w < 1.0 else 0.0
        return max(self.config.candidate_threshold, reachable)

    def refine(self, image: np.ndarray, boxes_xyxy: np.ndarray, scores: np.ndarray,
               score_threshold: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Handle candidates (K, 4) px with stage-1 scores (K,) -> refined, re-scored, NMS-ed
        boxes (M, 4) px and scores (M,) >= score_threshold, best first. The best
        ``max_candidates`` candidates above ``min_candidate_score`` are refined; others dropped."""
        boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
        scores = np.asarray(scores, dtype=np.float64).reshape(-1)
        if len(scores) != len(boxes):
            raise ValueError(f"scores: expected {len(boxes)} values, got {len(scores)}")
        cfg = self.config
        keep = np.flatnonzero(scores >= self.min_candidate_score(score_threshold))
        keep = keep[np.argsort(-scores[keep], kind="stable")][:cfg.max_candidates]
        if len(keep) == 0:
            return np.zeros((0, 4)), np.zeros(0)
        refined, quality = self.run(image, boxes[keep])
        fused = scores[keep] ** (1.0 - cfg.score_weight) * quality ** cfg.score_weight
        order = nms(refined, fused, cfg.nms_iou)
        order = order[fused[order] >= score_threshold]
        return refined[order], fused[order]


def save_refiner(path: str | Path, net: HandleRefinerNet, metadata: dict) -> None:
    save_network(path, REFINER_FORMAT, net, net.config, metadata)


def load_refiner(path: str | Path, backend: str = "onnxruntime", num_threads: int = 2,
                 **overrides) -> BoxRefiner:
    """A BoxRefiner from a ``train-refiner`` weights file; ``overrides`` replace inference settings
    of its config (e.g. ``score_weight``, ``max_candidates``)."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"refiner: no weights file at {path}")
    blob = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(blob, dict) or blob.get("format") != REFINER_FORMAT:
        raise ValueError(f"refiner: {path} is not a {REFINER_FORMAT} weights file")
    config = RefinerConfig.from_dict({**blob["config"], **overrides})
    net = HandleRefinerNet(config)
    net.load_state_dict(blob["state_dict"])
    return BoxRefiner(net, dict(blob.get("metadata", {})), backend=backend, num_threads=num_threads,
                      source=str(path))


def match_candidates(candidates: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For candidates (K, 4) and truth boxes (G, 4): (index of the best-overlapping truth (K,),
    that IoU (K,)); index -1 and IoU 0 without truth."""
    if len(truth) == 0 or len(candidates) == 0:
        return np.full(len(candidates), -1, dtype=np.int64), np.zeros(len(candidates))
    iou = box_iou(candidates, truth)
    best = iou.argmax(1)
    return best, iou[np.arange(len(candidates)), best]
