"""Ray-cast RGB-D rendering of a :class:`SimScene` with a D435i-like depth noise model
(``config.sensor``: "d435i-iid" here, "d435i-realistic" in sensor.py).

One Open3D ``RaycastingScene`` cast per frame: the scene mesh is moved into the camera frame C
(a few thousand vertices) so the per-pixel rays are a cached constant, and the hit distance along
a ray with unit z component is the z-depth directly.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import open3d as o3d

from pipeline.geometry.se3 import invert, transform_points
from pipeline.sim.config import HANDLE_PARTS, Part, SimConfig
from pipeline.sim.scene import SimScene
from pipeline.sim.sensor import (StereoGeometry, depth_edges, draw_sensor_state, occlusion_shadow, realistic_color,
                                 realistic_depth, stereo_geometry)

__all__ = ["RenderedFrame", "render_scene", "render_frame", "raycast", "apply_depth_noise", "apply_sensor_model",
           "sensor_geometry", "camera_rays", "box_from_mask"]


@dataclass(frozen=True)
class RenderedFrame:
    """One rendered frame. color (H, W, 3) uint8; depth (H, W) uint16 in depth_scale units;
    depth_true_m (H, W) float32 noise-free z-depth [m] (0 = no hit); part (H, W) uint8 labels;
    normal_C (H, W, 3) float32 unit normals in C facing the camera."""

    color: np.ndarray
    depth: np.ndarray
    depth_true_m: np.ndarray
    part: np.ndarray
    normal_C: np.ndarray


@lru_cache(maxsize=8)
def _rays(width: int, height: int, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Rays (H*W, 6) float32 from the origin of C: [0, 0, 0, (u-cx)/fx, (v-cy)/fy, 1] row-major."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    dirs = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1).reshape(-1, 3)
    rays = np.concatenate([np.zeros_like(dirs), dirs], axis=1).astype(np.float32)
    rays.setflags(write=False)
    return rays


@lru_cache(maxsize=8)
def _coarse_grid(width: int, height: int, step: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Coarse sample rows/cols (every ``step`` px plus the last), their flat pixel indices, and each
    pixel row's / column's cell index."""
    rows = np.unique(np.append(np.arange(0, height, step), height - 1))
    cols = np.unique(np.append(np.arange(0, width, step), width - 1))
    flat = (rows[:, None] * width + cols[None, :]).reshape(-1)
    cell_r = np.clip(np.searchsorted(rows, np.arange(height), side="right") - 1, 0, len(rows) - 2)
    cell_c = np.clip(np.searchsorted(cols, np.arange(width), side="right") - 1, 0, len(cols) - 2)
    return rows, cols, flat, cell_r, cell_c


def _cast(rc: o3d.t.geometry.RaycastingScene, rays: np.ndarray, threads: int) -> dict[str, np.ndarray]:
    hit = rc.cast_rays(o3d.core.Tensor(rays), nthreads=int(threads))
    return {k: hit[k].numpy() for k in ("t_hit", "primitive_ids", "primitive_uvs", "primitive_normals")}


