"""COCO-style AP on hand-made detections with known answers."""

import numpy as np
import pytest

from pipeline.perception.detectors.metrics import ImageBoxes, average_precision, evaluate_detections

NAMES = ("door", "handle")


def _truth(boxes, ids):
    return ImageBoxes(np.asarray(boxes, float), np.asarray(ids))


def _pred(boxes, ids, scores):
    return ImageBoxes(np.asarray(boxes, float), np.asarray(ids), np.asarray(scores, float))


def test_perfect_predictions_score_one():
    rng = np.random.default_rng(0)
    truths, preds = [], []
    for _ in range(5):
        xy = rng.uniform(0, 200, (4, 2))
        boxes = np.concatenate([xy, xy + rng.uniform(10, 50, (4, 2))], axis=1)
        ids = rng.integers(0, 2, 4)
        truths.append(_truth(boxes, ids))
        preds.append(_pred(boxes, ids, rng.uniform(0.5, 1.0, 4)))
    metrics = evaluate_detections(preds, truths, NAMES, score_threshold=0.5)
    assert metrics.map50 == pytest.approx(1.0)
    assert metrics.map50_95 == pytest.approx(1.0)
    for c in metrics.classes:
        assert c.precision == pytest.approx(1.0) and c.recall == pytest.approx(1.0)


def test_known_ranking_case():
    # Two truth boxes; ranked detections TP (0.9), FP (0.8), TP (0.7):
    # precision 1, 1/2, 2/3 at recall 1/2, 1/2, 1 -> envelope 1 up to recall 0.5, then 2/3.
    truths = [_truth([[0, 0, 10, 10], [100, 100, 110, 110]], [1, 1])]
    preds = [_pred([[0, 0, 10, 10], [50, 50, 60, 60], [100, 100, 110, 110]], [1, 1, 1], [0.9, 0.8, 0.7])]
    handle = evaluate_detections(preds, truths, NAMES, score_threshold=0.75).by_name("handle")
    expected = (51 * 1.0 + 50 * (2 / 3)) / 101
    assert handle.ap50 == pytest.approx(expected)
    # At threshold 0.75: two detections, one true -> P = 0.5, R = 0.5.
    assert handle.precision == pytest.approx(0.5) and handle.recall == pytest.approx(0.5)
    # No door truth: NaN and left out of the mean.
    assert np.isnan(evaluate_detections(preds, truths, NAMES).by_name("door").ap50)


def test_localisation_error_enters_ap50_95():
    # IoU 0.62: a hit at thresholds 0.50, 0.55, 0.60 only -> AP50:95 = 3/10.
    truths = [_truth([[0, 0, 100, 100]], [0])]
    width = 100 * 0.62
    preds = [_pred([[0, 0, width, 100]], [0], [0.9])]
    door = evaluate_detections(preds, truths, NAMES).by_name("door")
    assert door.ap50 == pytest.approx(1.0)
    assert door.ap50_95 == pytest.approx(0.3)


def test_duplicates_are_false_positives_and_classes_must_match():
    truths = [_truth([[0, 0, 10, 10]], [0])]
    preds = [_pred([[0, 0, 10, 10], [0, 0, 10, 10], [0, 0, 10, 10]], [0, 0, 1], [0.9, 0.8, 0.95])]
    metrics = evaluate_detections(preds, truths, NAMES, score_threshold=0.5)
    door = metrics.by_name("door")
    assert door.ap50 == pytest.approx(1.0)  # the duplicate ranks below the hit
    assert door.precision == pytest.approx(0.5)
    assert metrics.by_name("handle").n_detections == 1  # wrong class: no truth to match


def test_missed_truth_halves_recall_and_ap():
    truths = [_truth([[0, 0, 10, 10]], [0]), _truth([[0, 0, 10, 10]], [0])]
    preds = [_pred([[0, 0, 10, 10]], [0], [0.9]), _pred(np.zeros((0, 4)), [], [])]
    door = evaluate_detections(preds, truths, NAMES).by_name("door")
    assert door.ap50 == pytest.approx(51 / 101)
    assert door.recall == pytest.approx(0.5)


def test_average_precision_edge_cases_and_validation():
    assert np.isnan(average_precision(np.zeros(0, bool), np.zeros(0), 0))
    assert average_precision(np.zeros(0, bool), np.zeros(0), 3) == 0.0
    with pytest.raises(ValueError, match="predictions"):
        evaluate_detections([], [_truth([[0, 0, 1, 1]], [0])], NAMES)
    with pytest.raises(ValueError, match="class_ids"):
        ImageBoxes(np.zeros((2, 4)), np.zeros(3))
