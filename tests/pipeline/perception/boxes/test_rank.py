"""Ranking without a map (rank.py): on simulated doors with a perforated mesh panel beside the handle
(depth with a regular hole pattern showing what lies behind) and confident wrong boxes on the mesh
and on bare wall or leaf, the geometry overrules the colour and the handle's box wins; a frame
where no box has support is not reported as a find; the estimate says where its box came from."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest

from pipeline.eval.sweep import grasp_point_in_box
from pipeline.perception.boxes.rank import FEATURES, BoxCandidate, RankConfig, box_features, rank_boxes
from pipeline.perception.config import DetectConfig
from pipeline.perception.detect import detect_handle
from pipeline.perception.detectors.base import Detection, HandleDetector
from pipeline.sim import SimConfig, simulate
from pipeline.sim.panels import PanelConfig, add_perforated_panel, panel_region_beside

SIM = dict(image_width=640, image_height=360, render_color="flat", sensor="d435i-realistic",
           camera_distance_m=(0.7, 1.0), camera_yaw_rad=(-0.2, 0.2))
# a coarse perforation (holes 12 mm across every 20 mm): 8-9 px apart in these 640-px frames
PITCH_M, HOLE_M = 0.02, 0.006


class FixedBoxes(HandleDetector):
    """A detector whose handle boxes are given (the box source under test's stand-in: no network
    runs here, the ranking and everything after it do)."""

    name = "fixed"

    def __init__(self, boxes_scores):
        self.boxes_scores = [(np.asarray(b, float), float(s)) for b, s in boxes_scores]

    def detect(self, color):
        return [Detection(box_xyxy=b, score=s, class_name="handle") for b, s in self.boxes_scores]


def _door_plane_C(sample):
    from pipeline.geometry.plane import Plane
    from pipeline.geometry.se3 import invert

    X_CW = invert(sample.capture.camera_pose(0))
    n = X_CW[:3, :3] @ sample.truth.n_W
    p = X_CW[:3, :3] @ sample.truth.p_WH + X_CW[:3, 3]
    return Plane(n, -float(n @ p))


@lru_cache(maxsize=None)
def _scene(handle_type: str, seed: int):
    """(sample, capture with a mesh panel beside the handle, the panel's region, a bare box)."""
    for s in range(seed, seed + 50):
        sample = simulate(s, SimConfig(**SIM, handle_types=(handle_type,)))
        tb = sample.truth.box_xyxy[0]
        region = panel_region_beside(tb, 640, 360, min_width_px=150)
        if region is None or not np.all(np.isfinite(tb)):
            continue
        capture = add_perforated_panel(sample.capture, 0, region, _door_plane_C(sample),
                                       PanelConfig(pitch_m=PITCH_M, hole_radius_m=HOLE_M, behind_m=0.2, seed=s))
        w, h = tb[2] - tb[0], tb[3] - tb[1]
        # a handle-sized box on bare leaf or wall: above or below the handle, clear of it
        dy = 2.5 * h if tb[3] + 3.5 * h < 360 else -2.5 * h
        bare = tb + np.array([0.0, dy, 0.0, dy])
        if bare[1] < 0 or bare[3] > 360:
            continue
        return sample, capture, region, bare
    raise AssertionError("no seed gave room for a panel")


def _mesh_box(region, tb):
    """A handle-sized box in the middle of the panel."""
    w, h = tb[2] - tb[0], tb[3] - tb[1]
    cx, cy = 0.5 * (region[0] + region[2]), 0.5 * (region[1] + region[3])
    return np.array([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2])


def test_the_panel_shows_what_lies_behind_through_a_regular_grid_of_holes():
    sample, capture, region, _ = _scene("lever", 0)
    x0, y0, x1, y1 = region
    z = capture.depth_m(0)[y0:y1, x0:x1]
    z_face = np.median(z[z > 0])
    behind = z > z_face + 0.1
    hole_share = np.pi * HOLE_M ** 2 / PITCH_M ** 2  # of the panel's area (28 %), some holes without depth
    assert 0.4 * hole_share < behind.mean() < 1.2 * hole_share
    # regular: the holes repeat along a row through them (autocorrelation peak at the pitch in pixels)
    hits = behind.sum(axis=1)
    row = behind[int(np.argmax(hits))].astype(float)
    row -= row.mean()
    pitch_px = PITCH_M * capture.intrinsics.fx / z_face
    ac = np.correlate(row, row, "full")[len(row) - 1:]
    lag = int(np.argmax(ac[int(0.6 * pitch_px):int(1.6 * pitch_px)])) + int(0.6 * pitch_px)
    assert abs(lag - pitch_px) < 0.35 * pitch_px
    # outside the panel nothing changed
    np.testing.assert_array_equal(capture.depth[0][:, :x0], sample.capture.depth[0][:, :x0])


@pytest.mark.parametrize("handle_type", ["lever", "flush"])
def test_geometry_overrules_confident_colour_boxes_on_a_mesh_and_on_bare_surface(handle_type):
    sample, capture, region, bare = _scene(handle_type, 0)
    tb = sample.truth.box_xyxy[0]
    mesh = _mesh_box(region, tb)
    intr = capture.intrinsics
    cands = [BoxCandidate(mesh, 0.95, "detector"), BoxCandidate(bare, 0.9, "detector"),
             BoxCandidate(np.asarray(tb, float), 0.45, "detector")]
    ranked = rank_boxes(cands, capture.depth[0], capture.depth_scale, intr)
    assert ranked[0].candidate is cands[2], [(r.source, r.score) for r in ranked]
    f_mesh = dict(zip(FEATURES, box_features(mesh, 0.95, "detector", capture.depth[0], capture.depth_scale, intr)))
    assert f_mesh["ring_behind"] > 0.05 and f_mesh["ring_edges"] > 0.05  # seen through, steps all around
    f_bare = dict(zip(FEATURES, box_features(bare, 0.9, "detector", capture.depth[0], capture.depth_scale, intr)))
    assert f_bare["proud_support"] == 0.0 and f_bare["recess_support"] < 0.3

    # end to end: the ranking's choice is estimated, and the estimate says why and from where
    est = detect_handle(capture, None, FixedBoxes([(mesh, 0.95), (bare, 0.9), (tb, 0.45)]), DetectConfig(seed=1))
    assert est.found, est.reason
    assert grasp_point_in_box(sample, est.p_WH, est.frame_index), est.reason
    assert est.box_source == "detector" and est.box_score == pytest.approx(ranked[0].score)
    assert est.confidence == est.box_score and 0.0 < est.confidence <= 1.0
    assert est.box_score > max(r.score for r in ranked[1:])
    assert "ranked" in est.reason and "over a more colourful box" in est.reason
    if handle_type == "flush":
        assert est.handle_type == "flush" and est.n_points > 0
    j = est.to_json()
    assert j["box_source"] == "detector" and j["box_score"] == est.box_score and j["confidence"] == est.confidence


def test_no_box_with_support_is_no_find():
    sample, capture, region, bare = _scene("lever", 0)
    mesh = _mesh_box(region, sample.truth.box_xyxy[0])
    est = detect_handle(capture, None, FixedBoxes([(mesh, 0.95), (bare, 0.9)]), DetectConfig(seed=1))
    if est.found:  # found only with a confidence the caller can see is low, never on the handle
        assert est.confidence is not None and est.confidence < 0.2, est.reason
    else:
        assert est.reason.startswith("no handle"), est.reason
        assert est.p_WH is None and est.box_source is None
    # a bare box alone: no recess, nothing standing off, so not the box's centre as a find
    alone = detect_handle(capture, None, FixedBoxes([(bare, 0.9)]), DetectConfig(seed=1))
    assert not alone.found and ("guess" in alone.reason or "below min_score" in alone.reason), alone.reason


def test_with_a_map_the_box_source_is_the_prior_and_there_is_no_confidence():
    sample, _, _, _ = _scene("lever", 0)
    est = detect_handle(sample.capture, sample.prior)
    assert est.found and est.box_source == "prior" and est.box_score == 1.0 and est.confidence is None
    assert est.to_json()["box_source"] == "prior"


def test_bad_panels_are_refused():
    sample, _, region, _ = _scene("lever", 0)
    with pytest.raises(ValueError, match="hole_radius_m"):
        PanelConfig(pitch_m=0.01, hole_radius_m=0.006)
    with pytest.raises(ValueError, match="region_xyxy"):
        add_perforated_panel(sample.capture, 0, (600, 0, 700, 100), _door_plane_C(sample))
    with pytest.raises(ValueError, match="frame"):
        add_perforated_panel(sample.capture, 3, region, _door_plane_C(sample))


def test_bad_rank_settings_are_refused():
    with pytest.raises(ValueError, match="coefficients"):
        RankConfig(coefficients=(1.0, 2.0))
    with pytest.raises(ValueError, match="proud_m"):
        RankConfig(proud_m=(0.2, 0.1))
    with pytest.raises(ValueError, match="max_tries"):
        RankConfig(max_tries=0)


class ScaledBoxes(FixedBoxes):
    """A learned detector's interface (``predict`` at any input size, door boxes for tiles): the
    first pass boxes ``first``, the 256-px pass ``at_256``; counts its passes."""

    class_names = ("door", "handle")
    input_size = 416
    any_input_size = True

    def __init__(self, first, at_256, door_box):
        super().__init__(first)
        self.at_256 = [(np.asarray(b, float), float(s)) for b, s in at_256]
        self.door_box = np.asarray(door_box, float)
        self.passes = []

    def predict(self, color, input_size=None):
        self.passes.append((color.shape[:2], input_size))
        whole = color.shape[:2] == (360, 640)  # the frame, not a tile of it
        pairs = self.boxes_scores if input_size is None and whole else self.at_256 if input_size == 256 else []
        door = input_size is None and whole
        boxes = np.array([b for b, _ in pairs] + ([self.door_box] if door else []), float)
        scores = np.array([s for _, s in pairs] + ([0.9] if door else []))
        ids = np.array([1] * len(pairs) + ([0] if door else []), int)
        return boxes.reshape(-1, 4), scores, ids

    def detect(self, color):
        boxes, scores, ids = self.predict(color)
        return [Detection(b, float(s), self.class_names[i]) for b, s, i in zip(boxes, scores, ids)]


def test_a_wrong_confident_first_box_does_not_keep_another_scale_from_winning():
    sample, capture, region, _ = _scene("lever", 0)
    tb = sample.truth.box_xyxy[0]
    door_box = sample.truth.door_box_xyxy[0]
    detector = ScaledBoxes([(_mesh_box(region, tb), 0.95)], [(tb, 0.4)], door_box)
    est = detect_handle(capture, None, detector, DetectConfig(seed=1, rgbd_proposals=False))
    assert est.found and est.box_source == "scale:256", est.reason
    assert grasp_point_in_box(sample, est.p_WH, est.frame_index)
    assert "box from scale:256" in est.reason and "over a more colourful box from detector" in est.reason
    sizes = [size for _, size in detector.passes]
    assert 320 in sizes and 256 in sizes and 640 in sizes
    # the handle boxed by the first pass ranks high enough: no other scale or tile runs
    from dataclasses import replace

    from pipeline.perception.boxes.rank import RankConfig

    settled = ScaledBoxes([(tb, 0.6)], [], door_box)
    config = DetectConfig(seed=1, rgbd_proposals=False, rank=RankConfig(enough_score=0.3, tile_score=0.3))
    est = detect_handle(capture, None, settled, config)
    assert est.found and est.box_source == "detector" and est.box_score >= 0.3
    assert [size for _, size in settled.passes] == [None]
    # asked for more (no box can rank 1.01): the scales, then native tiles of the door box
    everything = ScaledBoxes([(tb, 0.6)], [], door_box)
    detect_handle(capture, None, everything, replace(config, rank=RankConfig(enough_score=1.01, tile_score=1.01)))
    sizes = [size for _, size in everything.passes]
    assert sizes[:4] == [None, 320, 256, 640] and len(sizes) > 4 and all(s is None for s in sizes[4:])
