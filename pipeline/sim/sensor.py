"""The "d435i-realistic" depth and colour model: the stereo effects an Intel D435i shows beside
Intel's axial RMS (docs/simulator.md, "Sensor model").

The D435i measures disparity d = f B / z (f the depth imager's focal length [px], B = 50 mm) by
matching a window of the left image in the right one; the depth image is referenced to the left
imager and then registered to the colour camera. Each effect below has its own parameter in
:class:`~pipeline.sim.config.SimConfig` and its own test (tests/pipeline/sim/test_sensor.py):

- disparity noise correlated over the matching window (``stereo_window_px``,
  ``stereo_correlated_frac``) plus a low-frequency ripple (``ripple_disparity_px``,
  ``ripple_period_px``); the total per-pixel RMS stays Intel's ``depth_subpixel`` [px], so the
  axial RMS is still z^2 subpixel / (f B);
- a per-unit depth-scale error (``depth_scale_error_frac``) and a colour/depth registration
  offset (``registration_offset_px``), both fixed per scene (calibration);
- flying pixels: a depth-edge pixel whose window straddles both surfaces gets a disparity mixed
  between them (``flying_pixel_rate`` of the edge pixels that are not holes);
- the occlusion shadow of the left-referenced depth (left of near objects), grown by
  ``shadow_margin_px`` on its far side;
- holes in blobs on chrome handles (``chrome_prob``, ``chrome_hole_rate``, ``chrome_blob_px``)
  and where a glossy leaf mirrors the projector back (view within ``glossy_spot_rad`` of its
  normal; ``glossy_leaf_prob``);
- colour: an exposure gain per scene (``exposure_gain``, clipped: dark and blown-out frames) and
  motion blur in a random direction (``motion_blur_prob``, ``motion_blur_px``).

Per-scene draws live in :class:`SensorState`; per-frame draws come from the frame's generator.
"""

from __future__ import annotations

from dataclasses import dataclass
from statistics import NormalDist

import cv2
import numpy as np

from pipeline.sim.config import HANDLE_PARTS, Part, SimConfig

__all__ = ["SensorState", "StereoGeometry", "stereo_geometry", "draw_sensor_state", "realistic_depth", "realistic_color",
           "smooth_field",
           "depth_edges", "occlusion_shadow", "shift_image"]


@dataclass(frozen=True)
class SensorState:
    """Per-scene draws of the realistic model.

    depth_scale_error: z_measured = z (1 + e) [1]; registration_offset_px (du, dv): a surface
    point seen at colour pixel (u, v) has its depth at (u + du, v + dv) [px]; flying_pixel_rate:
    share of the unholed depth-edge pixels with mixed depth [1]; chrome: the handle is chrome,
    chrome_hole_rate the share of its pixels in holes [1]; glossy_leaf: the leaf mirrors the
    projector within glossy_spot_rad [rad] of its normal; exposure_gain: colour gain [1].
    """

    depth_scale_error: float
    registration_offset_px: tuple[float, float]
    flying_pixel_rate: float
    chrome: bool
    chrome_hole_rate: float
    glossy_leaf: bool
    glossy_spot_rad: float
    exposure_gain: float


def draw_sensor_state(rng: np.random.Generator, config: SimConfig) -> SensorState:
    """One scene's draws (always the same number of draws, whatever the ranges)."""
    u = lambda lo_hi: float(rng.uniform(lo_hi[0], lo_hi[1]))  # noqa: E731
    a = float(config.registration_offset_px)
    return SensorState(
        depth_scale_error=u(config.depth_scale_error_frac),
        registration_offset_px=(float(rng.uniform(-a, a)), float(rng.uniform(-a, a))),
        flying_pixel_rate=u(config.flying_pixel_rate),
        chrome=bool(rng.random() < config.chrome_prob), chrome_hole_rate=u(config.chrome_hole_rate),
        glossy_leaf=bool(rng.random() < config.glossy_leaf_prob), glossy_spot_rad=u(config.glossy_spot_rad),
        exposure_gain=u(config.exposure_gain),
    )


