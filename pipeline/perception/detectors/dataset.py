"""Training data for the handle detector: DoorDetect-layout folders, the seeded split, an in-memory
uint8 cache, augmentations (random scale/crop letterbox, mosaic, flip, colour jitter) and
simulator renders.

A DoorDetect-layout folder holds ``images/<id>.jpg`` and ``labels/<id>.txt`` (YOLO rows
``class cx cy w h`` normalised to [0, 1]; an empty file = no object).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .base import DOORDETECT_CLASSES
from .boxes import PAD_VALUE

__all__ = ["DEFAULT_DATA_DIR", "resolve_data_dir", "list_ids", "read_labels", "split_ids", "Sample",
           "load_samples", "augment", "mosaic", "colour_jitter", "photometric", "split_ids_with_test", "letterbox_sample", "synthetic_samples",
           "training_sim_config", "IMAGE_SUFFIXES"]

_REPO_ROOT = Path(__file__).resolve().parents[3]
# Relative to the repository root (the data lives beside the checkout, never inside it).
DEFAULT_DATA_DIR = "../shared/data/doordetect"
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")


def resolve_data_dir(path: str | os.PathLike | None = None) -> Path:
    """The data folder: ``path`` if given, else ``$DOORKIT_DATA``, else ../shared/data/doordetect
    beside the repository. A relative default is taken from the repository root."""
    if path is not None and str(path) != "":
        return Path(path).expanduser()
    env = os.environ.get("DOORKIT_DATA")
    chosen = Path(env).expanduser() if env else Path(DEFAULT_DATA_DIR)
    if chosen.is_absolute() or (env and chosen.exists()):
        return chosen
    return (_REPO_ROOT / chosen).resolve()


def list_ids(data_dir: Path) -> list[str]:
    """Sorted image ids (file stems) of a DoorDetect-layout folder."""
    images = Path(data_dir) / "images"
    if not images.is_dir():
        raise ValueError(f"data: {data_dir} has no images/ folder (DoorDetect layout: images/, labels/)")
    return sorted(p.stem for p in images.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def image_path(data_dir: Path, image_id: str) -> Path:
    for suffix in IMAGE_SUFFIXES:
        p = Path(data_dir) / "images" / f"{image_id}{suffix}"
        if p.exists():
            return p
    raise ValueError(f"data: no image for id {image_id!r} in {data_dir}/images")


def read_labels(path: Path, num_classes: int = len(DOORDETECT_CLASSES)) -> np.ndarray:
    """YOLO label file -> (G, 5) float rows [class, cx, cy, w, h] (normalised). Missing file = none."""
    path = Path(path)
    if not path.exists():
        return np.zeros((0, 5))
    rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
    if not rows:
        return np.zeros((0, 5))
    try:
        labels = np.asarray(rows, dtype=np.float64)
    except ValueError as exc:
        raise ValueError(f"labels: {path} is not YOLO format (class cx cy w h): {exc}") from None
    if labels.ndim != 2 or labels.shape[1] != 5:
        raise ValueError(f"labels: {path} rows must have 5 values, got shape {labels.shape}")
    if (labels[:, 0] < 0).any() or (labels[:, 0] >= num_classes).any():
        raise ValueError(f"labels: {path} has a class outside 0..{num_classes - 1}")
    return labels


def split_ids(ids: list[str], val_fraction: float = 0.15, seed: int = 0) -> tuple[list[str], list[str]]:
    """Fixed seeded split: sort the ids, permute with ``numpy.random.default_rng(seed)``, the first
    round(val_fraction * n) are validation. Returns (train_ids, val_ids), each sorted."""
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction: must be in [0, 1), got {val_fraction}")
    ordered = sorted(ids)
    perm = np.random.default_rng(seed).permutation(len(ordered))
    n_val = int(round(val_fraction * len(ordered)))
    val = sorted(ordered[i] for i in perm[:n_val])
    train = sorted(ordered[i] for i in perm[n_val:])
    return train, val


def split_ids_with_test(ids: list[str], val_fraction: float = 0.15, test_fraction: float = 0.10,
                        seed: int = 0) -> tuple[list[str], list[str], list[str]]:
    """(train, val, test): validation exactly as ``split_ids`` (so numbers stay comparable with
    weights trained on the two-way split), then round(test_fraction * n) of the remaining ids,
    taken with a second permutation (``default_rng([seed, 1])``), held back as a test split that
    neither training nor model selection sees. Each list sorted."""
    if not 0.0 <= test_fraction < 1.0 - val_fraction:
        raise ValueError(f"test_fraction: must be in [0, {1.0 - val_fraction:g}), got {test_fraction}")
    rest, val = split_ids(ids, val_fraction, seed)
    perm = np.random.default_rng([seed, 1]).permutation(len(rest))
    n_test = int(round(test_fraction * len(ids)))
    test = sorted(rest[i] for i in perm[:n_test])
    train = sorted(rest[i] for i in perm[n_test:])
    return train, val, test


@dataclass(frozen=True)
class Sample:
    """One training image: image (H, W, 3) uint8 RGB; boxes (G, 4) px [x0, y0, x1, y1] in it;
    class_ids (G,) int; source: "real" or "sim"."""

    image: np.ndarray
    boxes: np.ndarray
    class_ids: np.ndarray
    source: str = "real"
    image_id: str = ""


def _yolo_to_xyxy(labels: np.ndarray, width: int, height: int) -> np.ndarray:
    cx, cy, w, h = labels[:, 1] * width, labels[:, 2] * height, labels[:, 3] * width, labels[:, 4] * height
    return np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1).clip(
        0, [width, height, width, height])


def load_samples(data_dir: Path, ids: list[str], max_side: int | None = None) -> list[Sample]:
    """Decode images (RGB) and labels; with ``max_side`` shrink so the longer side <= max_side
    (the in-memory cache the trainer keeps)."""
    samples = []
    for image_id in ids:
        bgr = cv2.imread(str(image_path(data_dir, image_id)), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValueError(f"data: cannot decode image {image_id!r} in {data_dir}")
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        labels = read_labels(Path(data_dir) / "labels" / f"{image_id}.txt")
        h, w = rgb.shape[:2]
        boxes = _yolo_to_xyxy(labels, w, h)
        if max_side is not None and max(h, w) > max_side:
            scale = max_side / max(h, w)
            rgb = cv2.resize(rgb, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA)
            boxes = boxes * scale
        samples.append(Sample(image=np.ascontiguousarray(rgb), boxes=boxes,
                              class_ids=labels[:, 0].astype(np.int64), source="real", image_id=image_id))
    return samples


def _paste(canvas: np.ndarray, sample: Sample, scale: float, offset_xy: tuple[float, float],
           region: tuple[int, int, int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Paste ``sample`` scaled by ``scale`` with its top-left at ``offset_xy`` into ``canvas``
    (in place), only inside ``region`` = (x0, y0, x1, y1) (default: all of it). Returns the boxes
    that remain >= 40 % visible and >= 2 px, clipped to the region, and their class ids."""
    ch, cw = canvas.shape[:2]
    rx0, ry0, rx1, ry1 = region if region is not None else (0, 0, cw, ch)
    h, w = sample.image.shape[:2]
    new_w, new_h = max(1, round(w * scale)), max(1, round(h * scale))
    ox, oy = int(round(offset_xy[0])), int(round(offset_xy[1]))
    x0, y0 = max(ox, rx0), max(oy, ry0)
    x1, y1 = min(ox + new_w, rx1), min(oy + new_h, ry1)
    if x1 > x0 and y1 > y0:
        interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
        resized = cv2.resize(sample.image, (new_w, new_h), interpolation=interp)
        canvas[y0:y1, x0:x1] = resized[y0 - oy:y1 - oy, x0 - ox:x1 - ox]
    else:
        x1, y1 = x0, y0
    boxes = sample.boxes * scale + np.array([ox, oy, ox, oy], dtype=np.float64)
    clipped = boxes.copy()
    clipped[:, [0, 2]] = clipped[:, [0, 2]].clip(x0, x1)
    clipped[:, [1, 3]] = clipped[:, [1, 3]].clip(y0, y1)
    area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    width_c, height_c = clipped[:, 2] - clipped[:, 0], clipped[:, 3] - clipped[:, 1]
    keep = (width_c * height_c >= 0.4 * np.maximum(area, 1e-9)) & (width_c >= 2) & (height_c >= 2)
    return clipped[keep], sample.class_ids[keep]