def raycast(scene: SimScene, X_WC: np.ndarray, K: np.ndarray, width: int, height: int, threads: int = 0,
            normals: bool = True, coarse_step_px: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """Noise-free z-depth (H, W) float32 [m] (0 = miss), part labels (H, W) uint8, normals in C
    (H, W, 3) float32 facing the camera (None unless ``normals``), and the ray directions in C
    (H*W, 3) float32 with unit z (so a ray's hit distance is the z-depth).

    ``coarse_step_px`` > 1 casts every step-th pixel first; a cell whose four corner rays hit the
    same planar rectangle (a box side) lies wholly on it (the rectangle is convex and nothing
    narrower than a cell floats in front of it), so its pixels are intersected with that plane in
    closed form; all other pixels are ray cast. The step is reduced so that the narrowest handle
    piece spans at least 1.5 steps at its farthest vertex (else every pixel is cast): the result
    equals a full cast (tests/pipeline/sim check it). 1 = cast every pixel.
    """
    X_CD = invert(X_WC) @ scene.door.X_WD
    mesh = scene.mesh
    verts_C = transform_points(X_CD, mesh.vertices_D).astype(np.float32)
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.core.Tensor(verts_C), o3d.core.Tensor(mesh.triangles.astype(np.uint32)))
    rays = _rays(width, height, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))
    dirs = rays[:, 3:]
    n_pix = width * height
    t_hit = np.full(n_pix, np.inf, dtype=np.float32)
    prim = np.zeros(n_pix, dtype=np.int64)
    normal_flat = np.zeros((n_pix, 3), dtype=np.float32) if normals else None
    uv_cast = None
    if coarse_step_px > 1 and mesh.small_vertices is not None and len(mesh.small_vertices):
        z_small = verts_C[mesh.small_vertices, 2]
        z_small = z_small[z_small > 1e-3]
        if len(z_small):
            feature_px = float(K[0, 0]) * mesh.min_feature_m / float(z_small.max())
            coarse_step_px = min(int(coarse_step_px), int(feature_px / 1.5))
    if coarse_step_px > 1 and min(width, height) > 2 * coarse_step_px:
        rows, cols, flat, cell_r, cell_c = _coarse_grid(width, height, int(coarse_step_px))
        coarse = _cast(rc, rays[flat], threads)
        c_valid = np.isfinite(coarse["t_hit"])
        c_prim = np.where(c_valid, coarse["primitive_ids"], 0).astype(np.int64)
        plane_id = np.where(c_valid, mesh.triangle_plane[c_prim], -2).reshape(len(rows), len(cols))  # -2 = miss
        corner = plane_id[:-1, :-1]
        uniform = ((corner == plane_id[1:, :-1]) & (corner == plane_id[:-1, 1:]) & (corner == plane_id[1:, 1:])
                   & (corner != -1))
        cell_plane = np.where(uniform, corner, -1)  # -1: cast; -2: miss; >= 0: planar face id
        # closed-form intersection with each planar face n . p + d = 0 (in C): along the ray of
        # pixel (u, v), 1/z = A u + B v + C with per-plane A, B, C
        tri_of_plane = np.zeros(int(mesh.triangle_plane.max()) + 1, dtype=np.int64)
        planar = np.flatnonzero(mesh.triangle_plane >= 0)
        tri_of_plane[mesh.triangle_plane[planar]] = planar
        tv = verts_C[mesh.triangles[tri_of_plane]].astype(np.float64)  # (P, 3, 3)
        n_plane = np.cross(tv[:, 1] - tv[:, 0], tv[:, 2] - tv[:, 0])
        n_plane /= np.maximum(np.linalg.norm(n_plane, axis=1, keepdims=True), 1e-12)
        d_plane = -np.einsum("ij,ij->i", n_plane, tv[:, 0])
        d_safe = np.where(np.abs(d_plane) > 1e-12, d_plane, 1e-12)
        fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
        coef = np.stack([-n_plane[:, 0] / (fx * d_safe), -n_plane[:, 1] / (fy * d_safe),
                         -(n_plane[:, 2] - n_plane[:, 0] * cx / fx - n_plane[:, 1] * cy / fy) / d_safe], axis=1)
        cp = np.maximum(cell_plane, 0)
        # expand cell values to pixels: each cell covers its rows/cols up to the next coarse sample
        reps_r = np.bincount(cell_r, minlength=len(rows) - 1)
        reps_c = np.bincount(cell_c, minlength=len(cols) - 1)

        def expand(cell_values: np.ndarray) -> np.ndarray:
            return np.repeat(np.repeat(cell_values, reps_r, axis=0), reps_c, axis=1)

        pixel_plane = expand(cell_plane.astype(np.int32)).reshape(-1)
        A, B, C = (expand(coef[:, k].astype(np.float32)[cp]) for k in range(3))
        u = np.arange(width, dtype=np.float32)[None, :]
        v = np.arange(height, dtype=np.float32)[:, None]
        filled = pixel_plane >= 0
        with np.errstate(divide="ignore", invalid="ignore"):
            t_hit = (np.float32(1.0) / (A * u + B * v + C)).reshape(-1)
        t_hit[~filled] = np.inf
        prim = expand(tri_of_plane[cp].astype(np.int32)).reshape(-1)
        if normals:
            normal_flat = expand(n_plane.astype(np.float32)[cp].reshape(cp.shape + (3,))).reshape(-1, 3).copy()
        cast_idx = np.flatnonzero(pixel_plane == -1)
    else:
        cast_idx = np.arange(n_pix)
    if len(cast_idx):
        hit = _cast(rc, rays[cast_idx] if len(cast_idx) < n_pix else rays, threads)
        t_hit[cast_idx] = hit["t_hit"]
        prim[cast_idx] = hit["primitive_ids"]
        if normals:
            normal_flat[cast_idx] = hit["primitive_normals"]
            uv_cast = hit["primitive_uvs"]
    valid = np.isfinite(t_hit)
    prim = np.where(valid, prim, 0)
    part = np.where(valid, mesh.triangle_part[prim], np.uint8(Part.NONE)).astype(np.uint8)
    depth = np.where(valid, t_hit, np.float32(0.0)).astype(np.float32).reshape(height, width)
    n = None
    if normals:
        n = normal_flat
        if len(cast_idx):
            cast_valid = valid[cast_idx]
            curved_sel = np.flatnonzero(cast_valid & mesh.triangle_smooth[prim[cast_idx]])
            if len(curved_sel):
                # barycentric blend of the vertex normals (uv weigh vertices 1 and 2)
                curved = cast_idx[curved_sel]
                uv = uv_cast[curved_sel]
                tri = mesh.triangles[prim[curved]]
                nD = mesh.normals_D
                blend = ((1.0 - uv[:, 0] - uv[:, 1])[:, None] * nD[tri[:, 0]] + uv[:, :1] * nD[tri[:, 1]]
                         + uv[:, 1:] * nD[tri[:, 2]]) @ X_CD[:3, :3].T
                n[curved] = blend / np.maximum(np.linalg.norm(blend, axis=1, keepdims=True), 1e-9)
        facing = (n[:, 0] * dirs[:, 0] + n[:, 1] * dirs[:, 1] + n[:, 2]) > 0
        n[facing] *= -1.0
        n[~valid] = 0.0
        n = n.reshape(height, width, 3)
    return depth, part.reshape(height, width), n, dirs


