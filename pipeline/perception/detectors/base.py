"""The HandleDetector interface: an image in, scored class boxes out."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Detection", "HandleDetector", "DOORDETECT_CLASSES", "widen_box", "detections_from_arrays"]

# Class order of the DoorDetect dataset (obj.names).
DOORDETECT_CLASSES = ("door", "handle", "cabinet door", "refrigerator door")


@dataclass(frozen=True)
class Detection:
    """One box: box_xyxy (4,) pixels [x0, y0, x1, y1] in the input image, score in [0, 1], class name."""

    box_xyxy: np.ndarray
    score: float
    class_name: str


@runtime_checkable
class HandleDetector(Protocol):
    """Anything that boxes objects in an RGB image (H, W, 3) uint8.

    ``name`` identifies the detector in estimates ("prior", "torch", "onnx", "darknet").
    """

    name: str

    def detect(self, color: np.ndarray) -> list[Detection]:
        ...


def widen_box(box_xyxy: np.ndarray, margin_px: float, width: int, height: int) -> np.ndarray:
    """Widen a box by ``margin_px`` on every side, clipped to the image (the paper's widening)."""
    x0, y0, x1, y1 = np.asarray(box_xyxy, dtype=float)
    return np.array([max(0.0, x0 - margin_px), max(0.0, y0 - margin_px),
                     min(float(width), x1 + margin_px), min(float(height), y1 + margin_px)])


def detections_from_arrays(boxes_xyxy: np.ndarray, scores: np.ndarray, class_ids: np.ndarray,
                           class_names: tuple[str, ...] | list[str]) -> list[Detection]:
    """Kept boxes (K, 4), scores (K,) and class ids (K,) -> Detection objects in the same order."""
    return [Detection(box_xyxy=b, score=float(s), class_name=class_names[int(c)])
            for b, s, c in zip(boxes_xyxy, scores, class_ids)]
