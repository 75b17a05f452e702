"""The leaf's latch edge measured in depth (perception.plane.leaf_edge): on synthetic clouds with a
recessed and a proud frame, and on rendered doors under both sensor models against the truth
(the map's handle offset is off by up to 3 cm there)."""

from dataclasses import replace

import numpy as np
import pytest

from pipeline.perception.config import DetectConfig

from pipeline.perception.detect import detect_handle
from pipeline.perception.plane.leaf_edge import LeafEdgeConfig, capture_points_W, latch_edge_distance
from pipeline.sim import SimConfig, simulate
from pipeline.sim.sample import door_seed

# the face plane y = 0 in W, its normal (+y) toward the camera; the grasp point 6 cm out from it
PLANE_W = np.array([0.0, 1.0, 0.0, 0.0])
P_WH = np.array([0.0, 0.06, 1.0])
U_W = np.array([1.0, 0.0, 0.0])  # along the leaf toward the latch edge


def _surface(x_lo: float, x_hi: float, y: float, step: float = 0.001) -> np.ndarray:
    """Points (N, 3) at depth y over x in [x_lo, x_hi) on the strips 5–17 cm above and below the grasp point."""
    x = np.arange(x_lo, x_hi, step)
    z = np.concatenate([np.arange(0.83, 0.95, step), np.arange(1.05, 1.17, step)])
    xx, zz = np.meshgrid(x, z)
    return np.column_stack([xx.ravel(), np.full(xx.size, y), zz.ravel()])


def test_the_edge_of_a_leaf_proud_of_its_frame_is_its_last_point():
    rng = np.random.default_rng(0)
    leaf = _surface(-0.10, 0.070, 0.0)
    jamb = _surface(0.073, 0.20, -0.025)  # behind the gap, recessed from the leaf's face
    points = np.vstack([leaf, jamb]) + rng.normal(0, 0.0008, (len(leaf) + len(jamb), 3)) * [0, 1, 0]
    edge = latch_edge_distance(points, PLANE_W, P_WH, U_W)
    assert edge.found, edge.reason
    assert abs(edge.distance_m - 0.070) < 0.0015


def test_a_proud_casing_that_hides_the_leaf_places_the_edge_one_gap_short_of_its_own():
    rng = np.random.default_rng(1)
    leaf = _surface(-0.10, 0.062, 0.0)  # the last 8 mm hidden behind the casing
    casing = _surface(0.073, 0.20, 0.045)  # its inner edge one 3 mm gap past the leaf's (0.070)
    flying = np.column_stack([np.arange(0.062, 0.073, 0.002), rng.uniform(0.005, 0.04, 6), np.full(6, 1.1)])
    points = np.vstack([leaf, casing, flying])
    edge = latch_edge_distance(points, PLANE_W, P_WH, U_W)
    assert edge.found, edge.reason
    assert abs(edge.distance_m - 0.070) < 0.0015
    # a hole in the leaf (dropout) is not an edge: the walk carries on over it
    holed = points[~((points[:, 0] > 0.02) & (points[:, 0] < 0.035))]
    assert abs(latch_edge_distance(holed, PLANE_W, P_WH, U_W).distance_m - 0.070) < 0.0015


def test_no_edge_when_the_leaf_runs_past_the_search_and_bad_input_is_refused():
    leaf = _surface(-0.10, 0.40, 0.0)
    edge = latch_edge_distance(leaf, PLANE_W, P_WH, U_W)
    assert not edge.found and "runs on past 250 mm" in edge.reason
    assert not latch_edge_distance(leaf[:0], PLANE_W, P_WH, U_W).found
    with pytest.raises(ValueError, match="points_W"):
        latch_edge_distance(leaf[:, :2], PLANE_W, P_WH, U_W)
    with pytest.raises(ValueError, match="u_W"):
        latch_edge_distance(leaf, PLANE_W, P_WH, np.array([0.0, 1.0, 0.0]))
    with pytest.raises(ValueError, match="plane_W"):
        latch_edge_distance(leaf, np.zeros(4), P_WH, U_W)


@pytest.mark.parametrize("sensor", ["d435i-iid", "d435i-realistic"])
def test_the_edge_seen_on_rendered_doors_is_millimetres_from_the_truth(sensor):
    config = SimConfig(sensor=sensor)
    errors, prior_errors = [], []
    for i in (0, 7, 14, 15, 22, 24):  # lever, knob, lever, pull bar, lever, pull bar
        sample = simulate(door_seed(0, i), config)
        truth, prior = sample.truth, sample.prior
        handle, mapped = truth.door.handle_on(truth.face), prior.handle_on(truth.face)
        est = detect_handle(sample.capture, prior, None, DetectConfig())
        assert est.found, est.reason
        clear = handle.radius + 0.01 if handle.type == "pull_bar" else 0.0
        edge = latch_edge_distance(capture_points_W(sample.capture, est.frame_index), est.plane_W, est.p_WH,
                                   prior.X_WD[:3, 0], replace(LeafEdgeConfig(), search_m=0.25), clear)
        assert edge.found, edge.reason
        errors.append(edge.distance_m - (truth.door.width - handle.X_DH[0, 3]))
        prior_errors.append((prior.width - mapped.X_DH[0, 3]) - (truth.door.width - handle.X_DH[0, 3]))
    assert np.max(np.abs(errors)) < 0.005, np.round(np.array(errors) * 1e3, 1)
    assert np.max(np.abs(prior_errors)) > 0.02  # the map is centimetres off on these doors
