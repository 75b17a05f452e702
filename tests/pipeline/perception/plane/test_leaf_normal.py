"""The handle's z axis from the leaf (plane/leaf_normal.py): on a frame whose depth around the
handle is tilted and corrupted (a tilted escutcheon plate, a proud rosette, flying pixels at the
handle's edges), a plane near the handle is degrees off while the leaf fit stays within 1.5°, with
and without a map; sigma_n_rad is positive and of the size of the errors measured on simulated
frames (the fusion's use of it: tests/pipeline/perception/fuse/test_fuse.py)."""

import numpy as np
import pytest

from pipeline.geometry.se3 import invert, rot_z
from pipeline.io.capture import capture_from_arrays
from pipeline.perception.config import DetectConfig
from pipeline.perception.detect import detect_handle
from pipeline.perception.detectors.base import Detection
from pipeline.perception.plane.leaf_normal import reliable_depth, robust_plane_fit
from pipeline.perception.plane.ransac import fit_plane_ransac, normal_sigma
from pipeline.geometry.plane import Plane
from pipeline.sim import SimConfig, simulate

from perception_scenes import camera_looking_at, intrinsics_K, make_door, render_depth

H_IMG, W_IMG = 360, 640


class _BoxDetector:
    """A fixed box as the detector's (the plane stage after it is what is tested)."""

    name = "fixed"

    def __init__(self, box):
        self.box = np.asarray(box, float)

    def detect(self, color):
        return [Detection(box_xyxy=self.box, score=0.9, class_name="handle")]


