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
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .boxes import box_iou
from .configs import RefinerConfig
from .crops import candidate_windows, denormalise_boxes, extract_crops, normalise_boxes
from .model import load_torch_file, pairwise_giou, save_network
from .runtime import CONFIG_KEY, DETECTOR_SHA_KEY, SHA_KEY, RefinerRuntime, file_sha256, ort_session

__all__ = ["RefinerConfig", "HandleRefinerNet", "BoxRefiner", "candidate_windows", "extract_crops",
           "normalise_boxes", "denormalise_boxes", "refiner_loss", "load_refiner", "save_refiner",
           "match_candidates", "REFINER_FORMAT", "DEFAULT_REFINER_WEIGHTS", "write_refiner_sidecar"]

REFINER_FORMAT = "doorkit-handle-refiner-v1"
DEFAULT_REFINER_WEIGHTS = Path(__file__).resolve().parent / "weights" / "handle_refiner.pt"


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


class BoxRefiner(RefinerRuntime):
    """Inference wrapper: handle candidates in, corrected boxes and re-ranked scores out
    (``run``, ``refine``: runtime.RefinerRuntime).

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
        self._session = ort_session(_export_refiner_onnx(self.net), self.num_threads, spinning=False) \
            if backend == "onnxruntime" else None

    def _forward(self, batch: np.ndarray, candidate: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._session is not None:
            refined, logit = self._session.run(None, {"crops": batch, "candidate": candidate})
            return refined, logit
        previous = torch.get_num_threads()
        torch.set_num_threads(self.num_threads)
        try:
            with torch.inference_mode():
                r, lg = self.net(torch.from_numpy(batch), torch.from_numpy(candidate))
            return r.numpy(), lg.numpy()
        finally:
            torch.set_num_threads(previous)


def _export_refiner_onnx(net: HandleRefinerNet) -> bytes:
    size = net.config.crop_size
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(net, (torch.zeros(2, 3, size, size), torch.zeros(2, 4)), buffer,
                          input_names=["crops", "candidate"], output_names=["refined", "iou_logit"],
                          dynamic_axes={"crops": {0: "n"}, "candidate": {0: "n"},
                                        "refined": {0: "n"}, "iou_logit": {0: "n"}},
                          opset_version=17, dynamo=False)
    return buffer.getvalue()


def write_refiner_sidecar(path: str | Path) -> Path:
    """Write ``<refiner>.onnx`` beside a refiner weights file, tagged with its SHA-256, its config
    and the HandleNet weights it was trained on (runtime.py runs it without torch)."""
    import json

    import onnx

    path = Path(path)
    refiner = load_refiner(path, backend="torch")
    model = onnx.load_from_string(_export_refiner_onnx(refiner.net))
    for key, value in ((SHA_KEY, file_sha256(path)), (CONFIG_KEY, json.dumps(refiner.config.to_dict())),
                       (DETECTOR_SHA_KEY, str(refiner.metadata.get("detector_sha256", "")))):
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    out = path.with_suffix(".onnx")
    onnx.save(model, str(out))
    return out


def save_refiner(path: str | Path, net: HandleRefinerNet, metadata: dict) -> None:
    save_network(path, REFINER_FORMAT, net, net.config, metadata)


def load_refiner(path: str | Path, backend: str = "onnxruntime", num_threads: int = 2,
                 **overrides) -> BoxRefiner:
    """A BoxRefiner from a ``train-refiner`` weights file; ``overrides`` replace inference settings
    of its config (e.g. ``score_weight``, ``max_candidates``)."""
    path = Path(path)
    blob = load_torch_file(path, "refiner")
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
