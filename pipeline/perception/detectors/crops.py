"""Candidate windows and crops for the handle-box refiner (torch-free; see refiner.py).

Coordinates: a window is ``[x0, y0, side]`` in original pixels; boxes inside it are normalised as
``(box - [x0, y0, x0, y0]) / side`` (0..1 across the crop).
"""

from __future__ import annotations

import cv2
import numpy as np

from .boxes import PAD_VALUE

__all__ = ["candidate_windows", "normalise_boxes", "denormalise_boxes", "extract_crops"]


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
    anti-aliasing at a tenth of ``INTER_AREA``'s cost. One pyramid serves all windows of an image:
    it is built once, up to the deepest level a window needs, over the part of the image those
    windows cover (aligned to that level's pixel grid, with a margin wider than the filters reach),
    so every crop equals the one from a whole-image pyramid (the refiner's 30 candidates overlap:
    pyramiding each one's neighbourhood cost 9 ms a frame, the whole image 2 ms).
    """
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image: expected (H, W, 3), got shape {image.shape}")
    windows = np.asarray(windows, dtype=np.float64).reshape(-1, 3)
    levels = np.floor(np.log2(np.maximum(windows[:, 2] / crop_size, 1.0))).astype(np.int64)
    height, width = image.shape[:2]
    deepest = int(levels.max(initial=0))
    pyramid, rx0, ry0 = [image], 0, 0
    if deepest > 0:
        deep = windows[levels > 0]
        step = 2 ** deepest
        margin = 4 * step  # the 5-tap filters of L levels reach < 2 * 2^L source pixels
        rx0 = int(min(max(0, np.floor((deep[:, 0].min() - margin) / step) * step), width))
        ry0 = int(min(max(0, np.floor((deep[:, 1].min() - margin) / step) * step), height))
        rx1 = int(min(width, max(rx0, np.ceil(((deep[:, 0] + deep[:, 2]).max() + margin) / step) * step)))
        ry1 = int(min(height, max(ry0, np.ceil(((deep[:, 1] + deep[:, 2]).max() + margin) / step) * step)))
        if rx1 > rx0 and ry1 > ry0:
            source = image[ry0:ry1, rx0:rx1]
            for _ in range(deepest):
                source = cv2.pyrDown(source)
                pyramid.append(source)
        else:  # the deep windows lie wholly outside the image
            pyramid += [None] * deepest
    crops = np.empty((len(windows), crop_size, crop_size, 3), dtype=np.uint8)
    for k, ((x0, y0, side), level) in enumerate(zip(windows, levels)):  # one warp per crop
        level = int(level)
        source = pyramid[level]
        if source is None:
            crops[k] = PAD_VALUE
            continue
        ox, oy = (rx0, ry0) if level > 0 else (0, 0)  # where the level's source starts in the image
        f = 1.0 / 2 ** level  # level pixels per original pixel
        a = crop_size / (side * f)
        # pyrDown centres level pixel i on source pixel 2i, so level L's continuous coordinate is
        # u = f (x - ox) + (1 - f) / 2; crop = a (u - (1 - f) / 2) - a f (x0 - ox), centres at +0.5.
        shift = 0.5 * a * f - 0.5
        matrix = np.array([[a, 0.0, shift - a * f * (x0 - ox)], [0.0, a, shift - a * f * (y0 - oy)]])
        crops[k] = cv2.warpAffine(source, matrix, (crop_size, crop_size), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_CONSTANT, borderValue=(PAD_VALUE,) * 3)
    return crops
