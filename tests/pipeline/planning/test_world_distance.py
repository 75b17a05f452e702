"""The planning world's 2D wall and jamb distance field, against point-to-rectangle geometry."""

import numpy as np

from pipeline.geometry.se3 import invert
from pipeline.planning.world import PlanningWorld, WorldConfig, jamb_boxes_W
from plan_helpers import make_door  # this folder


def _distance_to_jambs(door, config: WorldConfig, p_W: np.ndarray) -> np.ndarray:
    """Brute force: the smallest distance from each point (N, 2) to each jamb's rectangle."""
    out = np.full(len(p_W), np.inf)
    for _, X_WJ, size in jamb_boxes_W(door, config):
        X_JW = invert(X_WJ)
        p_J = p_W @ X_JW[:2, :2].T + X_JW[:2, 3]
        gap = np.maximum(np.abs(p_J) - np.array(size[:2]) / 2.0, 0.0)
        out = np.minimum(out, np.hypot(gap[:, 0], gap[:, 1]))
    return out


def test_jamb_distances_and_gradients_match_the_rectangles():
    door = make_door(yaw=0.7, origin=(2.0, -1.0))
    config = WorldConfig()
    world = PlanningWorld(door, None, np.array([2.5, 0.5]), config)  # no map: the jambs alone
    rng = np.random.default_rng(4)
    hinge, latch = door.X_WD[:2, 3], (door.X_WD @ [door.width, 0.0, 0.0, 1.0])[:2]
    p_W = np.vstack([hinge + rng.normal(0.0, 0.15, (150, 2)), latch + rng.normal(0.0, 0.15, (150, 2))])
    d, g = world.wall_distance_gradient(p_W)
    expected = _distance_to_jambs(door, config, p_W)
    off_grid_or_far = ~np.isfinite(expected)
    assert not off_grid_or_far.any()
    assert np.allclose(d, expected, atol=1e-12)
    outside = d > 1e-3
    assert outside.sum() > 200 and (~outside).sum() > 0  # some points fall inside a jamb
    assert np.allclose(np.linalg.norm(g[outside], axis=1), 1.0)
    assert np.all(g[~outside] == 0.0)  # inside: no direction
    # the gradient points away: a small step along it adds its length to the distance
    eps = 1e-4
    d_step, _ = world.wall_distance_gradient(p_W[outside] + eps * g[outside])
    assert np.allclose(d_step - d[outside], eps, atol=1e-7)
