"""Simulator: rendered depth agrees with the truth geometry, noise matches the stated model,
seeds reproduce, files round-trip."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.geometry.camera import CameraIntrinsics, deproject_depth, project_points
from pipeline.geometry.se3 import invert, rotation_angle, transform_points
from pipeline.io.door_spec import door_spec_to_dict, parse_door_spec
from pipeline.sim import (Part, SimConfig, load_sample, perturb_door, render_frame, sample_camera_poses, sample_scene,
                          save_sample, simulate)
from pipeline.sim.sample import mask_to_rle, rle_to_mask

SMALL = dict(image_width=640, image_height=360)
NOISE_FREE = dict(depth_noise=False, dropout=False, metal_dropout=False, edge_holes=False, occlusion_shadow=False)


def _scene_and_frame(seed: int, config: SimConfig):
    rng = np.random.default_rng(seed)
    scene = sample_scene(rng, config)
    X_WC = sample_camera_poses(rng, scene, config, 1)[0]
    return scene, X_WC, render_frame(scene, X_WC, config, rng)


def _points_D(frame, pixels: np.ndarray, config: SimConfig, X_DC: np.ndarray) -> np.ndarray:
    depth_m = np.where(pixels, frame.depth.astype(float) * config.depth_scale_m, 0.0)
    points_C, _ = deproject_depth(depth_m, CameraIntrinsics.from_K(config.K, config.image_width, config.image_height))
    return transform_points(X_DC, points_C)


def _capped_cylinder_sdf(p: np.ndarray, a: np.ndarray, b: np.ndarray, r: float) -> np.ndarray:
    axis = b - a
    L = np.linalg.norm(axis)
    d = axis / L
    t = (p - a) @ d
    radial = np.linalg.norm(p - a - np.outer(t, d), axis=1)
    q = np.stack([radial - r, np.abs(t - L / 2) - L / 2], axis=1)
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)


def _handle_sdf_H(p_H: np.ndarray, handle) -> np.ndarray:
    """Signed distance [m] of points in H to the contract handle geometry (grip/neck/knob/bar)."""
    s, r, L = handle.standoff, handle.radius, handle.length or 0.0
    if handle.type == "lever":
        parts = [_capped_cylinder_sdf(p_H, np.array([-L / 2 - 0.5 * r, 0, 0]), np.array([L / 2, 0, 0]), r),
                 _capped_cylinder_sdf(p_H, np.array([-L / 2, 0, -s]), np.array([-L / 2, 0, 0]), 1.1 * r)]
    elif handle.type == "knob":
        parts = [np.linalg.norm(p_H, axis=1) - r,
                 _capped_cylinder_sdf(p_H, np.array([0, 0, -s]), np.array([0, 0, -0.5 * r]), 0.35 * r)]
    else:
        inset = min(0.04, 0.2 * L)
        parts = [_capped_cylinder_sdf(p_H, np.array([-L / 2, 0, 0]), np.array([L / 2, 0, 0]), r)]
        parts += [_capped_cylinder_sdf(p_H, np.array([x, 0, -s]), np.array([x, 0, 0]), 0.8 * r)
                  for x in (-L / 2 + inset, L / 2 - inset)]
    return np.min(np.stack(parts), axis=0)


@pytest.mark.parametrize("seed", range(6))
def test_noise_free_leaf_pixels_lie_on_the_leaf_face(seed):
    config = SimConfig(**SMALL, **NOISE_FREE)
    scene, X_WC, frame = _scene_and_frame(seed, config)
    X_DC = invert(scene.door.X_WD) @ X_WC
    p_D = _points_D(frame, frame.part == Part.LEAF, config, X_DC)
    assert len(p_D) > 5000
    face_y = (1.0 if scene.params.face == "+y" else -1.0) * scene.params.thickness / 2
    assert np.max(np.abs(p_D[:, 1] - face_y)) < 1e-3  # 1 mm quantisation is the only error
    w, h = scene.params.width, scene.params.height
    assert p_D[:, 0].min() > -1e-3 and p_D[:, 0].max() < w + 1e-3 and p_D[:, 2].max() < h + 1e-3


@pytest.mark.parametrize("seed", range(8))
def test_handle_mask_pixels_lie_on_the_handle_and_box_contains_grasp_point(seed):
    config = SimConfig(**SMALL, **NOISE_FREE)
    sample = simulate(seed, config)
    truth = sample.truth
    handle = truth.door.handle_on(truth.face)
    assert handle.type == truth.handle_type
    np.testing.assert_allclose(truth.X_WH, truth.X_WD @ handle.X_DH, atol=1e-12)
    mask = truth.handle_mask[0]
    assert mask.sum() > 30
    depth_m = np.where(mask, sample.capture.depth_m(0), 0.0)
    points_C, _ = deproject_depth(depth_m, sample.capture.intrinsics)
    p_H = transform_points(invert(truth.X_WH) @ sample.capture.camera_pose(0), points_C)
    sdf = _handle_sdf_H(p_H, handle)
    assert np.percentile(np.abs(sdf), 99) < 1.0e-3 and np.max(np.abs(sdf)) < 2.0e-3
    # the grasp point's projection lies inside the tight truth box
    uv, in_front = project_points(transform_points(invert(sample.capture.camera_pose(0)), truth.p_WH[None]),
                                  sample.capture.intrinsics)
    x0, y0, x1, y1 = truth.box_xyxy[0]
    assert in_front[0] and x0 <= uv[0, 0] + 0.5 <= x1 and y0 <= uv[0, 1] + 0.5 <= y1
    # the box is tight around the mask and inside the door box
    rows, cols = np.nonzero(mask)
    assert (x0, y0, x1, y1) == (cols.min(), rows.min(), cols.max() + 1, rows.max() + 1)
    dx0, dy0, dx1, dy1 = truth.door_box_xyxy[0]
    assert dx0 <= x0 and dy0 <= y0 and dx1 >= x1 and dy1 >= y1
    # the face normal points toward the camera
    assert truth.n_W @ (sample.capture.camera_pose(0)[:3, 3] - truth.p_WH) > 0


def test_depth_noise_matches_the_stated_model():
    config = SimConfig(**SMALL, dropout=False, metal_dropout=False, edge_holes=False, occlusion_shadow=False,
                       camera_distance_m=(0.9, 1.2))
    residuals, expected = [], []
    for seed in range(3):
        scene, X_WC, frame = _scene_and_frame(100 + seed, config)
        sel = (frame.part == Part.LEAF) | (frame.part == Part.WALL)
        z = frame.depth_true_m[sel].astype(float)
        residuals.append(frame.depth[sel] * config.depth_scale_m - z)
        # Intel's RMS formula plus the variance of the 1 mm quantisation step (q^2 / 12)
        expected.append(np.sqrt((z * z * 0.08 / (config.depth_focal_px * 0.050)) ** 2 + config.depth_scale_m ** 2 / 12))
    r = np.concatenate(residuals) / np.concatenate(expected)
    assert config.depth_focal_px == pytest.approx(640 / np.tan(np.deg2rad(43.5)))
    assert abs(r.mean()) < 0.02
    assert r.std() == pytest.approx(1.0, abs=0.03)


def test_dropout_rates_match_configuration():
    config = SimConfig(**SMALL, depth_noise=False, edge_holes=False, occlusion_shadow=False,
                       dropout_rate=(0.05, 0.05), metal_dropout_rate=(0.3, 0.3), handle_types=("push_bar",))
    scene, X_WC, frame = _scene_and_frame(7, config)
    leaf = frame.part == Part.LEAF
    handle = frame.part == Part.HANDLE
    assert np.mean(frame.depth[leaf] == 0) == pytest.approx(0.05, abs=0.01)
    # handle pixels: 1 - (1 - 0.05) * (1 - 0.3) = 0.335 dropped
    assert np.mean(frame.depth[handle] == 0) == pytest.approx(0.335, abs=0.06)


def test_edge_holes_and_occlusion_shadow_remove_depth_near_the_handle_outline():
    config = SimConfig(**SMALL, depth_noise=False, dropout=False, metal_dropout=False, edge_hole_rate=(1.0, 1.0))
    scene, X_WC, frame = _scene_and_frame(3, config)
    handle = frame.part == Part.HANDLE
    # the pixel left of each handle pixel that is not handle: background in the stereo shadow / edge
    left_of_handle = np.zeros_like(handle)
    left_of_handle[:, :-1] = handle[:, 1:] & ~handle[:, :-1]
    jump = np.zeros_like(handle)
    jump[:, :-1] = frame.depth_true_m[:, :-1] > frame.depth_true_m[:, 1:] + 0.02  # behind the handle, not rosette
    left_of_handle &= jump
    assert left_of_handle.sum() > 10
    assert np.mean(frame.depth[left_of_handle] == 0) > 0.95
    interior = handle & np.roll(handle, 2, 1) & np.roll(handle, -2, 1) & np.roll(handle, 2, 0) & np.roll(handle, -2, 0)
    assert np.mean(frame.depth[interior] > 0) > 0.95


def test_seeds_reproduce_and_differ():
    config = SimConfig(image_width=320, image_height=180)
    a, b, c = simulate(11, config, n_frames=2), simulate(11, config, n_frames=2), simulate(12, config, n_frames=2)
    for name in ("color", "depth", "X_WC", "timestamp"):
        np.testing.assert_array_equal(getattr(a.capture, name), getattr(b.capture, name))
    np.testing.assert_array_equal(a.prior.X_WD, b.prior.X_WD)
    np.testing.assert_array_equal(a.truth.handle_mask, b.truth.handle_mask)
    assert not np.array_equal(a.capture.depth, c.capture.depth)


def test_multi_frame_capture_has_30hz_timestamps_and_small_jitter():
    config = SimConfig(image_width=320, image_height=180)
    sample = simulate(5, config, n_frames=4)
    cap = sample.capture
    assert cap.n_frames == 4 and cap.depth.shape == (4, 180, 320)
    np.testing.assert_allclose(np.diff(cap.timestamp), 1 / 30, atol=1e-9)
    moves = np.linalg.norm(cap.X_WC[1:, :3, 3] - cap.X_WC[0, :3, 3], axis=1)
    assert np.all(moves > 0) and np.all(moves < 0.02)
    assert np.all(rotation_angle(np.swapaxes(cap.X_WC[1:, :3, :3], 1, 2) @ cap.X_WC[0, :3, :3]) < np.deg2rad(3))
    assert sample.truth.box_xyxy.shape == (4, 4) and sample.truth.handle_mask.shape == (4, 180, 320)


def test_prior_is_truth_perturbed_within_bounds():
    config = SimConfig(image_width=64, image_height=36)
    for seed in range(10):
        rng = np.random.default_rng(seed)
        scene = sample_scene(rng, config)
        prior = perturb_door(rng, scene.door, 0.03, 0.052)
        parse_door_spec(json.loads(json.dumps(door_spec_to_dict(prior))))
        pivot = np.array([scene.door.width / 2, 0, scene.door.height / 2])
        assert np.linalg.norm(transform_points(prior.X_WD, pivot[None]) - transform_points(scene.door.X_WD, pivot[None])) <= 0.03 + 1e-9
        assert rotation_angle(prior.X_WD[:3, :3].T @ scene.door.X_WD[:3, :3]) <= 0.052 + 1e-9
        for hp, ht in zip(prior.handles, scene.door.handles):
            assert np.linalg.norm(hp.X_DH[:3, 3] - ht.X_DH[:3, 3]) <= 0.03 + 1e-9
            assert rotation_angle(hp.X_DH[:3, :3].T @ ht.X_DH[:3, :3]) <= 0.052 + 1e-9


def test_every_handle_type_is_visible_from_the_sampled_cameras():
    config = SimConfig(image_width=320, image_height=180, render_color="flat")
    seen = set()
    for seed in range(24):
        sample = simulate(seed, config)
        assert np.isfinite(sample.truth.box_xyxy).all(), f"seed {seed}: handle not in view"
        assert 0.4 - 0.06 <= sample.truth.camera_distance_m[0] <= 1.2 + 0.06
        seen.add(sample.truth.handle_type)
    assert seen == {"lever", "knob", "pull_bar", "push_bar"}


def test_save_load_round_trip(tmp_path):
    sample = simulate(3, SimConfig(image_width=320, image_height=180), n_frames=2)
    save_sample(tmp_path, "s", sample)
    assert {p.name for p in tmp_path.iterdir()} == {"s.npz", "s.door.json", "s.truth.json"}
    back = load_sample(tmp_path, "s")
    for name in ("color", "depth", "K", "X_WC", "timestamp"):
        np.testing.assert_array_equal(getattr(back.capture, name), getattr(sample.capture, name))
    np.testing.assert_allclose(back.prior.X_WD, sample.prior.X_WD)
    np.testing.assert_array_equal(back.truth.handle_mask, sample.truth.handle_mask)
    np.testing.assert_allclose(back.truth.p_WH, sample.truth.p_WH)
    np.testing.assert_array_equal(back.truth.box_xyxy, sample.truth.box_xyxy)
    assert back.truth.handle_type == sample.truth.handle_type and back.truth.params == sample.truth.params


def test_rle_round_trip_with_leading_true():
    rng = np.random.default_rng(0)
    mask = rng.random((2, 7, 9)) < 0.3
    mask[0, 0, 0] = True
    np.testing.assert_array_equal(rle_to_mask(mask_to_rle(mask)), mask)


def test_bad_config_raises_value_error_naming_the_field():
    with pytest.raises(ValueError, match="render_color"):
        SimConfig(render_color="fancy")
    with pytest.raises(ValueError, match="n_frames"):
        simulate(0, SimConfig(image_width=64, image_height=36), n_frames=0)


def test_sim_command_writes_loadable_files(tmp_path):
    from pipeline.cli import main

    assert main(["sim", "--n", "2", "--seed", "1", "--out", str(tmp_path), "--width", "320", "--height", "180"]) == 0
    index = json.loads((tmp_path / "index.json").read_text())
    assert [d["stem"] for d in index["doors"]] == ["door_00000", "door_00001"]
    sample = load_sample(tmp_path, "door_00001")
    assert sample.capture.depth.shape == (1, 180, 320)


@pytest.mark.parametrize("seed", range(3))
def test_adaptive_raycast_equals_a_full_cast(seed):
    from pipeline.sim.render import raycast

    config = SimConfig(**SMALL, background="clutter" if seed % 2 else "plain")
    rng = np.random.default_rng(seed)
    scene = sample_scene(rng, config)
    X_WC = sample_camera_poses(rng, scene, config, 1)[0]
    full = raycast(scene, X_WC, config.K, config.image_width, config.image_height, normals=True, coarse_step_px=1)
    fast = raycast(scene, X_WC, config.K, config.image_width, config.image_height, normals=True, coarse_step_px=4)
    np.testing.assert_array_equal(fast[1], full[1])  # same part everywhere
    np.testing.assert_allclose(fast[0], full[0], atol=2e-6)
    np.testing.assert_allclose(fast[2], full[2], atol=1e-4)


def test_adaptive_raycast_stays_exact_for_small_far_handles():
    """Detector-training renders (small images, cameras up to 3 m) must not lose thin handles."""
    from pipeline.sim.render import raycast

    config = SimConfig(image_width=320, image_height=180, camera_distance_m=(2.5, 3.0), handle_types=("lever",),
                       lever_radius_m=(0.008, 0.008))
    for seed in range(3):
        rng = np.random.default_rng(seed)
        scene = sample_scene(rng, config)
        X_WC = sample_camera_poses(rng, scene, config, 1)[0]
        full = raycast(scene, X_WC, config.K, 320, 180, normals=False, coarse_step_px=1)
        fast = raycast(scene, X_WC, config.K, 320, 180, normals=False, coarse_step_px=4)
        np.testing.assert_array_equal(fast[1], full[1])
        assert (full[1] == Part.HANDLE).sum() > 0


def test_prior_dim_error_scales_handle_dims_within_bounds():
    from pipeline.sim import perturb_door

    rng = np.random.default_rng(4)
    scene = sample_scene(rng, SimConfig(image_width=64, image_height=36, handle_types=("lever",)))
    exact = perturb_door(np.random.default_rng(0), scene.door, 0.0, 0.0)
    assert all(a.radius == b.radius and a.length == b.length for a, b in zip(exact.handles, scene.door.handles))
    off = perturb_door(np.random.default_rng(0), scene.door, 0.0, 0.0, dim_error_frac=0.1)
    for a, b in zip(off.handles, scene.door.handles):
        for k in ("length", "radius", "standoff"):
            ratio = getattr(a, k) / getattr(b, k)
            assert 0.9 <= ratio <= 1.1 and ratio != 1.0


@pytest.mark.parametrize("sensor", ["d435i-iid", "d435i-realistic"])
def test_frames_from_one_pose_share_the_cast_yet_equal_frame_by_frame_rendering(sensor):
    from pipeline.sim import render_scene

    config = SimConfig(image_width=320, image_height=180, render_color="full", sensor=sensor)
    scene = sample_scene(np.random.default_rng(5), config)
    X = sample_camera_poses(np.random.default_rng(6), scene, config, 2)
    poses = np.stack([X[0], X[0], X[0], X[1]])  # a camera held still for three frames, then moved
    together = render_scene(scene, poses, config, np.random.default_rng(7))
    rng = np.random.default_rng(7)
    one_by_one = [render_frame(scene, P, config, rng) for P in poses]
    for a, b in zip(together, one_by_one):
        assert np.array_equal(a.color, b.color) and np.array_equal(a.depth, b.depth)
        assert np.array_equal(a.depth_true_m, b.depth_true_m) and np.array_equal(a.part, b.part)
    assert not np.array_equal(together[0].depth, together[1].depth)  # the noise is drawn per frame