def apply_depth_noise(depth_true_m: np.ndarray, part: np.ndarray, scene: SimScene, config: SimConfig,
                      fx: float, rng: np.random.Generator) -> np.ndarray:
    """Noisy uint16 depth (H, W) in ``config.depth_scale_m`` units, 0 = no data.

    Axial Gaussian with RMS z^2 * subpixel / (f_depth * baseline); i.i.d. dropout; extra dropout
    on metal handle pixels; holes next to depth edges and in the stereo occlusion shadow; range
    limits; quantisation to the uint16 step.
    """
    z = depth_true_m.astype(np.float32)
    keep = (z >= config.depth_min_m) & (z <= config.depth_max_m)
    if config.depth_noise:
        rms = (z * z) * np.float32(config.depth_subpixel / (config.depth_focal_px * config.depth_baseline_m))
        z = z + rng.standard_normal(z.shape, dtype=np.float32) * rms
    if scene.dropout_rate > 0:
        keep &= rng.random(z.shape, dtype=np.float32) >= scene.dropout_rate
    # the rarer dropouts draw only for the pixels they concern
    if scene.metal_dropout_rate > 0:
        metal = np.flatnonzero((part >= min(HANDLE_PARTS)) & (part <= max(HANDLE_PARTS)))
        keep.reshape(-1)[metal[rng.random(len(metal), dtype=np.float32) < scene.metal_dropout_rate]] = False
    if scene.edge_hole_rate > 0:
        edge = np.flatnonzero(depth_edges(depth_true_m, config.edge_jump_m))
        keep.reshape(-1)[edge[rng.random(len(edge), dtype=np.float32) < scene.edge_hole_rate]] = False
    if config.occlusion_shadow:
        keep &= ~occlusion_shadow(depth_true_m, fx, config.depth_baseline_m)
    keep &= z > 0
    units = np.rint(np.where(keep, z, np.float32(0.0)) * np.float32(1.0 / config.depth_scale_m))
    return np.clip(units, 0, 65535).astype(np.uint16)