def _angle_deg(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(abs(a @ b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def _corrupted_frame(tilt_rad: float = np.radians(10.0), seed: int = 0):
    """A lever on a leaf seen from 1.0 m, its surroundings made as bad as real depth makes them:
    an escutcheon plate 18 x 30 cm around the handle tilted by ``tilt_rad`` about the vertical
    (its far edge stands ~1.5 cm off the leaf), a rosette 3 cm in radius 8 mm proud, a skirt of
    depth pulled up to 8 mm toward the camera on the latch side, flying pixels
    on 70 % of a 2-px band at every depth edge, D435i-like noise. Returns (capture, door, the
    true normal in W, the handle's pixel box, the leaf points within 12 cm of the grasp point
    (outside the handle) in C)."""
    rng = np.random.default_rng(seed)
    door = make_door("lever", X_WD=np.eye(4))
    h = door.handles[0]
    X_WH = door.X_WD @ h.X_DH
    X_WC = camera_looking_at(X_WH[:3, 3], X_WH[:3, 2], 1.0, yaw=0.3, pitch=-0.1)
    K = intrinsics_K()
    z = render_depth(door, X_WC, K)
    bare = render_depth(door, X_WC, K, handle_present=False)
    handle = np.abs(z - bare) > 1e-6
    rows, cols = np.nonzero(handle)
    box = np.array([cols.min(), rows.min(), cols.max() + 1, rows.max() + 1], float)

    v, u = np.mgrid[0:H_IMG, 0:W_IMG].astype(float)
    rays_C = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    X_DC = invert(door.X_WD) @ X_WC
    o_D = X_DC[:3, 3]
    d_D = rays_C.reshape(-1, 3) @ X_DC[:3, :3].T  # rays (z_C = 1) in D
    p_D = o_D + bare.reshape(-1, 1) * d_D
    y_face = door.thickness / 2
    foot = np.array([h.X_DH[0, 3], y_face, h.X_DH[2, 3]])
    on_leaf = (~handle.reshape(-1)) & (np.abs(p_D[:, 1] - y_face) < 1e-6) & (bare.reshape(-1) > 0)
    rel = p_D - foot

    def retrace(mask, point, normal):
        t = ((point - o_D) @ normal) / (d_D[mask] @ normal)
        out = z.reshape(-1)
        out[mask] = t

    plate = on_leaf & (np.abs(rel[:, 0]) < 0.09) & (np.abs(rel[:, 2]) < 0.15)
    n_plate = rot_z(tilt_rad)[:3, :3] @ np.array([0.0, 1.0, 0.0])
    retrace(plate, foot + np.array([0.0, 0.006, 0.0]), n_plate)
    rosette = on_leaf & (np.hypot(rel[:, 0], rel[:, 2]) < 0.03)
    retrace(rosette, foot + np.array([0.0, 0.008 + 0.006, 0.0]), n_plate)
    # a skirt of depth pulled toward the camera on the latch side, beyond the plate (a phone's
    # smoothing of the handle into the leaf, multipath in the corner with the frame): up to 8 mm,
    # fading over 25 cm
    rho = np.hypot(rel[:, 0], rel[:, 2])
    skirt = on_leaf & ~plate & (rel[:, 0] > 0) & (rho < 0.25)
    lift = 0.008 * (1.0 - rho[skirt] / 0.25)
    z.reshape(-1)[skirt] *= 1.0 - lift / np.maximum(-(d_D[skirt] @ np.array([0.0, 1.0, 0.0])) * z.reshape(-1)[skirt], 1e-6)

    # flying pixels: a 2-px band along every depth edge with depths mixed between its sides
    zf = np.where(z > 0, z, 10.0)
    edge = np.zeros(z.shape, bool)
    edge[:, 1:] |= np.abs(np.diff(zf, axis=1)) > 0.01
    edge[:, :-1] |= np.abs(np.diff(zf, axis=1)) > 0.01
    edge[1:] |= np.abs(np.diff(zf, axis=0)) > 0.01
    edge[:-1] |= np.abs(np.diff(zf, axis=0)) > 0.01
    band = edge.copy()
    band[:, 1:] |= edge[:, :-1]
    band[:, :-1] |= edge[:, 1:]
    lo = np.minimum.reduce([np.roll(zf, s, a) for s in (-2, 2) for a in (0, 1)])
    hi = np.maximum.reduce([np.roll(zf, s, a) for s in (-2, 2) for a in (0, 1)])
    hi = np.minimum(hi, 3.0)
    w = rng.random(z.shape)
    fly = band & (rng.random(z.shape) < 0.7) & (z > 0)
    z = np.where(fly, 1.0 / (w / lo + (1 - w) / hi), z)
    sigma = z**2 * 0.08 / (674.0 * 0.05)  # as perception_scenes: the D435i at full-resolution disparity
    z = np.where(z > 0, z + rng.normal(size=z.shape) * sigma, 0.0)
    z[rng.random(z.shape) < 0.02] = 0.0
    depth = np.round(z / 0.001).astype(np.uint16)
    color = np.full((H_IMG, W_IMG, 3), 128, np.uint8)
    capture = capture_from_arrays({"color": color[None], "depth": depth[None], "depth_scale": 0.001, "K": K,
                                   "timestamp": np.zeros(1), "X_WC": X_WC[None]})
    # the leaf points near the handle, as a small plane around it would take them
    pts_C = (rays_C * (depth.astype(float) * 0.001)[..., None]).reshape(-1, 3)
    near = on_leaf & (np.hypot(rel[:, 0], rel[:, 2]) < 0.12) & (depth.reshape(-1) > 0)
    return capture, door, X_WH[:3, 2].copy(), box, pts_C[near], X_WC


@pytest.fixture(scope="module")
def corrupted():
    return _corrupted_frame()


def test_a_plane_near_the_corrupted_handle_is_degrees_off(corrupted):
    capture, door, n_true_W, box, near_C, X_WC = corrupted
    local = fit_plane_ransac(near_C)
    assert local is not None
    assert _angle_deg(X_WC[:3, :3] @ local.plane.normal, n_true_W) > 5.0


@pytest.mark.parametrize("with_map", [True, False])
def test_the_leaf_fit_keeps_the_normal_within_a_degree_and_a_half(corrupted, with_map):
    capture, door, n_true_W, box, _, _ = corrupted
    if with_map:
        est = detect_handle(capture, door, None, DetectConfig())
    else:
        est = detect_handle(capture, None, _BoxDetector(box), DetectConfig())
    assert est.found, est.reason
    assert est.normal_source == "leaf"
    assert _angle_deg(est.n_W, n_true_W) < 1.5
    np.testing.assert_allclose(est.X_WH[:3, 2], est.n_W, atol=1e-9)
    # its sigma is positive, and no smaller than a fraction of a degree's error it could show
    assert 0.0 < est.sigma_n_rad < np.radians(2.0)
    js = est.to_json()
    assert js["normal_source"] == "leaf" and js["sigma_n_rad"] == pytest.approx(est.sigma_n_rad)


def test_without_a_map_the_ring_and_the_old_widening_tilt_where_the_leaf_fit_does_not(corrupted):
    """Without a map the ring around the box lies on the plate, and the previous widening
    (``leaf_normal=False``) grew into the wall 2 cm behind the leaf; the leaf fit stops at the step."""
    capture, _, n_true_W, box, _, _ = corrupted
    errors = {}
    for name, config in (("ring", DetectConfig(leaf_plane=False)), ("widened", DetectConfig(leaf_normal=False)),
                         ("leaf", DetectConfig())):
        est = detect_handle(capture, None, _BoxDetector(box), config)
        assert est.found, est.reason
        errors[name] = _angle_deg(est.n_W, n_true_W)
    assert errors["ring"] > 1.5 and errors["widened"] > 0.5 and errors["leaf"] < 0.3, errors


def test_reliable_depth_drops_steps_holes_and_range():
    z = np.full((20, 30), 1.0)
    z[:, 15:] = 1.2  # a 20-cm step
    z[5, 5] = 0.0
    z[15, 5] = 4.0
    ok = reliable_depth(z, 455.0, 3.0, 1.0)
    assert not ok[:, 13:17].any() and ok[:, 2:12].sum() > 0 and ok[:, 19:28].all()
    assert not ok[5, 5] and not ok[15, 5] and not ok[4, 5]  # and the hole's neighbours
    tilted = 1.0 / (1.0 + 0.002 * np.arange(30))[None, :].repeat(20, 0)  # a tilted plane: 1/z linear
    assert reliable_depth(tilted, 455.0, 3.0, 1.0)[1:-1, 1:-1].all()


def test_the_plane_covariance_matches_the_scatter_of_fits():
    """normal_sigma on i.i.d. noise: the RMS angle over repeated draws is the predicted sigma."""
    rng = np.random.default_rng(3)
    uv = rng.uniform(-0.4, 0.4, size=(800, 2))
    errs, sigmas = [], []
    for _ in range(200):
        q = np.column_stack([uv, 1.0 + 0.002 * rng.normal(size=800)])
        out = robust_plane_fit(q, Plane(np.array([0.0, 0.0, -1.0]), 1.0), np.ones(800), 1.5, 3.5)
        assert out is not None
        fit, _ = out
        errs.append(_angle_deg(fit.plane.normal, np.array([0.0, 0.0, 1.0])))
        sigmas.append(np.degrees(fit.sigma_n_rad))
    ratio = np.sqrt(np.mean(np.square(errs))) / np.sqrt(np.mean(np.square(sigmas)))
    assert 0.8 < ratio < 1.25, ratio
    # the analytic value: 2 mm over an 0.8-m square of 800 points, sqrt(2) * 0.002 / (0.8 / sqrt(12) * sqrt(800))
    assert np.mean(sigmas) == pytest.approx(np.degrees(np.sqrt(2) * 0.002 / (0.8 / np.sqrt(12) * np.sqrt(800))), rel=0.1)
    # the jackknife over blocks sees a correlated tilt the i.i.d. covariance cannot
    q = np.column_stack([uv, 1.0 + 0.002 * rng.normal(size=800) + 0.004 * np.sin(uv[:, 0] * 12)])
    blocks = (np.clip((uv[:, 0] + 0.4) / 0.2, 0, 3).astype(int) * 4 + np.clip((uv[:, 1] + 0.4) / 0.2, 0, 3).astype(int))
    n = np.array([0.0, 0.0, 1.0])
    r = q[:, 2] - 1.0
    assert normal_sigma(q, np.ones(800), n, r, blocks) > normal_sigma(q, np.ones(800), n, r)


def test_sigma_n_is_of_the_size_of_the_errors_on_simulated_frames():
    """d435i-realistic frames with the map: the normal's error RMS within a factor 2.5 of the RMS
    sigma_n_rad (correlated noise and ripple are what sets both)."""
    errs, sigmas = [], []
    for seed in range(8):
        sample = simulate(seed, SimConfig(image_width=640, image_height=360, sensor="d435i-realistic"))
        est = detect_handle(sample.capture, sample.prior, None, DetectConfig())
        assert est.found, est.reason
        errs.append(np.radians(_angle_deg(est.n_W, sample.truth.n_W)))
        sigmas.append(est.sigma_n_rad)
    ratio = np.sqrt(np.mean(np.square(errs))) / np.sqrt(np.mean(np.square(sigmas)))
    assert 0.4 < ratio < 2.5, (ratio, errs, sigmas)
    assert np.degrees(max(errs)) < 0.5