def smooth_field(shape: tuple[int, int], scale_px: float, rng: np.random.Generator) -> np.ndarray:
    """Zero-mean, unit-std random field (H, W) float32 varying over about ``scale_px`` pixels:
    Gaussian noise on a grid of that spacing, bicubically upsampled, normalised over the image."""
    H, W = shape
    gh, gw = int(np.ceil(H / scale_px)) + 3, int(np.ceil(W / scale_px)) + 3
    grid = rng.standard_normal((gh, gw), dtype=np.float32)
    big = cv2.resize(grid, (int(round(gw * scale_px)), int(round(gh * scale_px))), interpolation=cv2.INTER_CUBIC)
    oy, ox = (big.shape[0] - H) // 2, (big.shape[1] - W) // 2
    field = big[oy:oy + H, ox:ox + W]
    sample = field[::3, ::3]  # the moments of a field smooth over >= 2 px, at a ninth of the cost
    return ((field - np.float32(sample.mean())) * np.float32(1.0 / max(float(sample.std()), 1e-6))).astype(np.float32)


def depth_edges(z: np.ndarray, jump_m: float) -> np.ndarray:
    """Pixels with a 4-neighbour whose depth differs by more than jump_m (misses count as far)."""
    zf = np.where(z > 0, z, 1e3)
    edge = np.zeros(z.shape, dtype=bool)
    dx = np.abs(np.diff(zf, axis=1)) > jump_m
    dy = np.abs(np.diff(zf, axis=0)) > jump_m
    edge[:, 1:] |= dx
    edge[:, :-1] |= dx
    edge[1:, :] |= dy
    edge[:-1, :] |= dy
    return edge


def occlusion_shadow(z: np.ndarray, fx: float, baseline_m: float) -> np.ndarray:
    """Pixels the second (right) imager cannot see: a nearer surface to the right covers them.

    With the depth origin at the left imager, a point at column u and depth z appears in the right
    image at u - fx*B/z; it is hidden when any pixel further right maps at or left of it. So the
    band lies on the left of near objects, fx B (1/z_near - 1/z_far) px wide.
    """
    u = np.arange(z.shape[1], dtype=np.float32)[None, :]
    right = np.where(z > 0, u - fx * baseline_m / np.where(z > 0, z, 1.0), np.inf).astype(np.float32)
    suffix_min = np.minimum.accumulate(right[:, ::-1], axis=1)[:, ::-1]
    shadow = np.zeros(z.shape, dtype=bool)
    shadow[:, :-1] = suffix_min[:, 1:] < right[:, :-1] - 0.5
    return shadow & (z > 0)


def shift_image(z: np.ndarray, dx: int, dy: int) -> np.ndarray:
    """out[v, u] = z[v - dy, u - dx], zero where that leaves the image (integer shift)."""
    H, W = z.shape
    out = np.zeros_like(z)
    if abs(dx) >= W or abs(dy) >= H:
        return out
    out[max(dy, 0):H + min(dy, 0), max(dx, 0):W + min(dx, 0)] = z[max(-dy, 0):H + min(-dy, 0), max(-dx, 0):W + min(-dx, 0)]
    return out


def _register(z: np.ndarray, du: float, dv: float, jump_m: float) -> np.ndarray:
    """Depth as registered with an offset: out[v, u] = z at (u + du, v + dv), bilinear where the
    four source pixels are valid and within ``jump_m`` of each other, else the nearest one."""
    ix, iy = int(np.floor(du)), int(np.floor(dv))
    fx, fy = np.float32(du - ix), np.float32(dv - iy)
    # out[v, u] reads z[v + iy + j, u + ix + i]: shift_image by (-(ix + i), -(iy + j))
    z00, z10 = shift_image(z, -ix, -iy), shift_image(z, -ix - 1, -iy)
    z01, z11 = shift_image(z, -ix, -iy - 1), shift_image(z, -ix - 1, -iy - 1)
    lo = np.minimum(np.minimum(z00, z10), np.minimum(z01, z11))
    hi = np.maximum(np.maximum(z00, z10), np.maximum(z01, z11))
    bilinear = ((1 - fx) * (1 - fy) * z00 + fx * (1 - fy) * z10 + (1 - fx) * fy * z01 + fx * fy * z11)
    smooth = (lo > 0) & (hi - lo < jump_m)
    nearest = (z00, z10, z01, z11)[(1 if fx >= 0.5 else 0) + (2 if fy >= 0.5 else 0)]
    return np.where(smooth, bilinear, nearest).astype(np.float32)