def _texture(kind: str, p_D: np.ndarray, scale: float, phase: float) -> np.ndarray:
    """Multiplicative albedo pattern (N,) in about [0.6, 1.1] for hit points p_D (N, 3) in D."""
    x, y, z = p_D[:, 0], p_D[:, 1], p_D[:, 2]
    if kind == "wood":  # vertical grain: stripes in x, wavy along z
        g = np.sin((x + 0.004 * np.sin(z * 7.0 + phase) + 0.002 * np.sin(z * 31.0)) * (2 * np.pi / scale) + phase)
        return 0.88 + 0.12 * g * np.abs(g) + 0.03 * np.sin(z * 53.0 + 3 * phase)
    if kind == "mottled":
        return 0.95 + 0.03 * np.sin(x * 3.1 + phase) * np.sin(z * 2.3 + 2 * phase) + 0.02 * np.sin(x * 17 + z * 13)
    if kind == "planks":
        plank = np.floor(y / (0.4 * scale + 0.08) + phase)
        return 0.85 + 0.1 * np.sin(plank * 12.9898) + 0.05 * np.sin(x * 40.0 + plank)
    if kind == "tiles":
        tile = (np.floor(x / scale) + np.floor(y / scale)) % 2
        grout = (np.abs(((x / scale) % 1) - 0.5) > 0.48) | (np.abs(((y / scale) % 1) - 0.5) > 0.48)
        return np.where(grout, 0.6, 0.92 + 0.08 * tile)
    if kind == "stripes":
        return 0.75 + 0.25 * (np.sin((x + z) * (2 * np.pi / max(scale, 0.03)) + phase) > 0)
    return np.ones(len(p_D))


def _clean_color(scene: SimScene, config: SimConfig, depth_true_m: np.ndarray, part: np.ndarray,
                 normal_C: np.ndarray | None, dirs_C: np.ndarray, X_WC: np.ndarray) -> np.ndarray:
    """The noise-free image. "full": textured albedo, Lambertian + Blinn-Phong (metals) shading,
    as float32 (H*W, 3) in [0, 255+]; "flat": per-part albedo only (fast; for geometry-only
    evaluation) as uint8 (H, W, 3). :func:`_add_color_noise` adds the sensor's noise."""
    mat = scene.materials
    if config.render_color == "flat" or normal_C is None:
        lut = np.vstack([np.round(mat.albedo * 255)]).astype(np.uint8)
        lut[Part.NONE] = np.round(mat.background_rgb * 255).astype(np.uint8)
        return lut[part]
    flat_part = part.reshape(-1)
    albedo = mat.albedo.astype(np.float32)[flat_part]  # (N, 3), whole image: gathers cost more than misses
    p_C = dirs_C * depth_true_m.reshape(-1)[:, None]
    if config.textures:
        X_DC = (invert(scene.door.X_WD) @ X_WC).astype(np.float32)
        pattern = np.ones(len(flat_part), dtype=np.float32)
        for k, kind in enumerate(mat.texture):
            if kind == "plain":
                continue
            sel = np.flatnonzero(flat_part == k)
            if len(sel):
                q = p_C[sel]
                # explicit 3x3 products: numpy's (N, 3) @ (3, 3) takes a slow path here
                p_D = np.stack([q[:, 0] * X_DC[i, 0] + q[:, 1] * X_DC[i, 1] + q[:, 2] * X_DC[i, 2] + X_DC[i, 3]
                                for i in range(3)], axis=1)
                pattern[sel] = _texture(kind, p_D, float(mat.texture_scale[k]), float(mat.texture_phase[k]))
        albedo *= pattern[:, None]
    n = normal_C.reshape(-1, 3)
    light = mat.light_dir_C.astype(np.float32)
    shade = np.float32(mat.ambient) + np.float32(mat.diffuse) * np.clip(n @ light, 0.0, None)
    rgb = albedo * (shade * np.float32(255.0))[:, None]
    metal = np.flatnonzero(mat.metallic[flat_part])
    if len(metal):
        view = -p_C[metal] / np.linalg.norm(p_C[metal], axis=1, keepdims=True)
        half = view + light
        half /= np.linalg.norm(half, axis=1, keepdims=True)
        spec = mat.specular * np.clip(np.einsum("ij,ij->i", n[metal], half), 0, 1) ** mat.shininess
        rgb[metal] += (255.0 * spec[:, None]).astype(np.float32)
    miss = flat_part == Part.NONE
    rgb[miss] = (mat.background_rgb * 255).astype(np.float32)
    return rgb


