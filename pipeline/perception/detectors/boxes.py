"""Box utilities shared by every learned detector: letterboxing, IoU and non-maximum suppression.

All boxes are ``(N, 4)`` arrays ``[x0, y0, x1, y1]`` in pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["Letterbox", "letterbox", "downscale", "box_iou", "nms", "batched_nms", "select_detections", "PAD_VALUE"]

# Grey padding, the value YOLO implementations use, so exported third-party models see what they
# were trained on.
PAD_VALUE = 114


@dataclass(frozen=True)
class Letterbox:
    """How an image was fitted into a network input: ``input = original * scale + pad``.

    scale: input pixels per original pixel; pad_x, pad_y: left / top padding [input px];
    size: the input's longer side [px] (its only side when square); original_hw: (height, width) of
    the original image [px].
    """

    scale: float
    pad_x: float
    pad_y: float
    size: int
    original_hw: tuple[int, int]

    def to_original(self, boxes_xyxy: np.ndarray) -> np.ndarray:
        """Map boxes (N, 4) from network input pixels back to the original image, clipped to it."""
        boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4).copy()
        boxes[:, [0, 2]] = (boxes[:, [0, 2]] - self.pad_x) / self.scale
        boxes[:, [1, 3]] = (boxes[:, [1, 3]] - self.pad_y) / self.scale
        height, width = self.original_hw
        boxes[:, [0, 2]] = boxes[:, [0, 2]].clip(0.0, width)
        boxes[:, [1, 3]] = boxes[:, [1, 3]].clip(0.0, height)
        return boxes

    def to_input(self, boxes_xyxy: np.ndarray) -> np.ndarray:
        """Map boxes (N, 4) from original image pixels into network input pixels."""
        boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4).copy()
        boxes[:, [0, 2]] = boxes[:, [0, 2]] * self.scale + self.pad_x
        boxes[:, [1, 3]] = boxes[:, [1, 3]] * self.scale + self.pad_y
        return boxes


def downscale(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """Resize ``image`` (H, W, C) uint8 to (height, width, C) with area-like anti-aliasing.

    ``cv2.INTER_AREA`` at a non-integer factor (1280 -> 416) costs 4-7 ms; halving by exact 2x2 means
    while the image is at least twice the target, then bilinear over the remaining factor (< 2),
    costs < 1 ms and differs from it by < 1 grey level on average (photos). Pixel centres map as in
    a direct ``cv2.resize``. Enlarging is bilinear.
    """
    src_h, src_w = image.shape[:2]
    while src_w >= 2 * width and src_h >= 2 * height:
        image = cv2.resize(image, (src_w // 2, src_h // 2), interpolation=cv2.INTER_AREA)
        src_h, src_w = image.shape[:2]
    if (src_w, src_h) == (width, height):
        return image
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_LINEAR)


def letterbox(image: np.ndarray, size: int, pad_value: int = PAD_VALUE,
              stride: int | None = None) -> tuple[np.ndarray, Letterbox]:
    """Resize ``image`` (H, W, 3) uint8 so its longer side is ``size``, keeping its aspect ratio,
    and pad it, centred, to the network's input.

    stride None: a (size, size, 3) square. stride s [px]: the shorter side is padded only up to the
    next multiple of s (rectangular inference, as YOLO's validation does): a 16:9 frame at 416
    becomes 416 x 256 instead of 416 x 416, 38 % less network work, for a fully convolutional
    network whose strides divide s. Returns the padded image and the mapping back to original pixels.
    """
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image: expected (H, W, 3), got shape {image.shape}")
    if size <= 0:
        raise ValueError(f"size: must be positive, got {size}")
    if stride is not None and (stride <= 0 or size % stride):
        raise ValueError(f"stride: must be a positive divisor of size {size}, got {stride}")
    height, width = image.shape[:2]
    scale = size / max(height, width)
    new_w, new_h = max(1, round(width * scale)), max(1, round(height * scale))
    resized = downscale(image, new_w, new_h)
    out_w, out_h = (size, size) if stride is None else (-(-new_w // stride) * stride, -(-new_h // stride) * stride)
    pad_x, pad_y = (out_w - new_w) // 2, (out_h - new_h) // 2
    out = np.full((out_h, out_w, 3), pad_value, dtype=np.uint8)
    out[pad_y:pad_y + new_h, pad_x:pad_x + new_w] = resized
    # The effective scale per axis differs by rounding; use the exact one along the longer side.
    return out, Letterbox(scale=scale, pad_x=float(pad_x), pad_y=float(pad_y), size=size,
                          original_hw=(height, width))


def box_iou(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """IoU matrix (N, M) between boxes_a (N, 4) and boxes_b (M, 4)."""
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 4)
    area_a = (a[:, 2] - a[:, 0]).clip(0) * (a[:, 3] - a[:, 1]).clip(0)
    area_b = (b[:, 2] - b[:, 0]).clip(0) * (b[:, 3] - b[:, 1]).clip(0)
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    wh = (rb - lt).clip(0)
    inter = wh[..., 0] * wh[..., 1]
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def nms(boxes_xyxy: np.ndarray, scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Greedy non-maximum suppression. Returns indices of kept boxes, highest score first.

    A box is dropped when its IoU with a higher-scoring kept box exceeds ``iou_threshold``.
    """
    boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    if len(boxes) != len(scores):
        raise ValueError(f"scores: expected {len(boxes)} values, got {len(scores)}")
    order = np.argsort(-scores, kind="stable")
    iou = box_iou(boxes[order], boxes[order])
    suppressed = np.zeros(len(order), dtype=bool)
    keep = []
    # One pass per kept box (not per pixel): each kept box suppresses its overlaps at once.
    for i in range(len(order)):
        if suppressed[i]:
            continue
        keep.append(order[i])
        suppressed |= iou[i] > iou_threshold
    return np.asarray(keep, dtype=np.int64)


def batched_nms(boxes_xyxy: np.ndarray, scores: np.ndarray, class_ids: np.ndarray,
                iou_threshold: float) -> np.ndarray:
    """Per-class NMS: boxes of different classes never suppress each other. Returns kept indices."""
    boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    if len(boxes) == 0:
        return np.zeros(0, dtype=np.int64)
    class_ids = np.asarray(class_ids).reshape(-1)
    # Shift each class into its own far-apart region so one NMS call separates them.
    offset = (boxes.max() + 1.0) * class_ids.astype(np.float64)
    return nms(boxes + offset[:, None], scores, iou_threshold)


def select_detections(boxes_xyxy: np.ndarray, class_scores: np.ndarray, score_threshold: float,
                      iou_threshold: float = 0.5, max_detections: int = 100,
                      max_candidates: int = 1000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """From dense predictions to final boxes: every (box, class) pair scoring >= score_threshold
    is a candidate (the best ``max_candidates``), then per-class NMS, best ``max_detections``.

    boxes_xyxy (N, 4), class_scores (N, C) in [0, 1]. Returns (boxes (K, 4), scores (K,),
    class_ids (K,)), highest score first.
    """
    boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    scores = np.asarray(class_scores, dtype=np.float64)
    if scores.ndim != 2 or len(scores) != len(boxes):
        raise ValueError(f"class_scores: expected ({len(boxes)}, C), got {scores.shape}")
    box_idx, cls_idx = np.nonzero(scores >= score_threshold)
    cand_scores = scores[box_idx, cls_idx]
    if len(cand_scores) > max_candidates:
        top = np.argpartition(-cand_scores, max_candidates - 1)[:max_candidates]
        box_idx, cls_idx, cand_scores = box_idx[top], cls_idx[top], cand_scores[top]
    keep = batched_nms(boxes[box_idx], cand_scores, cls_idx, iou_threshold)[:max_detections]
    return boxes[box_idx[keep]], cand_scores[keep], cls_idx[keep].astype(np.int64)