def _flying_depths(z_true: np.ndarray, idx: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Mixed depths (len(idx),) at flat pixel indices ``idx``: the disparity w d_near + (1 - w) d_far
    of the nearest and farthest valid 3x3 neighbours, w ~ U(0, 1) (the window straddles both)."""
    H, W = z_true.shape
    r, c = np.divmod(idx, W)
    rr = np.clip(r[:, None] + np.array([-1, -1, -1, 0, 0, 0, 1, 1, 1]), 0, H - 1)
    cc = np.clip(c[:, None] + np.array([-1, 0, 1, -1, 0, 1, -1, 0, 1]), 0, W - 1)
    nb = z_true[rr, cc]
    valid = nb > 0
    z_near = np.where(valid, nb, np.inf).min(axis=1)
    z_far = np.where(valid, nb, 0.0).max(axis=1)
    w = rng.random(len(idx), dtype=np.float32)
    mixed = 1.0 / (w / z_near + (1.0 - w) / np.maximum(z_far, 1e-6))
    own = z_true.reshape(-1)[idx]
    return np.where(np.isfinite(z_near) & (z_far > z_near), mixed, own).astype(np.float32)


@dataclass(frozen=True)
class StereoGeometry:
    """What the realistic model derives from the noise-free depth alone, the same for every frame
    from one pose: in_range (H, W) bool, depth_min_m <= z <= depth_max_m; edge (n,) flat indices
    of the valid depth-edge pixels; shadow (H, W) bool, the occlusion band grown by
    shadow_margin_px on valid pixels (None without the occlusion shadow)."""

    in_range: np.ndarray
    edge: np.ndarray
    shadow: np.ndarray | None


def stereo_geometry(depth_true_m: np.ndarray, config: SimConfig, fx: float) -> StereoGeometry:
    """:class:`StereoGeometry` of a noise-free z-depth (H, W) [m] with colour focal length ``fx`` [px]."""
    z_true = depth_true_m.astype(np.float32, copy=False)
    in_range = (z_true >= config.depth_min_m) & (z_true <= config.depth_max_m)
    edge = np.flatnonzero(depth_edges(z_true, config.edge_jump_m).reshape(-1) & (z_true.reshape(-1) > 0))
    grown = None
    if config.occlusion_shadow:
        shadow = occlusion_shadow(z_true, fx, config.depth_baseline_m)
        grown = shadow.copy()
        for j in range(1, int(round(config.shadow_margin_px * fx / config.depth_focal_px)) + 1):
            grown[:, :-j] |= shadow[:, j:]  # pixel u is in the band when u + j is: the far (left) side
        grown &= z_true > 0
    return StereoGeometry(in_range=in_range, edge=edge, shadow=grown)


def realistic_depth(depth_true_m: np.ndarray, part: np.ndarray, dirs_C: np.ndarray, leaf_normal_C: np.ndarray,
                    scene, state: SensorState, config: SimConfig, fx: float,
                    rng: np.random.Generator, geometry: StereoGeometry | None = None) -> np.ndarray:
    """Noisy uint16 depth (H, W) in ``config.depth_scale_m`` units (0 = no data), registered to the
    colour image with the scene's offset. ``depth_true_m`` (H, W) noise-free z [m], ``part`` labels,
    ``dirs_C`` (H*W, 3) rays with unit z, ``leaf_normal_C`` (3,) the seen face's normal in C,
    ``scene`` the SimScene (its dropout / edge-hole rates), ``fx`` the colour focal length [px];
    ``geometry``: :func:`stereo_geometry` of ``depth_true_m`` when the caller draws several frames
    from one view (computed here when None; the frame is the same either way)."""
    z_true = depth_true_m.astype(np.float32)
    shape = z_true.shape
    if geometry is None:
        geometry = stereo_geometry(z_true, config, fx)
    keep = geometry.in_range.copy()
    keep_flat = keep.reshape(-1)
    colour_per_depth_px = fx / config.depth_focal_px
    z = z_true.copy()
    zf = z.reshape(-1)
    # depth edges: holes at the scene's rate, then mixed depths on a share of the rest
    edge = geometry.edge
    if len(edge):
        r = rng.random(len(edge), dtype=np.float32)
        holed = r < scene.edge_hole_rate
        keep_flat[edge[holed]] = False
        fly = edge[~holed & (rng.random(len(edge), dtype=np.float32) < state.flying_pixel_rate)]
        zf[fly] = _flying_depths(z_true, fly, rng)
    if config.depth_noise:
        fB = np.float32(config.depth_focal_px * config.depth_baseline_m)
        rest = config.depth_subpixel ** 2 - config.ripple_disparity_px ** 2
        k = max(1, int(round(config.stereo_window_px * colour_per_depth_px)))
        corr = cv2.blur(rng.standard_normal(shape, dtype=np.float32), (k, k), borderType=cv2.BORDER_REFLECT) * np.float32(k)
        white = rng.standard_normal(shape, dtype=np.float32)
        ripple = smooth_field(shape, config.ripple_period_px * colour_per_depth_px, rng)
        disparity_err = (np.float32(np.sqrt(config.stereo_correlated_frac * rest)) * corr
                         + np.float32(np.sqrt((1.0 - config.stereo_correlated_frac) * rest)) * white
                         + np.float32(config.ripple_disparity_px) * ripple)
        # d' = d + e with d = f B / z  =>  z' = z / (1 + z e / (f B))
        z = z / np.maximum(1.0 + z * disparity_err / fB, np.float32(1e-3))
    z = z * np.float32(1.0 + state.depth_scale_error)
    if scene.dropout_rate > 0:
        keep &= rng.random(shape, dtype=np.float32) >= scene.dropout_rate
    metal = (part >= min(HANDLE_PARTS)) & (part <= max(HANDLE_PARTS))
    if state.chrome:
        threshold = NormalDist().inv_cdf(min(max(state.chrome_hole_rate, 1e-6), 1 - 1e-6))
        rows, cols = np.flatnonzero(metal.any(axis=1)), np.flatnonzero(metal.any(axis=0))
        if len(rows):  # the blob field over the handle's bounding box only
            r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
            blobs = smooth_field((r1 - r0, c1 - c0), config.chrome_blob_px * config.image_width / 1280.0, rng)
            keep[r0:r1, c0:c1] &= ~(metal[r0:r1, c0:c1] & (blobs < threshold))
    elif scene.metal_dropout_rate > 0:
        sel = np.flatnonzero(metal)
        keep_flat[sel[rng.random(len(sel), dtype=np.float32) < scene.metal_dropout_rate]] = False
    if state.glossy_leaf:
        leaf = np.flatnonzero(part.reshape(-1) == Part.LEAF)
        d = dirs_C[leaf]
        cos = np.abs(d @ leaf_normal_C.astype(np.float32)) / np.linalg.norm(d, axis=1)
        near = cos > np.cos(1.6 * state.glossy_spot_rad)  # the spot's outline wobbles by up to 60 %
        if np.any(near):
            spot = leaf[near]
            r, c = np.divmod(spot, shape[1])
            r0, c0 = r.min(), c.min()
            wobble = 1.0 + 0.3 * smooth_field((r.max() + 1 - r0, c.max() + 1 - c0), 24.0 * colour_per_depth_px, rng)
            limit = np.cos(state.glossy_spot_rad * np.clip(wobble[r - r0, c - c0], 0.2, 1.6))
            keep_flat[spot[cos[near] > limit]] = False
    if geometry.shadow is not None:
        keep &= ~geometry.shadow
    keep &= z > 0
    z = np.where(keep, z, np.float32(0.0))
    du, dv = state.registration_offset_px
    if du or dv:
        z = _register(z, du, dv, config.edge_jump_m)
    units = np.rint(z * np.float32(1.0 / config.depth_scale_m))
    return np.clip(units, 0, 65535).astype(np.uint16)


def realistic_color(color: np.ndarray, state: SensorState, config: SimConfig, rng: np.random.Generator) -> np.ndarray:
    """Colour (H, W, 3) uint8 with the scene's exposure gain (clipped) and, with
    ``motion_blur_prob``, a linear motion blur of random direction and length."""
    out = np.clip(color.astype(np.float32) * np.float32(state.exposure_gain), 0, 255).astype(np.uint8)
    blur = rng.random() < config.motion_blur_prob
    length = float(rng.uniform(*config.motion_blur_px)) * config.image_width / 1280.0
    angle = float(rng.uniform(0.0, np.pi))
    if blur and length >= 2.0:
        size = int(np.ceil(length)) | 1
        kernel = np.zeros((size, size), np.float32)
        c = size // 2
        dx, dy = 0.5 * (length - 1) * np.cos(angle), 0.5 * (length - 1) * np.sin(angle)
        cv2.line(kernel, (int(round(c - dx)), int(round(c - dy))), (int(round(c + dx)), int(round(c + dy))), 1.0, 1)
        out = cv2.filter2D(out, -1, kernel / kernel.sum())
    return out