def _add_color_noise(scene: SimScene, clean: np.ndarray, shape: tuple[int, int],
                     rng: np.random.Generator) -> np.ndarray:
    """RGB (H, W, 3) uint8 of image size ``shape`` from :func:`_clean_color`'s image (which is not
    modified, so one clean image serves every frame from one pose)."""
    if clean.dtype == np.uint8:  # "flat": no sensor noise
        return clean
    H, W = shape
    rgb = clean
    if scene.color_noise_std > 0:  # luminance noise: one draw per pixel, shared by the channels
        rgb = rgb + (rng.standard_normal(len(rgb), dtype=np.float32) * np.float32(scene.color_noise_std))[:, None]
    else:
        rgb = rgb.copy()
    np.minimum(rgb, np.float32(255), out=rgb)  # np.clip, in place (its wrapper copies twice)
    np.maximum(rgb, np.float32(0), out=rgb)
    return rgb.astype(np.uint8).reshape(H, W, 3)


def render_frame(scene: SimScene, X_WC: np.ndarray, config: SimConfig, rng: np.random.Generator) -> RenderedFrame:
    """Render one frame from camera pose X_WC (4, 4) at ``config``'s image size."""
    return _noisy_frame(scene, X_WC, config, _clean_view(scene, X_WC, config), rng)


def render_scene(scene: SimScene, X_WC: np.ndarray, config: SimConfig, rng: np.random.Generator) -> list[RenderedFrame]:
    """Render frames for camera poses X_WC (l, 4, 4) or (4, 4). Frames from one pose (a camera
    held still) share one ray cast and shading; only the sensor's noise is drawn anew, in the
    same order as frame by frame, so the frames are those :func:`render_frame` gives."""
    X_WC = np.asarray(X_WC, dtype=float)
    if X_WC.ndim == 2:
        X_WC = X_WC[None]
    frames, view, last, geometry = [], None, None, None
    for X in X_WC:
        if last is None or not np.array_equal(X, last):
            view, last = _clean_view(scene, X, config), X
            geometry = sensor_geometry(view.depth_true_m, config)
        frames.append(_noisy_frame(scene, X, config, view, rng, geometry))
    return frames


@dataclass(frozen=True)
class _CleanView:
    """What a pose sees before the sensor's noise: the ray cast's outputs and the clean image."""

    depth_true_m: np.ndarray
    part: np.ndarray
    normal_C: np.ndarray | None
    dirs_C: np.ndarray
    clean_color: np.ndarray


def _clean_view(scene: SimScene, X_WC: np.ndarray, config: SimConfig) -> _CleanView:
    depth_true, part, normal_C, dirs = raycast(scene, X_WC, config.K, config.image_width, config.image_height,
                                               config.raycast_threads, normals=config.render_color == "full",
                                               coarse_step_px=config.raycast_coarse_step_px)
    clean = _clean_color(scene, config, depth_true, part, normal_C, dirs, X_WC)
    return _CleanView(depth_true, part, normal_C, dirs, clean)


