"""The ``cluster`` stage's choice: which of the clusters in the handle box is the handle."""

from __future__ import annotations

import math

import numpy as np

from ..config import DetectConfig

__all__ = ["choose_cluster"]


def choose_cluster(points: np.ndarray, uv: np.ndarray, labels: np.ndarray, largest: int,
                    box_i: tuple[int, int, int, int], stride: int, p_prior_C: np.ndarray | None,
                    config: DetectConfig, loose_box: bool) -> np.ndarray:
    """The handle's cluster (N,) bool.

    ``paper``: the largest cluster, as published. ``refined``: the largest after discounting
    clusters that run across a loose (prior) box (touch two opposite sides: a door frame, jamb or
    wall edge, which the generous prior box often holds beside a handle near the latch edge; a
    detector's tight box is touched by the handle itself, so not there) and, with a map,
    clusters far from the mapped grasp point (Gaussian weight, sigma = prior_uncertainty_m).
    """
    if config.method == "paper" or largest < 0:
        return labels == largest
    x0, y0, x1, y1 = box_i
    edge = 2 * stride + 2
    ids, sizes = np.unique(labels[labels >= 0], return_counts=True)
    best, best_score = largest, -1.0
    for cid, size in zip(ids, sizes):
        if size < config.min_cluster_points:
            continue
        m = labels == cid
        u, v = uv[m, 0], uv[m, 1]
        touch = [int(np.sum(u <= x0 + edge)) >= 3, int(np.sum(u >= x1 - 1 - edge)) >= 3,
                 int(np.sum(v <= y0 + edge)) >= 3, int(np.sum(v >= y1 - 1 - edge)) >= 3]
        score = float(size)
        if loose_box and ((touch[0] and touch[1]) or (touch[2] and touch[3])):
            score *= 0.02
        if p_prior_C is not None:
            d = float(np.linalg.norm(points[m].mean(axis=0) - p_prior_C))
            score *= math.exp(-0.5 * (d / max(config.prior_uncertainty_m, 1e-3)) ** 2)
        if score > best_score:
            best, best_score = int(cid), score
    return labels == best
