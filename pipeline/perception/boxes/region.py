"""With a map, the learned detector looks only where the mapped handle can be: a square window
around the projected prior box, at the scale the network sees whole frames.

A 1280 x 720 frame through EfficientNet-Lite0 at 640 px costs ~40 ms on two cores; the window
around a handle at 0.5-2 m is a tenth of the frame, and the network at 160-320 px reads it in a
third of that. The window keeps the whole-frame scale (``scale`` of the native pixels, 0.5 for a
1280-wide frame at a 640-px input), so the boxes are those the network would give on the frame,
and is capped at ``max_input_px`` (close handles are large, a coarser look is enough).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..detectors.base import Detection, HandleDetector

__all__ = ["RegionConfig", "region_window", "detect_in_region"]


@dataclass(frozen=True)
class RegionConfig:
    """context: window side / the prior box's longest side [-]; min_window_px: smallest window
    side in the frame [px]; scale: network pixels per frame pixel in the window (None: the
    network's whole-frame scale, its input side / the frame's longer side) [-]; max_input_px,
    min_input_px: bounds of the network's input side for the window [px, multiples of 32]."""

    context: float = 3.0
    min_window_px: int = 256
    scale: float | None = None
    max_input_px: int = 320
    min_input_px: int = 128

    def __post_init__(self) -> None:
        if self.context < 1.0:
            raise ValueError(f"context: the window must hold the prior box (>= 1), got {self.context}")
        if self.min_window_px < 32:
            raise ValueError(f"min_window_px: must be >= 32 px, got {self.min_window_px}")
        if self.scale is not None and not 0.05 <= self.scale <= 4.0:
            raise ValueError(f"scale: must be in [0.05, 4] network px per frame px, got {self.scale}")
        if self.min_input_px % 32 or self.max_input_px % 32 or not 32 <= self.min_input_px <= self.max_input_px:
            raise ValueError("min_input_px / max_input_px: multiples of 32 with 32 <= min <= max required")


def region_window(prior_box: np.ndarray, width: int, height: int, config: RegionConfig) -> tuple[int, int, int, int]:
    """Integer (x0, y0, x1, y1) of the square window around ``prior_box`` (4,) [px], shifted to lie
    inside the width x height frame (and cut to it when the frame is smaller)."""
    box = np.asarray(prior_box, dtype=float)
    if box.shape != (4,) or not np.all(np.isfinite(box)):
        raise ValueError(f"prior_box: expected 4 finite pixel coordinates, got {box}")
    side = max(config.min_window_px, config.context * max(box[2] - box[0], box[3] - box[1]))
    side = int(min(round(side), width, height))
    cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
    x0 = int(np.clip(round(cx - side / 2), 0, width - side))
    y0 = int(np.clip(round(cy - side / 2), 0, height - side))
    return x0, y0, x0 + side, y0 + side


def _input_side(window_side: int, frame_long_side: int, detector, config: RegionConfig) -> int:
    scale = config.scale if config.scale is not None else detector.input_size / frame_long_side
    side = int(round(window_side * scale / 32.0)) * 32
    return int(np.clip(side, config.min_input_px, config.max_input_px))


def detect_in_region(detector: HandleDetector, color: np.ndarray, prior_box: np.ndarray,
                     config: RegionConfig = RegionConfig()) -> list[Detection] | None:
    """The detector's boxes in the window around ``prior_box``, in frame pixels, best first; None
    when the detector cannot run at another input size (then the caller runs it on the frame)."""
    if not getattr(detector, "any_input_size", False) or not hasattr(detector, "predict"):
        return None
    height, width = color.shape[:2]
    x0, y0, x1, y1 = region_window(prior_box, width, height, config)
    side = _input_side(x1 - x0, max(width, height), detector, config)
    boxes, scores, class_ids = detector.predict(np.ascontiguousarray(color[y0:y1, x0:x1]), input_size=side)
    boxes = np.asarray(boxes, dtype=float).reshape(-1, 4) + np.array([x0, y0, x0, y0], dtype=float)
    names = detector.class_names
    order = np.argsort(-np.asarray(scores, dtype=float), kind="stable")
    return [Detection(box_xyxy=boxes[k].copy(), score=float(scores[k]),
                      class_name=names[int(class_ids[k])]) for k in order]