def _noisy_frame(scene: SimScene, X_WC: np.ndarray, config: SimConfig, view: _CleanView,
                 rng: np.random.Generator, geometry: StereoGeometry | None = None) -> RenderedFrame:
    depth, color = apply_sensor_model(scene, X_WC, config, view.depth_true_m, view.part, view.dirs_C,
                                      view.clean_color, rng, geometry)
    return RenderedFrame(color=color, depth=depth, depth_true_m=view.depth_true_m, part=view.part,
                         normal_C=view.normal_C)


def sensor_geometry(depth_true_m: np.ndarray, config: SimConfig) -> StereoGeometry | None:
    """What the sensor model derives from a view's noise-free depth alone (the same for every frame
    from that pose): pass it to :func:`apply_sensor_model`; None for models that need nothing."""
    if config.sensor != "d435i-realistic":
        return None
    return stereo_geometry(depth_true_m, config, float(config.K[0, 0]))


def camera_rays(width: int, height: int, K: np.ndarray) -> np.ndarray:
    """Ray directions (H*W, 3) float32 in C with unit z, row-major (read-only, cached)."""
    return _rays(width, height, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))[:, 3:]


def apply_sensor_model(scene: SimScene, X_WC: np.ndarray, config: SimConfig, depth_true_m: np.ndarray,
                       part: np.ndarray, dirs_C: np.ndarray, clean_color: np.ndarray,
                       rng: np.random.Generator,
                       geometry: StereoGeometry | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The sensor's depth (H, W) uint16 and colour (H, W, 3) uint8 from a noise-free view, whoever
    rendered it (this ray caster or MuJoCo's rasteriser, pipeline.physics.render): z-depth
    ``depth_true_m`` (H, W) [m] (0 = no hit), ``part`` labels (H, W), rays ``dirs_C`` (H*W, 3) with
    unit z, ``clean_color`` as :func:`_clean_color` gives it (float32 (H*W, 3) in [0, 255+], or
    uint8 (H, W, 3) for "flat"). ``config.sensor`` picks the model; the per-scene rates and draws
    come from ``scene``; ``geometry``: :func:`sensor_geometry` of the view, computed once for the
    frames of one pose (None: here)."""
    fx = float(config.K[0, 0])
    if config.sensor == "d435i-realistic":
        state = scene.sensor if scene.sensor is not None else draw_sensor_state(rng, config)
        leaf_normal_C = (invert(X_WC) @ scene.door.X_WD)[:3, :3] @ scene.seen_handle.normal_D
        depth = realistic_depth(depth_true_m, part, dirs_C, leaf_normal_C, scene, state, config, fx, rng, geometry)
        color = realistic_color(_add_color_noise(scene, clean_color, part.shape, rng), state, config, rng)
    else:
        depth = apply_depth_noise(depth_true_m, part, scene, config, fx, rng)
        color = _add_color_noise(scene, clean_color, part.shape, rng)
    if config.blurry_frame_prob > 0 and rng.random() < config.blurry_frame_prob:
        import cv2

        length = int(rng.integers(9, 25))
        kernel = np.zeros((length, length), np.float32)
        kernel[length // 2, :] = 1.0 / length
        color = cv2.filter2D(color, -1, kernel)
    return depth, color


def box_from_mask(mask: np.ndarray) -> np.ndarray:
    """Tight box (4,) [x0, y0, x1, y1] of a (H, W) bool mask, exclusive max edges (pixel i spans
    [i, i+1]); NaN (4,) if the mask is empty."""
    cols = np.flatnonzero(mask.any(axis=0))
    rows = np.flatnonzero(mask.any(axis=1))
    if len(cols) == 0:
        return np.full(4, np.nan)
    return np.array([cols[0], rows[0], cols[-1] + 1, rows[-1] + 1], dtype=float)
