"""Frame selection over the l frames of a capture: drop blurry, stale and near-duplicate frames.

The paper filters frames before localisation: a blurry frame (low variance of the Laplacian)
smears the handle's edges, a stale one no longer shows where the robot is, and a near-duplicate
adds cost without new information. Selection never drops every frame: the sharpest fresh frame
always survives, so downstream stages can still answer.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.geometry.se3 import rotation_angle
from pipeline.io.capture import Capture

__all__ = ["FrameSelectConfig", "FrameSelection", "laplacian_variance", "select_frames"]


@dataclass(frozen=True)
class FrameSelectConfig:
    """Thresholds for frame selection.

    blur_relative_min: a frame is blurry when its Laplacian variance is below this fraction of
        the sharpest frame's (scene-independent, unitless).
    blur_absolute_min: optional absolute floor on the Laplacian variance [grey level^2] of the
        half-resolution grey image; None disables it (the value depends on scene texture).
    max_age_s: frames whose timestamp is older than the newest by more than this [s] are stale.
    duplicate_max_image_diff: mean absolute grey difference [grey levels, 0-255] below which two
        frames look the same.
    duplicate_max_depth_diff_m: median absolute depth difference [m] over pixels valid in both
        frames below which the depth looks the same.
    duplicate_max_motion_m / duplicate_max_rotation_rad: camera motion between the two frames
        [m] / [rad] below which the view is the same (ignored when the capture has no X_WC).
    analysis_scale: images are shrunk by this integer factor before the comparisons (speed).
    """

    blur_relative_min: float = 0.35
    blur_absolute_min: float | None = None
    max_age_s: float = 2.0
    duplicate_max_image_diff: float = 0.5
    duplicate_max_depth_diff_m: float = 0.0005
    duplicate_max_motion_m: float = 0.002
    duplicate_max_rotation_rad: float = 0.005
    analysis_scale: int = 2

    def __post_init__(self) -> None:
        if not 0.0 <= self.blur_relative_min <= 1.0:
            raise ValueError(f"blur_relative_min: must be in [0, 1], got {self.blur_relative_min}")
        if self.max_age_s <= 0:
            raise ValueError(f"max_age_s: must be > 0 s, got {self.max_age_s}")
        if self.analysis_scale < 1:
            raise ValueError(f"analysis_scale: must be >= 1, got {self.analysis_scale}")


@dataclass(frozen=True)
class FrameSelection:
    """kept (k,) frame indices in capture order; reasons maps each dropped index to why;
    sharpness (l,) Laplacian variances; reference the index of the sharpest kept frame."""

    kept: tuple[int, ...]
    reasons: dict[int, str]
    sharpness: np.ndarray
    reference: int


def _grey_small(color: np.ndarray, scale: int) -> np.ndarray:
    grey = cv2.cvtColor(color, cv2.COLOR_RGB2GRAY)
    if scale > 1:
        grey = cv2.resize(grey, (grey.shape[1] // scale, grey.shape[0] // scale), interpolation=cv2.INTER_AREA)
    return grey


def laplacian_variance(grey: np.ndarray) -> float:
    """Variance of the Laplacian of a grey image (H, W) uint8: the usual focus measure."""
    lap = cv2.Laplacian(grey, cv2.CV_32F, ksize=3)
    _, std = cv2.meanStdDev(lap)
    return float(std[0, 0] ** 2)


def _is_duplicate(capture: Capture, i: int, j: int, greys: list[np.ndarray], config: FrameSelectConfig) -> bool:
    """Frame i repeats frame j: same image, same depth and (when posed) the same camera pose."""
    image_diff = float(cv2.absdiff(greys[i], greys[j]).mean())
    if image_diff > config.duplicate_max_image_diff:
        return False
    s = config.analysis_scale
    di = capture.depth[i, ::s, ::s]
    dj = capture.depth[j, ::s, ::s]
    both = (di > 0) & (dj > 0)
    if np.any(both):
        depth_diff = float(np.median(np.abs(di[both].astype(np.int32) - dj[both].astype(np.int32)))) * capture.depth_scale
        if depth_diff > config.duplicate_max_depth_diff_m:
            return False
    if capture.X_WC is not None:
        Xi, Xj = capture.X_WC[i], capture.X_WC[j]
        if np.linalg.norm(Xi[:3, 3] - Xj[:3, 3]) > config.duplicate_max_motion_m:
            return False
        if float(rotation_angle(Xi[:3, :3].T @ Xj[:3, :3])) > config.duplicate_max_rotation_rad:
            return False
    return True


def select_frames(capture: Capture, config: FrameSelectConfig = FrameSelectConfig()) -> FrameSelection:
    """Choose the frames worth localising from.

    Order of tests: stale (timestamp), blurry (Laplacian variance), then near-duplicate of an
    earlier kept frame (newest frames are visited first so the freshest copy is kept).
    """
    l = capture.n_frames
    if l == 1 and config.blur_absolute_min is None:  # nothing to compare against: keep it
        return FrameSelection(kept=(0,), reasons={}, sharpness=np.full(1, np.nan), reference=0)
    greys = [_grey_small(capture.color[i], config.analysis_scale) for i in range(l)]
    sharpness = np.array([laplacian_variance(g) for g in greys])
    reasons: dict[int, str] = {}

    if capture.timestamp is not None:
        newest = float(np.max(capture.timestamp))
        age = newest - capture.timestamp
        for i in np.nonzero(age > config.max_age_s)[0]:
            reasons[int(i)] = f"stale: {age[i]:.3f} s older than the newest frame (max {config.max_age_s} s)"
    fresh = [i for i in range(l) if i not in reasons]

    best_sharpness = float(max(sharpness[i] for i in fresh))
    for i in fresh:
        if best_sharpness > 0 and sharpness[i] < config.blur_relative_min * best_sharpness:
            reasons[i] = (f"blurry: Laplacian variance {sharpness[i]:.1f} < {config.blur_relative_min:.2f} x "
                          f"sharpest {best_sharpness:.1f}")
        elif config.blur_absolute_min is not None and sharpness[i] < config.blur_absolute_min:
            reasons[i] = f"blurry: Laplacian variance {sharpness[i]:.1f} < {config.blur_absolute_min:.1f}"

    # Newest first, so a duplicate pair keeps its most recent member.
    order = sorted((i for i in fresh if i not in reasons),
                   key=lambda i: (-(capture.timestamp[i] if capture.timestamp is not None else i), -i))
    kept: list[int] = []
    for i in order:
        twin = next((j for j in kept if _is_duplicate(capture, i, j, greys, config)), None)
        if twin is None:
            kept.append(i)
        else:
            reasons[i] = f"duplicate of frame {twin}"

    if not kept:  # every fresh frame was blurry: keep the sharpest fresh one rather than nothing
        best = max(fresh, key=lambda i: sharpness[i])
        reasons.pop(best, None)
        kept = [best]
    kept_sorted = tuple(sorted(kept))
    reference = max(kept_sorted, key=lambda i: sharpness[i])
    return FrameSelection(kept=kept_sorted, reasons=reasons, sharpness=sharpness, reference=int(reference))
