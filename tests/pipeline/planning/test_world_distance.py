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


def test_a_door_believed_a_centimetre_over_keeps_the_wall_beside_its_frame():
    from pipeline.geometry.se3 import make_transform
    from pipeline.planning.scenarios import door_in_wall_map

    true = make_door(yaw=0.0, origin=(1.0, 0.5))
    # a 5 cm wall cell centred 32 mm past the latch edge (its grid is laid out from the door)
    occupancy = door_in_wall_map(true.X_WD, true.width, room_half_m=2.993, clearance_m=0.025)
    start = np.array([1.45, 1.5])
    exact = PlanningWorld(true, occupancy, start, WorldConfig(doorway_carve_inset_m=0.0)).walls_mask
    for shift in (-0.012, 0.012):  # along the leaf, as a localisation error would move it
        believed = true.with_pose(make_transform(None, [shift, 0.0, 0.0]) @ true.X_WD)
        kept = PlanningWorld(believed, occupancy, start, WorldConfig()).walls_mask
        assert np.array_equal(kept, exact)
    # clearing the doorway's whole half-cell rim loses a column of wall beside the frame
    believed = true.with_pose(make_transform(None, [0.012, 0.0, 0.0]) @ true.X_WD)
    lost = PlanningWorld(believed, occupancy, start, WorldConfig(doorway_carve_inset_m=0.0)).walls_mask
    assert np.count_nonzero(exact & ~lost) > 0
