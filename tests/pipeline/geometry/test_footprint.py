"""The base's footprint corners (pipeline/geometry/footprint.py)."""

import numpy as np

from pipeline.geometry.footprint import footprint_corners_W


def test_corners_are_the_rectangle_turned_with_the_base():
    corners = footprint_corners_W(np.array([1.0, 2.0, np.pi / 2]), (0.6, 0.4))
    # turned by 90°: the length (0.6) now runs along W's y; front-left first (x_M → +y_W, y_M → -x_W)
    assert np.allclose(corners[0], [0.8, 2.3])
    assert np.allclose(np.sort(corners[:, 0]), [0.8, 0.8, 1.2, 1.2])
    assert np.allclose(np.sort(corners[:, 1]), [1.7, 1.7, 2.3, 2.3])


def test_growing_moves_every_side_out_by_the_margin():
    grown = footprint_corners_W(np.zeros(3), (0.6, 0.4), grow_m=0.05)
    assert np.allclose(np.abs(grown), [[0.35, 0.25]] * 4)