def _place(sample: Sample, size: int, scale: float,
           offset_xy: tuple[float, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``sample`` scaled and pasted onto a fresh grey size x size canvas: (image, boxes, ids)."""
    canvas = np.full((size, size, 3), PAD_VALUE, dtype=np.uint8)
    boxes, ids = _paste(canvas, sample, scale, offset_xy)
    return canvas, boxes, ids


def letterbox_sample(sample: Sample, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Deterministic centred letterbox (validation): (image (S, S, 3), boxes (G, 4), class_ids)."""
    h, w = sample.image.shape[:2]
    scale = size / max(h, w)
    new_w, new_h = max(1, round(w * scale)), max(1, round(h * scale))
    return _place(sample, size, scale, ((size - new_w) // 2, (size - new_h) // 2))


def colour_jitter(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """HSV gains (hue +-0.015, saturation and value x[0.5, 1.5]) through lookup tables."""
    gains = rng.uniform(-1, 1, 3) * np.array([0.015, 0.5, 0.4]) + 1
    hue, sat, val = cv2.split(cv2.cvtColor(image, cv2.COLOR_RGB2HSV))
    x = np.arange(256, dtype=np.float64)
    lut_h = ((x * gains[0]) % 180).astype(np.uint8)
    lut_s = np.clip(x * gains[1], 0, 255).astype(np.uint8)
    lut_v = np.clip(x * gains[2], 0, 255).astype(np.uint8)
    hsv = cv2.merge((cv2.LUT(hue, lut_h), cv2.LUT(sat, lut_s), cv2.LUT(val, lut_v)))
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)


def _flip(image: np.ndarray, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w = image.shape[1]
    flipped = boxes.copy()
    flipped[:, 0], flipped[:, 2] = w - boxes[:, 2], w - boxes[:, 0]
    return np.ascontiguousarray(image[:, ::-1]), flipped


def photometric(image: np.ndarray, rng: np.random.Generator, blur_p: float = 0.2,
                exposure_p: float = 0.3) -> np.ndarray:
    """Camera effects beside the HSV jitter: with ``blur_p`` a Gaussian (sigma 0.5-1.5 px) or a
    motion blur (3-7 px, any direction), as a moving robot's frames have; with ``exposure_p`` an
    exposure gain (x0.5-1.6) with a gamma (0.7-1.4), saturating like an auto-exposure miss.
    Lookup tables and one filter: no per-pixel Python."""
    if rng.random() < blur_p:
        if rng.random() < 0.5:
            image = cv2.GaussianBlur(image, (0, 0), float(rng.uniform(0.5, 1.5)))
        else:
            length = int(rng.integers(3, 8))
            kernel = np.zeros((length, length), np.float32)
            kernel[length // 2, :] = 1.0 / length
            rotation = cv2.getRotationMatrix2D(((length - 1) / 2, (length - 1) / 2), float(rng.uniform(0, 180)), 1.0)
            kernel = cv2.warpAffine(kernel, rotation, (length, length))
            image = cv2.filter2D(image, -1, kernel / max(float(kernel.sum()), 1e-6))
    if rng.random() < exposure_p:
        gain, gamma = rng.uniform(0.5, 1.6), rng.uniform(0.7, 1.4)
        lut = np.clip(255.0 * (np.arange(256) / 255.0) ** gamma * gain, 0, 255).astype(np.uint8)
        image = cv2.LUT(image, lut)
    return image


def _crop_offset(sample: Sample, size: int, scale: float, rng: np.random.Generator,
                 object_p: float, object_class: int | None) -> tuple[float, float]:
    """Top-left of the scaled image in a size x size crop: uniform, or (with ``object_p``, when the
    image has an object of ``object_class``) placed so a random such object lies inside the crop
    at a random spot, so the small handles are not cropped away from most steps."""
    h, w = sample.image.shape[:2]
    new_w, new_h = w * scale, h * scale
    lo = np.array([min(0.0, size - new_w), min(0.0, size - new_h)])
    hi = np.array([max(0.0, size - new_w), max(0.0, size - new_h)])
    chosen = np.flatnonzero(sample.class_ids == object_class) if object_class is not None else np.zeros(0, int)
    if len(chosen) and rng.random() < object_p:
        box = sample.boxes[rng.choice(chosen)] * scale
        target = rng.uniform(0.15, 0.85, 2) * size  # where the object's centre lands in the crop
        offset = target - (box[:2] + box[2:]) / 2
        return tuple(np.clip(offset, lo, hi))
    return tuple(rng.uniform(lo, hi))


def augment(sample: Sample, size: int, rng: np.random.Generator,
            scale_range: tuple[float, float] = (0.6, 1.5), fit_side: int | None = None,
            object_p: float = 0.0, object_class: int | None = None,
            blur_p: float = 0.0, exposure_p: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random scale, random placement/crop, flip, colour jitter (and camera effects).

    The scale is relative to the letterbox fit of ``fit_side`` (default ``size``): with a
    ``fit_side`` larger than ``size`` the sample is a ``size`` crop of the image at the scale the
    network sees at inference, so a small crop trains a large input's object sizes."""
    h, w = sample.image.shape[:2]
    scale = (fit_side or size) / max(h, w) * rng.uniform(*scale_range)
    image, boxes, ids = _place(sample, size, scale, _crop_offset(sample, size, scale, rng, object_p, object_class))
    if rng.random() < 0.5:
        image, boxes = _flip(image, boxes)
    return photometric(colour_jitter(image, rng), rng, blur_p, exposure_p), boxes, ids


def mosaic(samples: list[Sample], size: int, rng: np.random.Generator,
           scale_range: tuple[float, float] = (0.6, 1.2), fit_side: int | None = None,
           blur_p: float = 0.0, exposure_p: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Four samples in the quadrants around a random centre of a 2S x 2S canvas, then the S x S
    window around that centre (objects keep their letterbox scale, of ``fit_side``, on average);
    flip, colour jitter, camera effects."""
    if len(samples) != 4:
        raise ValueError(f"samples: mosaic needs 4, got {len(samples)}")
    big = 2 * size
    canvas = np.full((big, big, 3), PAD_VALUE, dtype=np.uint8)
    xc, yc = (int(v) for v in rng.uniform(0.5 * size, 1.5 * size, 2))
    regions = [(0, 0, xc, yc), (xc, 0, big, yc), (0, yc, xc, big), (xc, yc, big, big)]
    all_boxes, all_ids = [], []
    for quadrant, (sample, region) in enumerate(zip(samples, regions)):
        h, w = sample.image.shape[:2]
        scale = (fit_side or size) / max(h, w) * rng.uniform(*scale_range)
        nw, nh = w * scale, h * scale
        # Each image touches the centre with one corner.
        ox = xc - nw if quadrant in (0, 2) else xc
        oy = yc - nh if quadrant in (0, 1) else yc
        boxes, ids = _paste(canvas, sample, scale, (ox, oy), region)
        all_boxes.append(boxes)
        all_ids.append(ids)
    window = Sample(image=canvas, boxes=np.concatenate(all_boxes), class_ids=np.concatenate(all_ids))
    image, boxes, ids = _place(window, size, 1.0, (size / 2 - xc, size / 2 - yc))
    if rng.random() < 0.5:
        image, boxes = _flip(image, boxes)
    return photometric(colour_jitter(image, rng), rng, blur_p, exposure_p), boxes, ids


def training_sim_config(image_width: int = 640, handle_types: tuple[str, ...] | None = None):
    """Simulator settings for detector training renders: half-size colour frames, cluttered
    backgrounds, textures, cameras from 0.4 to 3 m (whole doors as well as close-ups); depth
    noise is off since only the colour image is used."""
    from pipeline.sim import SimConfig

    extra = {} if handle_types is None else {"handle_types": tuple(handle_types)}
    return SimConfig(**extra, image_width=image_width, image_height=round(image_width * 9 / 16), background="clutter",
                     textures=True, render_color="full", camera_distance_m=(0.4, 3.0), depth_noise=False,
                     dropout=False, metal_dropout=False, edge_holes=False, occlusion_shadow=False,
                     raycast_threads=1)


def synthetic_samples(n: int, seed: int, config=None) -> list[Sample]:
    """``n`` simulator renders (``pipeline.sim.simulate`` with seeds seed, seed+1, ...) as samples:
    the seen handle's box (``SimTruth.box_xyxy``, class "handle") and the visible door leaf
    (``SimTruth.door_box_xyxy``, class "door"). ``config`` defaults to training_sim_config()."""
    if n <= 0:
        return []
    from pipeline.sim import simulate

    config = training_sim_config() if config is None else config
    handle_id = DOORDETECT_CLASSES.index("handle")
    door_id = DOORDETECT_CLASSES.index("door")
    samples = []
    for i in range(n):
        result = simulate(seed + i, config)
        color = np.asarray(result.capture.color)
        color = color[0] if color.ndim == 4 else color
        truth = result.truth
        boxes = np.concatenate([np.asarray(truth.box_xyxy, dtype=np.float64).reshape(-1, 4)[:1],
                                np.asarray(truth.door_box_xyxy, dtype=np.float64).reshape(-1, 4)[:1]])
        ids = np.array([handle_id, door_id], dtype=np.int64)
        valid = np.isfinite(boxes).all(axis=1) & (boxes[:, 2] - boxes[:, 0] >= 2) & (boxes[:, 3] - boxes[:, 1] >= 2)
        samples.append(Sample(image=np.ascontiguousarray(color, dtype=np.uint8), boxes=boxes[valid],
                              class_ids=ids[valid], source="sim", image_id=f"sim-{seed + i}"))
    return samples
