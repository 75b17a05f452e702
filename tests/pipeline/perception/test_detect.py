"""detect_handle on exactly ray-cast scenes (plane + handle, D435i-like noise) and on the simulator."""

import json
from dataclasses import replace

import numpy as np
import pytest

from perception_scenes import make_scene, perturbed
from pipeline.geometry.se3 import rotation_angle
from pipeline.io.capture import capture_from_arrays
from pipeline.perception.config import DetectConfig
from pipeline.perception.detect import STAGES, detect_handle
from pipeline.perception.detectors.base import Detection


class FixedBoxDetector:
    """A detector whose boxes are given up front (per frame); stands in for a learned network
    with known output so the geometry after the box is what the test measures."""

    name = "fixed"

    def __init__(self, boxes):
        self.boxes = [np.asarray(b, float) for b in boxes]
        self.calls = 0

    def detect(self, color):
        box = self.boxes[min(self.calls, len(self.boxes) - 1)]
        self.calls += 1
        return [Detection(box_xyxy=box, score=0.9, class_name="handle"),
                Detection(box_xyxy=np.array([0, 0, 30, 30.0]), score=0.95, class_name="door")]


def _err_mm(est, scene):
    return float(np.linalg.norm(est.p_WH - scene.p_WH) * 1e3)


@pytest.mark.parametrize("handle_type,distance,yaw,pitch", [
    ("lever", 0.5, 0.35, -0.2), ("lever", 1.1, -0.3, 0.15), ("knob", 0.6, 0.2, 0.1),
    ("pull_bar", 0.8, -0.25, -0.1), ("push_bar", 0.6, 0.3, 0.2),
])
def test_refined_recovers_grasp_frame(handle_type, distance, yaw, pitch):
    scene = make_scene(handle_type, distance=distance, yaw=yaw, pitch=pitch, seed=1)
    est = detect_handle(scene.capture, scene.door)
    assert est.found, est.reason
    assert est.handle_type == handle_type and est.method == "refined" and est.detector == "prior"
    assert _err_mm(est, scene) < 1.5
    # orientation per the contract: z the face normal, x along the grip (tolerances: fit noise)
    assert np.degrees(rotation_angle(est.X_WH[:3, :3].T @ scene.X_WH[:3, :3])) < 3.0
    np.testing.assert_allclose(est.X_WH[:3, 3], est.p_WH)
    np.testing.assert_allclose(est.n_W, est.X_WH[:3, 2])
    # n_W points toward the camera and plane_W contains the door surface under the grasp point
    cam = scene.capture.camera_pose(0)[:3, 3]
    assert est.n_W @ (cam - est.p_WH) > 0
    a, b, c, d = est.plane_W
    surface = scene.p_WH - scene.X_WH[:3, 2] * scene.door.handles[0].standoff
    assert abs(np.array([a, b, c]) @ surface + d) < 0.002
    assert set(est.timing_ms) == set(STAGES) and est.timing_ms["total"] > 0
    assert 0 < est.sigma_p_m < 0.01


def test_paper_centroid_is_biased_toward_the_camera():
    """The published method: largest-cluster centroid, on the handle's visible skin."""
    scene = make_scene("knob", distance=0.6, seed=2)
    paper = detect_handle(scene.capture, scene.door, config=DetectConfig(method="paper"))
    refined = detect_handle(scene.capture, scene.door)
    assert paper.found and refined.found
    offset = paper.p_WH - scene.p_WH
    r = scene.door.handles[0].radius
    assert offset @ scene.X_WH[:3, 2] > 0.3 * r  # toward the camera, by a fraction of the radius
    assert _err_mm(refined, scene) < 0.5 * _err_mm(paper, scene)


@pytest.mark.parametrize("clusterer", ["dbscan", "kmeans", "optics", "em"])
def test_every_clusterer_runs_end_to_end(clusterer):
    scene = make_scene("lever", distance=0.7, seed=3)
    est = detect_handle(scene.capture, scene.door, config=DetectConfig(clusterer=clusterer))
    assert est.found, est.reason
    assert _err_mm(est, scene) < 5.0


def test_inexact_map_still_finds_the_handle():
    scene = make_scene("lever", distance=0.7, seed=3)
    prior = perturbed(scene.door, pos_m=0.03, rot_rad=0.03, seed=4)
    est = detect_handle(scene.capture, prior)
    assert est.found, est.reason
    assert _err_mm(est, scene) < 2.0


def test_frames_fused_in_world():
    scene = make_scene("pull_bar", distance=0.8, n_frames=3, seed=5)
    est = detect_handle(scene.capture, scene.door)
    assert est.found and est.frame_index in (0, 1, 2)
    assert _err_mm(est, scene) < 1.5
    single = detect_handle(scene.capture.frame(0), scene.door)
    assert est.sigma_p_m <= single.sigma_p_m * 1.5


def test_no_handle_points_is_reported_not_raised():
    scene = make_scene("lever", distance=0.7, seed=3)
    door = scene.door
    # same view, but the rendered door carries no handle
    from perception_scenes import intrinsics_K, render_depth

    depth = render_depth(door, scene.capture.camera_pose(0), intrinsics_K(), handle_present=False)
    arrays = scene.capture.to_arrays()
    arrays["depth"] = np.round(depth / 0.001).astype(np.uint16)[None]
    est = detect_handle(capture_from_arrays(arrays), door)
    assert not est.found and est.reason.startswith("no handle points")
    assert est.p_WH is None and est.X_WH is None
    assert json.loads(json.dumps(est.to_json()))["found"] is False


