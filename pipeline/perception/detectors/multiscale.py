"""Handle boxes at more than one scale, for frames without a map.

HandleNet letterboxes a frame to 416 px on its longer side. A handle seen from 0.3 m can fill half
of a 1280 x 720 frame (150-350 input px at 416, larger than most handles it learnt), and a flush pull
at 1.5 m is a few input px wide; either may get no handle box at 416. When the first pass boxes no
handle, ``handles_at_scales`` runs the same network at other input sizes - coarser ones make a
close-up handle look like the handles it learnt, a finer one gives a far handle more pixels - and on
native-resolution tiles of the door boxes the first pass found (1 image px = 1 network px), then
merges the handle boxes of all passes by NMS. The sidecar takes any input size (dynamic axes), so
each pass is the same network, not a retrained one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import Detection, detections_from_arrays
from .boxes import nms

__all__ = ["MultiScaleConfig", "handles_at_scales", "door_tiles", "DOOR_CLASSES"]

# the DoorDetect classes a handle sits on
DOOR_CLASSES = ("door", "cabinet door", "refrigerator door")


@dataclass(frozen=True)
class MultiScaleConfig:
    """input_sizes_px: the letterbox's longer side of each extra pass [px, multiples of 32; run
    only by a detector whose network takes any size]; tile_overlap_px: overlap of the
    native-resolution tiles cut from the door boxes, each the network's own input side [px] (a
    handle cut by one tile's edge lies whole in the next); max_tiles: at most this many tiles per
    frame (largest door boxes first; 0: no tiles); door_score: a door box scoring at least this is
    tiled; nms_iou: one handle's boxes from several passes are merged at this IoU; seed: unused
    (the passes are deterministic), kept for the config convention."""

    input_sizes_px: tuple[int, ...] = (320, 256, 640)
    tile_overlap_px: int = 96
    max_tiles: int = 8
    door_score: float = 0.3
    nms_iou: float = 0.5
    seed: int = 0

    def __post_init__(self) -> None:
        if any(s <= 0 or s % 32 for s in self.input_sizes_px):
            raise ValueError(f"input_sizes_px: positive multiples of 32 required, got {self.input_sizes_px}")
        if self.tile_overlap_px < 0 or self.max_tiles < 0 or not 0.0 < self.nms_iou <= 1.0:
            raise ValueError("tile_overlap_px >= 0, max_tiles >= 0 and nms_iou in (0, 1] required")


def _starts(lo: int, hi: int, tile: int, step: int) -> list[int]:
    """Tile origins covering [lo, hi) with tiles of ``tile`` px every ``step`` px (the last flush with hi)."""
    if hi - lo <= tile:
        return [max(0, lo - (tile - (hi - lo)) // 2)]
    starts = list(range(lo, hi - tile, step))
    return starts + [hi - tile]


def door_tiles(door_boxes: np.ndarray, width: int, height: int, tile: int, config: MultiScaleConfig) -> np.ndarray:
    """Tiles (T, 4) [x0, y0, x1, y1] px of side ``tile`` covering the door boxes (K, 4) px, largest
    box first, at most ``config.max_tiles``; tiles lie inside the image where it is large enough."""
    if config.tile_overlap_px >= tile:
        raise ValueError(f"tile_overlap_px: must be < the tile side {tile}, got {config.tile_overlap_px}")
    step = tile - config.tile_overlap_px
    boxes = np.asarray(door_boxes, dtype=float).reshape(-1, 4)
    areas = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    tiles: list[tuple[int, int, int, int]] = []
    for b in boxes[np.argsort(-areas, kind="stable")]:
        x0, y0 = int(max(0.0, np.floor(b[0]))), int(max(0.0, np.floor(b[1])))
        x1, y1 = int(min(width, np.ceil(b[2]))), int(min(height, np.ceil(b[3])))
        for ty in _starts(y0, y1, tile, step):
            for tx in _starts(x0, x1, tile, step):
                tx0, ty0 = min(tx, max(0, width - tile)), min(ty, max(0, height - tile))
                t = (tx0, ty0, min(width, tx0 + tile), min(height, ty0 + tile))
                if t not in tiles:
                    tiles.append(t)
    return np.array(tiles[:config.max_tiles], dtype=np.int64).reshape(-1, 4)


def handles_at_scales(detector, color: np.ndarray, first: list[Detection],
                      config: MultiScaleConfig = MultiScaleConfig()) -> list[Detection]:
    """Handle boxes of ``detector`` (a learned detector: ``class_names``, ``input_size`` and
    ``predict(color, input_size=...)``) on ``color`` (H, W, 3) uint8 at ``config.input_sizes_px``
    (when its network takes any size: ``any_input_size``) and on native tiles of the door boxes in
    ``first`` (the first pass's detections), merged by NMS, best first."""
    handle = detector.class_names.index("handle")
    boxes, scores = [], []
    for size in config.input_sizes_px if getattr(detector, "any_input_size", False) else ():
        b, s, ids = detector.predict(color, input_size=size)
        boxes.append(b[ids == handle])
        scores.append(s[ids == handle])
    if config.max_tiles:
        doors = np.array([d.box_xyxy for d in first if d.class_name in DOOR_CLASSES and d.score >= config.door_score])
        height, width = color.shape[:2]
        tile = int(detector.input_size)
        for x0, y0, x1, y1 in door_tiles(doors, width, height, tile, config):
            # a tile of the network's own input side: one image px per network px
            b, s, ids = detector.predict(np.ascontiguousarray(color[y0:y1, x0:x1]))
            keep = ids == handle
            boxes.append(b[keep] + np.array([x0, y0, x0, y0], dtype=float))
            scores.append(s[keep])
    all_boxes = np.concatenate(boxes) if boxes else np.zeros((0, 4))
    all_scores = np.concatenate(scores) if scores else np.zeros(0)
    if len(all_scores) == 0:
        return []
    order = nms(all_boxes, all_scores, config.nms_iou)
    return detections_from_arrays(all_boxes[order], all_scores[order], np.full(len(order), handle),
                                  detector.class_names)
