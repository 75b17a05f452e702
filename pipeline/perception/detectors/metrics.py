"""Detection metrics, COCO-style: per-class average precision at IoU 0.50 and 0.50:0.95.

AP follows pycocotools: detections of a class are ranked by score over the whole set; each,
in turn, matches the unmatched ground-truth box of the same image it overlaps most (IoU >= t);
precision is made monotone and sampled at 101 recall points (0, 0.01, ..., 1). At most
``max_detections`` per image count (COCO's 100). A class without any ground truth has AP NaN and
is left out of the means.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .boxes import box_iou

__all__ = ["ImageBoxes", "ClassMetrics", "DetectionMetrics", "evaluate_detections",
           "average_precision", "COCO_IOU_THRESHOLDS"]

COCO_IOU_THRESHOLDS = np.round(np.linspace(0.5, 0.95, 10), 2)
_RECALL_POINTS = np.linspace(0.0, 1.0, 101)


@dataclass(frozen=True)
class ImageBoxes:
    """Boxes of one image: boxes_xyxy (N, 4) px, class_ids (N,) int, scores (N,) (None for truth)."""

    boxes_xyxy: np.ndarray
    class_ids: np.ndarray
    scores: np.ndarray | None = None

    def __post_init__(self) -> None:
        boxes = np.asarray(self.boxes_xyxy, dtype=np.float64).reshape(-1, 4)
        object.__setattr__(self, "boxes_xyxy", boxes)
        ids = np.asarray(self.class_ids, dtype=np.int64).reshape(-1)
        if len(ids) != len(boxes):
            raise ValueError(f"class_ids: expected {len(boxes)} values, got {len(ids)}")
        object.__setattr__(self, "class_ids", ids)
        if self.scores is not None:
            scores = np.asarray(self.scores, dtype=np.float64).reshape(-1)
            if len(scores) != len(boxes):
                raise ValueError(f"scores: expected {len(boxes)} values, got {len(scores)}")
            object.__setattr__(self, "scores", scores)


@dataclass(frozen=True)
class ClassMetrics:
    """One class: ap50, ap50_95 (NaN without truth), precision/recall at IoU 0.5 among detections
    scoring >= the operating threshold, counts of truth boxes and of such detections."""

    name: str
    ap50: float
    ap50_95: float
    precision: float
    recall: float
    n_truth: int
    n_detections: int

    def to_json(self) -> dict:
        def clean(v: float) -> float | None:
            return None if np.isnan(v) else round(float(v), 4)
        return {"name": self.name, "ap50": clean(self.ap50), "ap50_95": clean(self.ap50_95),
                "precision": clean(self.precision), "recall": clean(self.recall),
                "n_truth": self.n_truth, "n_detections": self.n_detections}


@dataclass(frozen=True)
class DetectionMetrics:
    """All classes, their means over classes with truth, and the operating threshold used."""

    classes: tuple[ClassMetrics, ...]
    score_threshold: float
    n_images: int
    extra: dict = field(default_factory=dict)

    @property
    def map50(self) -> float:
        return _nanmean([c.ap50 for c in self.classes])

    @property
    def map50_95(self) -> float:
        return _nanmean([c.ap50_95 for c in self.classes])

    def by_name(self, name: str) -> ClassMetrics:
        for c in self.classes:
            if c.name == name:
                return c
        raise ValueError(f"name: no class {name!r} in {[c.name for c in self.classes]}")

    def to_json(self) -> dict:
        def clean(v: float) -> float | None:
            return None if np.isnan(v) else round(float(v), 4)
        return {"map50": clean(self.map50), "map50_95": clean(self.map50_95),
                "score_threshold": self.score_threshold, "n_images": self.n_images,
                "classes": [c.to_json() for c in self.classes], **self.extra}


def _nanmean(values: list[float]) -> float:
    arr = np.asarray(values, dtype=np.float64)
    return float(np.nanmean(arr)) if np.isfinite(arr).any() else float("nan")


def average_precision(tp: np.ndarray, scores: np.ndarray, n_truth: int) -> float:
    """COCO 101-point interpolated AP of ranked detections.

    tp (D,) bool: detection is a true positive; scores (D,); n_truth: number of truth boxes.
    """
    if n_truth == 0:
        return float("nan")
    if len(tp) == 0:
        return 0.0
    order = np.argsort(-np.asarray(scores), kind="mergesort")
    tp = np.asarray(tp, dtype=np.float64)[order]
    tp_cum = np.cumsum(tp)
    fp_cum = np.cumsum(1.0 - tp)
    recall = tp_cum / n_truth
    precision = tp_cum / np.maximum(tp_cum + fp_cum, np.finfo(np.float64).eps)
    # Monotone envelope: best precision at this or any higher recall.
    envelope = np.maximum.accumulate(precision[::-1])[::-1]
    idx = np.searchsorted(recall, _RECALL_POINTS, side="left")
    sampled = np.where(idx < len(envelope), envelope[np.minimum(idx, len(envelope) - 1)], 0.0)
    return float(sampled.mean())


def _match(det_boxes: np.ndarray, det_scores: np.ndarray, gt_boxes: np.ndarray,
           thresholds: np.ndarray) -> np.ndarray:
    """Greedy COCO matching in one image and class: (T, D) bool true-positive flags."""
    n_det, n_gt = len(det_boxes), len(gt_boxes)
    tp = np.zeros((len(thresholds), n_det), dtype=bool)
    if n_det == 0 or n_gt == 0:
        return tp
    order = np.argsort(-det_scores, kind="mergesort")
    iou = box_iou(det_boxes[order], gt_boxes)  # (D, G)
    for t_index, threshold in enumerate(thresholds):
        taken = np.zeros(n_gt, dtype=bool)
        for d in range(n_det):  # detections in score order: each takes its best free truth box
            candidates = np.where(taken, -1.0, iou[d])
            g = int(np.argmax(candidates))
            if candidates[g] >= threshold:
                taken[g] = True
                tp[t_index, order[d]] = True
    return tp


def evaluate_detections(predictions: list[ImageBoxes], truths: list[ImageBoxes],
                        class_names: tuple[str, ...] | list[str], score_threshold: float = 0.3,
                        max_detections: int = 100,
                        iou_thresholds: np.ndarray = COCO_IOU_THRESHOLDS) -> DetectionMetrics:
    """Score ``predictions`` against ``truths`` (one ImageBoxes per image, same order)."""
    if len(predictions) != len(truths):
        raise ValueError(f"predictions: expected {len(truths)} images, got {len(predictions)}")
    thresholds = np.asarray(iou_thresholds, dtype=np.float64)
    i50 = int(np.argmin(np.abs(thresholds - 0.5)))
    per_class_tp: dict[int, list[np.ndarray]] = {c: [] for c in range(len(class_names))}
    per_class_scores: dict[int, list[np.ndarray]] = {c: [] for c in range(len(class_names))}
    n_truth = np.zeros(len(class_names), dtype=np.int64)
    for pred, truth in zip(predictions, truths):
        if pred.scores is None:
            raise ValueError("predictions: every ImageBoxes needs scores")
        keep = np.argsort(-pred.scores, kind="mergesort")[:max_detections]
        boxes, ids, scores = pred.boxes_xyxy[keep], pred.class_ids[keep], pred.scores[keep]
        for c in range(len(class_names)):
            gt = truth.boxes_xyxy[truth.class_ids == c]
            n_truth[c] += len(gt)
            mask = ids == c
            per_class_tp[c].append(_match(boxes[mask], scores[mask], gt, thresholds))
            per_class_scores[c].append(scores[mask])
    results = []
    for c, name in enumerate(class_names):
        tp = np.concatenate(per_class_tp[c], axis=1) if per_class_tp[c] else np.zeros((len(thresholds), 0), bool)
        scores = np.concatenate(per_class_scores[c]) if per_class_scores[c] else np.zeros(0)
        aps = [average_precision(tp[t], scores, int(n_truth[c])) for t in range(len(thresholds))]
        operating = scores >= score_threshold
        n_tp = int(tp[i50][operating].sum())
        n_det = int(operating.sum())
        precision = n_tp / n_det if n_det else float("nan")
        recall = n_tp / n_truth[c] if n_truth[c] else float("nan")
        results.append(ClassMetrics(name=name, ap50=aps[i50], ap50_95=_nanmean(aps), precision=precision,
                                    recall=recall, n_truth=int(n_truth[c]), n_detections=n_det))
    return DetectionMetrics(classes=tuple(results), score_threshold=score_threshold, n_images=len(truths))