def test_no_plane_is_reported_not_raised():
    scene = make_scene("lever", distance=0.7, seed=3)
    arrays = dict(scene.capture.to_arrays())
    rng = np.random.default_rng(0)
    arrays["depth"] = rng.integers(300, 3000, size=arrays["depth"].shape).astype(np.uint16)  # no surface
    est = detect_handle(capture_from_arrays(arrays), scene.door)
    assert not est.found and est.reason.startswith("no plane")


def test_without_map_or_pose_from_a_detector_box():
    """No door spec, no X_WC (W = C): the box alone, plane on a ring around it, type guessed."""
    from pipeline.perception.detectors.prior import PriorHandleDetector

    for handle_type in ("lever", "knob"):
        scene = make_scene(handle_type, distance=0.6, seed=8)
        X_WC = scene.capture.camera_pose(0)
        arrays = scene.capture.to_arrays()
        del arrays["X_WC"]
        capture_C = capture_from_arrays(arrays)
        tight = PriorHandleDetector(scene.door, scene.face, scene.capture.intrinsics, X_WC, 0.0).project_box()
        est = detect_handle(capture_C, None, FixedBoxDetector([tight]))
        assert est.found, est.reason
        assert est.handle_type == handle_type and est.detector == "fixed"
        p_C = np.linalg.inv(X_WC) @ np.append(scene.p_WH, 1.0)
        tol_mm = 1.5 if handle_type == "knob" else 6.0  # a lever without its length: neck to tip
        assert np.linalg.norm(est.p_WH - p_C[:3]) * 1e3 < tol_mm
        assert est.n_W[2] < 0  # toward the camera in C


def test_learned_box_far_from_map_falls_back_to_prior_box():
    scene = make_scene("lever", distance=0.7, seed=3)
    est = detect_handle(scene.capture, scene.door, FixedBoxDetector([[5, 5, 60, 40]]))
    assert est.found and est.detector == "prior"
    assert "used the prior box" in est.reason
    assert _err_mm(est, scene) < 1.5


def test_bad_arguments_raise_value_error():
    scene = make_scene("lever", seed=1, distance=0.5, yaw=0.35, pitch=-0.2)
    with pytest.raises(ValueError, match="detector"):
        detect_handle(scene.capture, None)
    with pytest.raises(ValueError, match="capture"):
        detect_handle({"color": 1}, scene.door)
    with pytest.raises(ValueError, match="method"):
        DetectConfig(method="magic")
    with pytest.raises(ValueError, match="clusterer"):
        DetectConfig(clusterer="hdbscan")


@pytest.mark.parametrize("seed", range(6))
def test_garbage_depth_never_raises_nor_fabricates(seed):
    """Random blobs of depth in front of a door: found or not, never an exception or a NaN pose."""
    scene = make_scene("lever", distance=0.7, seed=3)
    rng = np.random.default_rng(seed)
    arrays = scene.capture.to_arrays()
    depth = arrays["depth"].astype(np.int64)
    for _ in range(20):
        v, u = rng.integers(0, depth.shape[1]), rng.integers(0, depth.shape[2])
        size = rng.integers(2, 60)
        depth[:, v:v + size, u:u + size] = rng.choice([0, rng.integers(200, 3000)])
    depth[:, rng.random(depth.shape[1:]) < rng.uniform(0, 0.9)] = 0
    depth[0, 0, 0] = 1000  # keep at least one valid pixel (an all-zero capture is a ValueError)
    arrays["depth"] = depth.astype(np.uint16)
    est = detect_handle(capture_from_arrays(arrays), scene.door)
    if est.found:
        assert np.all(np.isfinite(est.X_WH)) and np.isfinite(est.sigma_p_m)
    else:
        assert est.reason and est.p_WH is None


def test_holes_in_depth_are_tolerated():
    """Shiny metal and edges leave holes: 40 % of pixels dropped at random, the fit still holds."""
    scene = make_scene("lever", distance=0.5, yaw=0.35, pitch=-0.2, seed=1, dropout=0.4)
    est = detect_handle(scene.capture, scene.door)
    assert est.found, est.reason
    assert _err_mm(est, scene) < 2.0


@pytest.mark.parametrize("handle_type", ["lever", "pull_bar"])
def test_learned_box_cutting_the_handle_short_is_widened(handle_type):
    """A learned box 15 % short of the handle at one end (as loosely fitted network boxes are):
    with the ends counted from points (ray_ends=False), used as is, the grip end moves; widened by
    learned_box_margin_frac (default), it does not. With the rays' ends (default) the cut end is
    recognised as cut and the other end places the grasp point either way."""
    from pipeline.perception.detectors.prior import PriorHandleDetector

    scene = make_scene(handle_type, distance=0.7, seed=4)
    tight = PriorHandleDetector(scene.door, scene.face, scene.capture.intrinsics, scene.capture.camera_pose(0),
                                0.0).project_box()
    short = np.r_[tight[:2], tight[2:] - 0.15 * (tight[2:] - tight[:2])]
    counted = DetectConfig(ray_ends=False)
    widened = detect_handle(scene.capture, scene.door, FixedBoxDetector([short]), counted)
    as_is = detect_handle(scene.capture, scene.door, FixedBoxDetector([short]),
                          replace(counted, learned_box_margin_frac=0.0))
    assert widened.found and widened.detector == "fixed" and as_is.found
    assert _err_mm(widened, scene) < 1.5
    assert _err_mm(as_is, scene) > _err_mm(widened, scene) + 1.0
    for margin in (0.0, DetectConfig().learned_box_margin_frac):
        rays = detect_handle(scene.capture, scene.door, FixedBoxDetector([short]), DetectConfig(learned_box_margin_frac=margin))
        assert rays.found and _err_mm(rays, scene) < 1.5
    with pytest.raises(ValueError, match="learned_box_margin_frac"):
        DetectConfig(learned_box_margin_frac=-0.1)
