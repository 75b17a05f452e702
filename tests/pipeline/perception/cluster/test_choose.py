"""choose_cluster: which cluster in the box is the handle (paper: the largest; refined: discounting a
cluster that runs across a loose box, and, with a map, one far from the mapped grasp point)."""

import numpy as np

from pipeline.perception.cluster.choose import choose_cluster
from pipeline.perception.config import DetectConfig

BOX = (100, 100, 200, 160)  # x0, y0, x1, y1 [px]


def _clusters(seed: int = 3):
    """Cluster 0: a jamb edge running top to bottom of the box (400 px); cluster 1: a handle blob in
    the middle (150 px). Points in C: 2 mm a pixel, so the two lie ~10 cm apart."""
    rng = np.random.default_rng(seed)
    jamb = np.c_[rng.integers(100, 108, 400), rng.integers(100, 160, 400)]
    blob = np.c_[rng.integers(140, 170, 150), rng.integers(120, 140, 150)]
    uv = np.r_[jamb, blob]
    labels = np.r_[np.zeros(400, int), np.ones(150, int)]
    points = np.c_[(uv - 150) * 2e-3, np.ones(len(uv))]
    return points, uv, labels


def test_refined_discounts_a_cluster_running_across_a_loose_box_but_paper_keeps_the_largest():
    points, uv, labels = _clusters()
    refined = choose_cluster(points, uv, labels, 0, BOX, 1, None, DetectConfig(), loose_box=True)
    paper = choose_cluster(points, uv, labels, 0, BOX, 1, None, DetectConfig(method="paper"), loose_box=True)
    np.testing.assert_array_equal(refined, labels == 1)
    np.testing.assert_array_equal(paper, labels == 0)
    # a detector's tight box is touched by the handle itself: no discount there
    tight = choose_cluster(points, uv, labels, 0, BOX, 1, None, DetectConfig(), loose_box=False)
    np.testing.assert_array_equal(tight, labels == 0)


def test_refined_with_a_map_prefers_the_cluster_at_the_mapped_grasp_point():
    points, uv, labels = _clusters()
    at_jamb = points[labels == 0].mean(axis=0)
    chosen = choose_cluster(points, uv, labels, 1, BOX, 1, at_jamb, DetectConfig(), loose_box=False)
    np.testing.assert_array_equal(chosen, labels == 0)
    at_blob = points[labels == 1].mean(axis=0)
    chosen = choose_cluster(points, uv, labels, 0, BOX, 1, at_blob, DetectConfig(), loose_box=False)
    np.testing.assert_array_equal(chosen, labels == 1)
