"""Flush handles, end to end: the contract type, the simulator's recess, the estimator's flush
path (with and without a map), the planner's and the physics' refusals."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.geometry.camera import deproject_depth
from pipeline.geometry.se3 import invert, transform_points
from pipeline.io.door_spec import door_spec_to_dict, make_X_DH, parse_door_spec
from pipeline.perception.detect import detect_handle
from pipeline.perception.detectors.base import Detection
from pipeline.sim import SimConfig, simulate

FLUSH = dict(image_width=640, image_height=360, handle_types=("flush",), render_color="flat",
             camera_distance_m=(0.4, 0.8))


def _flush_spec(face="+y", **extra):
    X_DH = make_X_DH(width=0.6, thickness=0.02, face=face, handle_type="flush", height=0.9, latch_offset=0.05,
                     standoff=0.0)
    handle = {"face": face, "type": "flush", "X_DH": X_DH.tolist(), "length": 0.1, "radius": 0.015, **extra}
    return {"name": "cabinet", "width": 0.6, "height": 1.2, "thickness": 0.02, "swing": "cw",
            "X_WD": np.eye(4).tolist(), "handles": [handle]}


def test_flush_is_a_contract_type_with_its_grasp_point_on_the_face():
    door = parse_door_spec(_flush_spec("-y"))
    h = door.handles[0]
    assert h.type == "flush" and h.standoff is None and h.length == 0.1 and h.radius == 0.015
    np.testing.assert_allclose(h.X_DH[:3, 3], [0.55, -0.01, 0.9])  # on the -y face, latch offset from the edge
    np.testing.assert_allclose(h.X_DH[:3, 0], [0, 0, 1])  # +x along the opening, upward
    assert parse_door_spec(door_spec_to_dict(door)).handles[0].type == "flush"
    with pytest.raises(ValueError, match="standoff"):
        parse_door_spec(_flush_spec(standoff=0.05))
    bad = _flush_spec()
    bad["handles"][0]["X_DH"][1][3] = 0.05  # 4 cm in front of the face
    with pytest.raises(ValueError, match="on face"):
        parse_door_spec(bad)
    missing = _flush_spec()
    del missing["handles"][0]["radius"]
    with pytest.raises(ValueError, match="radius"):
        parse_door_spec(missing)


@pytest.mark.parametrize("seed", range(3))
def test_the_simulator_renders_a_recess_behind_the_face(seed):
    config = SimConfig(**{**FLUSH, "depth_noise": False, "dropout": False, "metal_dropout": False,
                          "edge_holes": False, "occlusion_shadow": False})
    sample = simulate(seed, config)
    truth = sample.truth
    handle = truth.door.handle_on(truth.face)
    mask = truth.handle_mask[0]
    assert truth.handle_type == "flush" and mask.sum() > 100
    depth_m = np.where(mask, sample.capture.depth_m(0), 0.0)
    points_C, _ = deproject_depth(depth_m, sample.capture.intrinsics)
    p_H = transform_points(invert(truth.X_WH) @ sample.capture.camera_pose(0), points_C)
    # nothing of the handle stands off the face (H's z = 0 is the face), all of it lies in the opening
    assert p_H[:, 2].max() < 0.001 and p_H[:, 2].min() > -truth.params["recess_depth"] - 0.001
    assert np.percentile(np.abs(p_H[:, 0]), 99.5) < handle.length / 2 + 0.0015
    assert np.percentile(np.abs(p_H[:, 1]), 99.5) < handle.radius + 0.0015
    assert np.mean(p_H[:, 2] < -0.003) > 0.5  # most of what is seen is the recess, behind the face
    x0, y0, x1, y1 = truth.box_xyxy[0]
    assert x1 - x0 > 5 and y1 - y0 > 5


def test_the_default_simulator_still_has_no_flush_handles():
    assert "flush" not in SimConfig().handle_types


@pytest.mark.parametrize("sensor", ["d435i-iid", "d435i-realistic"])
def test_mapped_flush_handles_are_found_on_the_plane_with_an_honest_sigma(sensor):
    errors, sigmas = [], []
    for seed in range(8):
        sample = simulate(seed, SimConfig(**FLUSH, sensor=sensor))
        est = detect_handle(sample.capture, sample.prior)
        assert est.found and est.handle_type == "flush", est.reason
        assert est.reason.startswith("ok; flush:")
        err = np.linalg.norm(est.p_WH - sample.truth.p_WH)
        errors.append(err)
        sigmas.append(est.sigma_p_m)
        # on the face plane, normal to it, and +x up along the vertical opening
        a, b, c, d = est.plane_W
        assert abs(np.array([a, b, c]) @ sample.truth.p_WH + d) < 0.003
        assert np.degrees(np.arccos(min(1.0, est.n_W @ sample.truth.n_W))) < 1.0
        assert est.X_WH[:3, 0] @ np.array([0.0, 0.0, 1.0]) > 0.9
    errors, sigmas = np.array(errors), np.array(sigmas)
    assert np.median(errors) < 0.004 and errors.max() < 0.02
    assert 0.3 < np.sqrt(np.mean(sigmas ** 2)) / np.sqrt(np.mean(errors ** 2)) < 4.0


class _BoxDetector:
    """A detector with a given handle box (stands in for the network: the geometry after it is tested)."""

    name = "fixed"

    def __init__(self, box):
        self.box = np.asarray(box, float)

    def detect(self, color):
        return [Detection(box_xyxy=self.box, score=0.8, class_name="handle")]


def test_without_a_map_a_box_with_a_recess_and_nothing_standing_off_is_a_flush_handle():
    sample = simulate(3, SimConfig(**FLUSH))
    x0, y0, x1, y1 = sample.truth.box_xyxy[0]
    pad = 0.2 * np.array([x1 - x0, y1 - y0])
    capture = sample.capture
    est = detect_handle(capture, None, _BoxDetector([x0 - pad[0], y0 - pad[1], x1 + pad[0], y1 + pad[1]]))
    assert est.found and est.handle_type == "flush" and "recess" in est.reason
    assert np.linalg.norm(est.p_WH - sample.truth.p_WH) < 0.006
    # a box on a bare stretch of leaf: no recess and nothing standing off, so nothing supports a
    # point there; without a map its centre on the plane would be a guess, which is not a find
    dx0, dy0, dx1, dy1 = sample.truth.door_box_xyxy[0]
    side = 0.5 * (x1 - x0)  # a small box on bare leaf below (or above) the recess
    cy = y1 + 2 * side if y1 + 3 * side < dy1 else y0 - 3 * side
    cx = (x0 + x1) / 2
    assert dx0 < cx - side and cx + side < dx1 and dy0 < cy < dy1
    bare = detect_handle(capture, None, _BoxDetector([cx - side, cy, cx + side, cy + 2 * side]))
    # (the no-map ranking may not even try it: nothing supports it there either)
    assert not bare.found and bare.reason.startswith("no handle"), bare.reason
    assert "guess" in bare.reason or "nothing stands off or is recessed" in bare.reason
    assert bare.p_WH is None


def test_bad_flush_settings_are_refused():
    from pipeline.perception.config import DetectConfig

    for bad in (dict(flush_min_depth_m=0.0), dict(flush_min_depth_m=0.05, flush_max_depth_m=0.01),
                dict(flush_smooth_px=0)):
        with pytest.raises(ValueError, match="flush_"):
            DetectConfig(**bad)


def test_the_planner_refuses_a_flush_handle_and_the_physics_names_why():
    from pipeline.physics.dynamics import nominal_door_dynamics, sample_door_dynamics
    from pipeline.planning.door_plan import plan_door_opening
    from pipeline.robot.model import load_default_robot

    door = parse_door_spec(_flush_spec())
    robot = load_default_robot()
    plan = plan_door_opening(door, "+y", robot, None, np.array([0.3, 1.5, -np.pi / 2]))
    assert not plan.ok and "flush" in plan.reason and "nothing standing off the leaf" in plan.reason
    with pytest.raises(ValueError, match="flush"):
        sample_door_dynamics(np.random.default_rng(0), door, "flush")
    import mujoco

    from pipeline.physics.door_mjcf import add_door

    with pytest.raises(ValueError, match="flush"):
        add_door(mujoco.MjSpec(), door, nominal_door_dynamics(door, "flush"))
