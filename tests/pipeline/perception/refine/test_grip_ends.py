"""grip_ends: the grip's ends from the rays through the fitted cylinder, on exactly ray-cast scenes
(perception_scenes, not the simulator) with the stereo artefacts drawn here: holes in blobs on the
handle (chrome), flying pixels at depth edges, an occlusion band on the leaf beside the handle."""

import numpy as np
import pytest

from perception_scenes import camera_looking_at, intrinsics_K, make_door, render_depth
from pipeline.geometry.camera import CameraIntrinsics
from pipeline.geometry.se3 import make_transform, rot_x
from pipeline.io.capture import capture_from_arrays
from pipeline.perception.config import DetectConfig
from pipeline.perception.detect import detect_handle
from pipeline.perception.refine.grip_ends import RayEndsConfig, depth_discontinuity, ray_grip_ends, step_threshold

W, H = 640, 360


def _blobs(shape, size_px, rng):
    """A blocky random field: one N(0, 1) value per size_px x size_px cell."""
    gh, gw = -(-shape[0] // size_px), -(-shape[1] // size_px)
    return np.kron(rng.standard_normal((gh, gw)), np.ones((size_px, size_px)))[:shape[0], :shape[1]]


def _scene(handle_type, seed, distance=0.6, yaw=0.3, pitch=-0.15, chrome=0.0, flying=0.0, shadow_px=0, cut=None):
    """(capture, door, p_WH, x_W): a D435-like noisy depth of the door, with holes in blobs of 3 px
    over a share ``chrome`` of the handle, mixed depths on a share ``flying`` of the depth-edge
    pixels, the leaf missing for ``shadow_px`` px left of the handle and, with cut = (t0, t1) [m],
    no depth on the handle between those coordinates along its grip."""
    rng = np.random.default_rng(seed)
    door = make_door(handle_type, length=0.3 if handle_type != "lever" else 0.13, X_WD=make_transform(rot_x(0.0), [1.0, 2.0, 0.0]))
    X_WH = door.X_WD @ door.handles[0].X_DH
    X_WC = camera_looking_at(X_WH[:3, 3], X_WH[:3, 2], distance, yaw, pitch)
    K = intrinsics_K()
    z = render_depth(door, X_WC, K)
    handle = np.abs(z - render_depth(door, X_WC, K, handle_present=False)) > 1e-6
    sigma = z**2 * 0.08 / (674.0 * 0.05)
    noisy = np.where(z > 0, z + rng.standard_normal(z.shape) * sigma, 0.0)
    if flying > 0:
        edge = depth_discontinuity(z, 0.02)
        pad = np.pad(z, 1, mode="edge")
        nb = np.stack([pad[dy:dy + H, dx:dx + W] for dy in range(3) for dx in range(3)])
        near, far = nb.min(axis=0), nb.max(axis=0)
        w = rng.random(z.shape)
        mixed = 1.0 / (w / near + (1.0 - w) / far)  # mixed in disparity, as a stereo window does
        noisy = np.where(edge & (rng.random(z.shape) < flying), mixed, noisy)
    if chrome > 0:
        from statistics import NormalDist

        holes = handle & (_blobs(z.shape, 3, rng) < NormalDist().inv_cdf(chrome))
        noisy[holes] = 0.0
    if cut is not None:
        v, u = np.mgrid[0:H, 0:W].astype(float)
        p_C = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=-1)
        p_W = p_C @ X_WC[:3, :3].T + X_WC[:3, 3]
        t = (p_W - X_WH[:3, 3]) @ X_WH[:3, 0]
        noisy[handle & (t > cut[0]) & (t < cut[1])] = 0.0
    if shadow_px > 0:
        band = np.zeros_like(handle)
        for j in range(1, shadow_px + 1):
            band[:, :-j] |= handle[:, j:]
        noisy[band & ~handle] = 0.0
    depth = np.round(noisy / 0.001).astype(np.uint16)
    color = np.full((H, W, 3), 128, np.uint8)
    capture = capture_from_arrays({"color": color[None], "depth": depth[None], "depth_scale": 0.001, "K": K,
                                   "timestamp": np.zeros(1), "X_WC": X_WC[None]})
    return capture, door, X_WH[:3, 3], X_WH[:3, 0]


def _axis_errors_mm(handle_type, seeds, ray_ends=True, **effects):
    out = []
    for seed in seeds:
        capture, door, p_WH, x_W = _scene(handle_type, seed, **effects)
        est = detect_handle(capture, door, config=DetectConfig(ray_ends=ray_ends))
        assert est.found, est.reason
        out.append(float((est.p_WH - p_WH) @ x_W) * 1e3)
    return np.array(out)


