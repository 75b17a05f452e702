"""Small analytic RGB-D scenes for perception tests: a door leaf in a wall and a handle, ray cast
exactly in numpy (plane, finite cylinders with caps, spheres), seen by a pinhole camera.

Independent of pipeline.sim on purpose: the tests check perception against geometry written
separately from the simulator.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from pipeline.geometry.se3 import invert, make_transform, rot_x, rot_y, transform_points
from pipeline.io.capture import Capture, capture_from_arrays
from pipeline.io.door_spec import DoorSpec, HandleSpec, make_X_DH

W_IMG, H_IMG = 640, 360
FX = FY = 455.0  # D435i-like field of view at half resolution


def intrinsics_K(width: int = W_IMG, height: int = H_IMG, f: float = FX) -> np.ndarray:
    return np.array([[f, 0.0, width / 2.0 - 0.5], [0.0, f, height / 2.0 - 0.5], [0.0, 0.0, 1.0]])


def _ray_plane(o, d, p0, n):
    denom = d @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((p0 - o) @ n) / denom
    t[~np.isfinite(t) | (t <= 0)] = np.inf
    return t


def _ray_cylinder(o, d, c, axis, radius, length):
    """Finite capped cylinder from c along unit axis over [0, length]."""
    oc = o - c
    d_perp = d - np.outer(d @ axis, axis)
    oc_perp = oc - (oc @ axis) * axis
    a = np.einsum("ij,ij->i", d_perp, d_perp)
    b = 2.0 * d_perp @ oc_perp
    cc = oc_perp @ oc_perp - radius**2
    disc = b * b - 4 * a * cc
    t = np.full(len(d), np.inf)
    ok = (disc >= 0) & (a > 1e-12)
    sq = np.sqrt(np.where(ok, disc, 0.0))
    for sign in (-1.0, 1.0):
        ts = np.where(ok, (-b + sign * sq) / (2 * np.where(ok, a, 1.0)), np.inf)
        s = (oc @ axis) + ts * (d @ axis)
        hit = ok & (ts > 0) & (s >= 0) & (s <= length)
        t = np.where(hit & (ts < t), ts, t)
    for cap_s in (0.0, length):
        p0 = c + cap_s * axis
        tc = _ray_plane(o, d, p0, axis)
        q = o + tc[:, None] * d - p0
        inside = np.einsum("ij,ij->i", q, q) <= radius**2
        tc[~inside] = np.inf
        t = np.minimum(t, tc)
    return t


def _ray_sphere(o, d, c, radius):
    oc = o - c
    b = 2.0 * d @ oc
    cc = oc @ oc - radius**2
    disc = b * b - 4 * cc
    ok = disc >= 0
    t = np.where(ok, (-b - np.sqrt(np.where(ok, disc, 0))) / 2.0, np.inf)
    t[t <= 0] = np.inf
    return t


@dataclass(frozen=True)
class Scene:
    capture: Capture
    door: DoorSpec          # the true door
    face: str
    p_WH: np.ndarray        # true grasp point
    X_WH: np.ndarray


def make_door(handle_type: str = "lever", face: str = "+y", width: float = 0.9, thickness: float = 0.04,
              length: float = 0.13, radius: float = 0.01, standoff: float = 0.06, knob_radius: float = 0.03,
              height: float = 1.0, latch_offset: float = 0.07, X_WD: np.ndarray | None = None) -> DoorSpec:
    r = knob_radius if handle_type == "knob" else radius
    X_DH = make_X_DH(width=width, thickness=thickness, face=face, handle_type=handle_type, height=height,
                     latch_offset=latch_offset, standoff=standoff, length=length if handle_type != "knob" else 0.0)
    dims = {"radius": r, "standoff": standoff}
    if handle_type != "knob":
        dims["length"] = length
    handle = HandleSpec(face=face, type=handle_type, X_DH=X_DH, **dims)
    X_WD = np.eye(4) if X_WD is None else X_WD
    return DoorSpec(name="test", width=width, height=2.1, thickness=thickness, swing="ccw", X_WD=X_WD,
                    handles=(handle,))


def camera_looking_at(p_W: np.ndarray, n_W: np.ndarray, distance: float, yaw: float = 0.0,
                      pitch: float = 0.0) -> np.ndarray:
    """X_WC of a camera ``distance`` from p_W along n_W (turned by yaw/pitch), optical axis on p_W."""
    n_W = n_W / np.linalg.norm(n_W)
    up = np.array([0.0, 0.0, 1.0])
    side = np.cross(up, n_W)
    side /= np.linalg.norm(side)
    direction = (np.cos(pitch) * (np.cos(yaw) * n_W + np.sin(yaw) * side) + np.sin(pitch) * up)
    eye = p_W + distance * direction
    z = (p_W - eye) / distance
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_transform(np.column_stack([x, y, z]), eye)


def render_depth(door: DoorSpec, X_WC: np.ndarray, K: np.ndarray, width: int = W_IMG, height: int = H_IMG,
                 handle_present: bool = True) -> np.ndarray:
    """Exact z-depth (H, W) [m] of leaf + wall plane + handle; 0 where nothing is hit."""
    v, u = np.mgrid[0:height, 0:width].astype(float)
    rays_C = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1).reshape(-1, 3)
    X_DC = invert(door.X_WD) @ X_WC
    o = X_DC[:3, 3]
    d = rays_C @ X_DC[:3, :3].T
    norm = np.linalg.norm(d, axis=1)
    d = d / norm[:, None]
    h = door.handles[0]
    sign = 1.0 if h.face == "+y" else -1.0
    n = np.array([0.0, sign, 0.0])
    # Leaf surface at y = sign*t/2; the wall 2 cm behind it outside the leaf.
    t_leaf = _ray_plane(o, d, n * door.thickness / 2, n)
    hit = o + t_leaf[:, None] * d
    in_leaf = (hit[:, 0] >= 0) & (hit[:, 0] <= door.width) & (hit[:, 2] >= 0) & (hit[:, 2] <= door.height)
    t_wall = _ray_plane(o, d, n * (door.thickness / 2 - 0.02), n)
    t = np.where(in_leaf, t_leaf, t_wall)
    if handle_present:
        X_DH = h.X_DH
        p = X_DH[:3, 3]
        x_H, z_H = X_DH[:3, 0], X_DH[:3, 2]
        surface = p - z_H * h.standoff
        if h.type == "knob":
            t = np.minimum(t, _ray_sphere(o, d, p, h.radius))
            t = np.minimum(t, _ray_cylinder(o, d, surface, z_H, 0.4 * h.radius, h.standoff))
        else:
            start = p - x_H * h.length / 2
            t = np.minimum(t, _ray_cylinder(o, d, start, x_H, h.radius, h.length))
            legs = [start] if h.type == "lever" else [start, start + x_H * h.length]
            for leg in legs:
                t = np.minimum(t, _ray_cylinder(o, d, leg - z_H * h.standoff, z_H, h.radius, h.standoff))
    z = np.where(np.isfinite(t), t / norm, 0.0)
    return z.reshape(height, width)


def make_scene(handle_type: str = "lever", distance: float = 0.7, yaw: float = 0.2, pitch: float = -0.1,
               face: str = "+y", noise: bool = True, n_frames: int = 1, seed: int = 0,
               X_WD: np.ndarray | None = None, door: DoorSpec | None = None, with_pose: bool = True,
               dropout: float = 0.0) -> Scene:
    """Render (or reuse: scenes are cached by their arguments and must not be mutated) a scene."""
    if X_WD is None and door is None:
        return _cached_scene(handle_type, distance, yaw, pitch, face, noise, n_frames, seed, with_pose, dropout)
    return _make_scene(handle_type, distance, yaw, pitch, face, noise, n_frames, seed, X_WD, door, with_pose, dropout)


@functools.lru_cache(maxsize=64)
def _cached_scene(handle_type, distance, yaw, pitch, face, noise, n_frames, seed, with_pose, dropout) -> Scene:
    return _make_scene(handle_type, distance, yaw, pitch, face, noise, n_frames, seed, None, None, with_pose, dropout)


def _make_scene(handle_type, distance, yaw, pitch, face, noise, n_frames, seed, X_WD, door, with_pose,
                dropout) -> Scene:
    rng = np.random.default_rng(seed)
    if X_WD is None:
        X_WD = make_transform(rot_x(0.0), [1.0, 2.0, 0.0])
    door = door or make_door(handle_type, face=face, X_WD=X_WD)
    h = door.handles[0]
    X_WH = door.X_WD @ h.X_DH
    K = intrinsics_K()
    colors, depths, poses = [], [], []
    for i in range(n_frames):
        X_WC = camera_looking_at(X_WH[:3, 3], X_WH[:3, 2], distance + 0.01 * i, yaw + 0.02 * i, pitch)
        z = render_depth(door, X_WC, K)
        if noise:
            # D435i-like axial noise at full-resolution disparity, then 1 mm quantisation.
            sigma = z**2 * 0.08 / (674.0 * 0.05)
            z = np.where(z > 0, z + rng.normal(size=z.shape) * sigma, 0.0)
            if dropout > 0:
                z[rng.random(z.shape) < dropout] = 0.0
        depth = np.round(z / 0.001).astype(np.uint16)
        shade = (np.clip(1.5 - z, 0.0, 1.0) * 200 + rng.integers(0, 40, size=z.shape)).astype(np.uint8)
        colors.append(np.repeat(shade[..., None], 3, axis=-1))
        depths.append(depth)
        poses.append(X_WC)
    arrays = {"color": np.stack(colors), "depth": np.stack(depths), "depth_scale": 0.001, "K": K,
              "timestamp": np.arange(n_frames) * 0.1}
    if with_pose:
        arrays["X_WC"] = np.stack(poses)
    return Scene(capture_from_arrays(arrays), door, face, X_WH[:3, 3].copy(), X_WH)


def perturbed(door: DoorSpec, pos_m: float, rot_rad: float, seed: int) -> DoorSpec:
    """The door with its pose perturbed (a map is never exact)."""
    rng = np.random.default_rng(seed)
    dp = rng.normal(size=3)
    dp *= pos_m / np.linalg.norm(dp)
    R = rot_x(rng.uniform(-rot_rad, rot_rad)) @ rot_y(rng.uniform(-rot_rad, rot_rad))
    return door.with_pose(door.X_WD @ make_transform(R, dp))


def points_in_frame(scene: Scene, i: int = 0) -> np.ndarray:
    from pipeline.geometry.camera import deproject_depth

    pts, _ = deproject_depth(scene.capture.depth_m(i), scene.capture.intrinsics)
    return transform_points(scene.capture.camera_pose(i), pts)
