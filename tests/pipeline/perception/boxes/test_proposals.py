"""RGB-D proposals (proposals.py): on a known depth image the regions standing proud of the leaf and
lying behind it come back as boxes where they are, a flat noisy leaf proposes nothing, and the
score follows max(g^(1-w) q^w, geometry_weight g)."""

import numpy as np
import pytest

from pipeline.geometry.camera import CameraIntrinsics
from pipeline.perception.boxes.proposals import ProposalConfig, depth_proposals, score_proposals

INTR = CameraIntrinsics(fx=910.0, fy=910.0, cx=639.5, cy=359.5, width=1280, height=720)


def _leaf(z_m=0.6, seed=0):
    """uint16 mm depth of a fronto-parallel leaf at z_m with 1 mm noise."""
    rng = np.random.default_rng(seed)
    return (z_m * 1000 + rng.normal(0, 1.0, (720, 1280))).round().astype(np.uint16)


def test_a_bar_standing_proud_and_a_recess_behind_are_proposed_where_they_are():
    depth = _leaf()
    bar = (600, 200, 640, 520)  # a vertical pull bar 40 mm proud: 0.21 m x 26 mm at 0.6 m
    recess = (300, 300, 380, 340)  # a recessed pull 12 mm deep: 53 x 26 mm
    depth[bar[1]:bar[3], bar[0]:bar[2]] -= 40
    depth[recess[1]:recess[3], recess[0]:recess[2]] += 12
    boxes, strength = depth_proposals(depth, 1e-3, INTR, [])
    assert len(boxes) == 2 and (strength > 0.8).all()
    for truth in (bar, recess):
        best = boxes[np.argmin(np.abs(boxes - np.array(truth)).max(axis=1))]
        assert np.abs(best - np.array(truth)).max() <= ProposalConfig().stride_px


def test_a_flat_leaf_and_a_door_panel_propose_nothing():
    depth = _leaf(seed=1)
    depth[100:600, 200:700] += 10  # a panel moulding 0.33 x 0.55 m: too large for a recessed pull
    boxes, strength = depth_proposals(depth, 1e-3, INTR, [])
    assert len(boxes) == 0 and len(strength) == 0


class _Refiner:
    class config:  # noqa: N801 - stands in for a RefinerConfig
        score_weight = 0.5

    def __init__(self, quality):
        self.quality = np.asarray(quality, float)

    def run(self, image, boxes):
        return boxes + 1.0, self.quality


class _Detector:
    def __init__(self, quality):
        self.refiner = _Refiner(quality)


def test_the_score_fuses_geometry_and_the_refiners_iou_and_geometry_alone_keeps_its_outline():
    boxes = np.array([[0.0, 0.0, 10.0, 10.0], [20.0, 20.0, 40.0, 30.0], [50.0, 50.0, 60.0, 80.0]])
    strength = np.array([1.0, 0.9, 0.4])
    quality = np.array([0.49, 0.01, 0.01])
    out = score_proposals(_Detector(quality), np.zeros((100, 100, 3), np.uint8), boxes, strength)
    assert [d.score for d in out] == pytest.approx([0.7, 0.45])  # sqrt(1 x 0.49); 0.5 x 0.9; 0.2 < 0.3 dropped
    np.testing.assert_allclose(out[0].box_xyxy, boxes[0] + 1.0)  # the refined box where the network agrees
    np.testing.assert_allclose(out[1].box_xyxy, boxes[1])  # the depth outline where geometry alone wins
    assert score_proposals(type("NoRefiner", (), {"refiner": None})(), np.zeros((9, 9, 3), np.uint8), boxes, strength) == []


def test_a_recess_around_a_swing_plate_is_as_strong_as_an_open_one():
    # a recessed pull whose flat plate lies 1 mm below the face: only the ring around it is deep
    open_, plate = _leaf(seed=2), _leaf(seed=2)
    for depth in (open_, plate):
        depth[300:420, 600:640] += 12  # 79 x 26 mm at 0.6 m
    plate[312:408, 608:632] -= 11
    strengths = [depth_proposals(d, 1e-3, INTR, [])[1] for d in (open_, plate)]
    assert len(strengths[0]) == len(strengths[1]) == 1
    assert strengths[1][0] == pytest.approx(strengths[0][0], abs=0.1) and strengths[1][0] > 0.8