@pytest.mark.parametrize("handle_type", ["pull_bar", "lever"])
def test_chrome_blob_holes_do_not_move_the_ends(handle_type):
    """40 % of the handle's pixels lost in 3-px blobs: counting points moves the grasp point along
    the grip by millimetres, the rays keep it within a fraction of a pixel (1.3 mm at 0.6 m here)."""
    seeds = range(4)
    rays = _axis_errors_mm(handle_type, seeds, chrome=0.4)
    counts = _axis_errors_mm(handle_type, seeds, ray_ends=False, chrome=0.4)
    assert np.sqrt(np.mean(rays**2)) < 0.8
    assert np.sqrt(np.mean(rays**2)) < 0.7 * np.sqrt(np.mean(counts**2))


@pytest.mark.parametrize("yaw", [0.3, -0.3])
def test_flying_pixels_and_shadow_band_leave_the_ends_unbiased(yaw):
    """Mixed depths on 60 % of the depth-edge pixels and an 8-px occlusion band beside the handle
    (on either end of a horizontal bar as the view turns): the grasp point stays unbiased along
    the grip, the mean over seeds within half a pixel footprint (0.66 mm at 0.6 m here), each
    within 1.5 mm; the band alone moves nothing."""
    err = _axis_errors_mm("push_bar", range(4), yaw=yaw, flying=0.6, shadow_px=8)
    assert abs(err.mean()) < 0.66
    assert np.max(np.abs(err)) < 1.5
    clean = _axis_errors_mm("push_bar", range(2), yaw=yaw)
    np.testing.assert_allclose(_axis_errors_mm("push_bar", range(2), yaw=yaw, shadow_px=8), clean, atol=0.05)


def test_a_grip_cut_in_two_by_holes_is_joined():
    """No depth over 3 cm of a 30 cm bar (a chrome blob across it): the clusterer keeps the pieces
    apart and the larger is taken; the rays through its fitted cylinder see the grip go on past
    the gap (stopped rays, none passing) and the whole bar is fitted."""
    capture, door, p_WH, x_W = _scene("pull_bar", 0, distance=0.7, cut=(0.04, 0.07))
    joined = detect_handle(capture, door)
    counted = detect_handle(capture, door, config=DetectConfig(ray_ends=False))
    assert joined.found and counted.found
    assert np.linalg.norm(joined.p_WH - p_WH) < 1.5e-3
    assert np.linalg.norm(counted.p_WH - p_WH) > 10e-3  # the piece's own ends


def test_ray_ends_on_a_clean_cylinder():
    """Exact depth of a horizontal bar: both ends within half a pixel footprint of the truth,
    from the true axis; an end the window cuts off has no rays passing beyond it."""
    capture, door, p_WH, x_W = _scene("push_bar", 0, distance=0.7, yaw=0.25, pitch=0.0)
    z = capture.depth_m(0)
    X_CW = np.linalg.inv(capture.camera_pose(0))
    p_C, a_C = X_CW[:3, :3] @ p_WH + X_CW[:3, 3], X_CW[:3, :3] @ x_W
    intr = capture.intrinsics
    L = door.handles[0].length
    low, high = ray_grip_ends(z, 0, 0, intr, p_C, a_C, door.handles[0].radius, 0.0005, -L / 2 + 0.004, L / 2 - 0.004)
    footprint = 0.7 / intr.fx
    assert low is not None and high is not None
    assert abs(low.t + L / 2) < 0.5 / np.sin(1.3) * footprint + 0.0005
    assert abs(high.t - L / 2) < 0.5 / np.sin(1.3) * footprint + 0.0005
    assert low.n_beyond >= RayEndsConfig().min_rays and high.n_beyond >= RayEndsConfig().min_rays


def test_step_threshold_and_bad_input():
    s = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0])
    on = np.array([True, True, True, False, False, True, False, False])  # one stray "on" beyond the step
    misfit, last_on, first_off = step_threshold(np.arange(8.0), on)
    assert misfit == 1 and last_on == 2.0 and first_off == 3.0
    with pytest.raises(ValueError):
        step_threshold(np.array([]), np.array([], bool))
    with pytest.raises(ValueError):
        step_threshold(s, on[:3])
    with pytest.raises(ValueError):
        RayEndsConfig(core_frac=0.0)
    with pytest.raises(ValueError):
        RayEndsConfig(inside_px=2.0)
    intr = CameraIntrinsics(455.0, 455.0, 319.5, 179.5, W, H)
    with pytest.raises(ValueError):
        ray_grip_ends(np.zeros((10, 10)), 0, 0, intr, np.zeros(3), np.array([1.0, 0, 0]), 0.01, 0.001, 0.1, -0.1)
    with pytest.raises(ValueError):
        ray_grip_ends(np.zeros(10), 0, 0, intr, np.zeros(3), np.array([1.0, 0, 0]), 0.01, 0.001, -0.1, 0.1)
