"""Perception inside the loop, as in the paper: look at the handle with the eye-in-hand camera,
capture a few RGB-D frames, estimate the handle (``detect_handle``) and replan when the estimate,
or the door as seen through it, moves more than ξ from the plan's (``needs_replan``, then
``replan_for_door``; pipeline.execution.trial).

Frames come from the camera's *true* pose in the physics world (its mount error included), by
one of two renderers (``TrialConfig.renderer``): ``"mujoco"`` (:func:`render_capture_mujoco`)
rasterises the physics world itself as it is at that instant (the robot's own base, arm and
gripper where they are, the door in its true state; pipeline.physics.render); ``"raycast"``
(:func:`render_capture`) ray casts a scene built from the true door spec with the door closed,
without the robot (``pipeline.sim.render``). Either way the sensor model of ``config.sim.sensor``
is applied to the noise-free images with the per-scene draws of that scene (so both renderers see
the same sensor on the same door). The estimate is computed with
the camera pose the robot *believes* (localised base, encoder joints, nominal kinematics and
mount), so every error the robot does not know about enters the estimate as it would on a robot.
"""

from __future__ import annotations

import threading
import weakref
from dataclasses import dataclass, field, replace

import numpy as np

from pipeline.geometry.se3 import invert, make_transform
from pipeline.io.capture import Capture, capture_from_arrays
from pipeline.io.door_spec import DoorSpec
from pipeline.perception.config import DetectConfig
from pipeline.perception.detect import detect_handle
from pipeline.perception.estimate import HandleEstimate
from pipeline.perception.plane.leaf_edge import LeafEdgeConfig
from pipeline.planning.world import CollisionChecker
from pipeline.robot.kinematics import IKConfig, solve_ik
from pipeline.robot.model import RobotModel
from pipeline.sim.config import SimConfig
from pipeline.sim.render import apply_sensor_model, camera_rays, render_scene, sensor_geometry
from pipeline.sim.scene import SimScene

__all__ = ["PerceptionConfig", "look_configuration", "camera_facing_handle", "render_capture", "render_capture_mujoco",
           "world_camera", "estimate_handle"]


@dataclass(frozen=True)
class PerceptionConfig:
    """look_distances_m: camera-to-handle distances tried for the look pose [m], in order;
    look_heights_m: camera heights above the handle tried with each [m]; joint_margin_rad: a look
    pose keeps this far from every joint limit [rad]; n_frames: frames per capture;
    frame_rate_hz [Hz]; latency_s: time the robot holds still while the estimate is computed [s];
    settle_s: time to let the arm settle before capturing [s]; xi_m: the replanning threshold
    ξ [m] under se3_distance (w = 0.1 m/rad); refine: a second look from the pre-grasp pose,
    backed off by refine_backoff_m along the approach [m], whose position correction (at most
    refine_max_correction_m [m]) moves the grasp: from there the arm is in nearly the grasp's
    configuration, so its kinematic error and the camera's largely cancel; a larger one is taken
    (by a replan) only when a second capture from there repeats it within refine_agreement_m [m];
    leaf_from_depth: correct the map's handle offset on the leaf by the leaf's face plane and its
    latch edge as seen in the first look's depth (``leaf_edge``), by at most
    max_leaf_correction_m [m] (False: the door moved onto the seen handle, the map's offset kept);
    a latch edge further off the map than that, up to max_width_correction_m [m], is taken as the
    leaf's width being wrong (the map's hinge and handle kept; 0: refused as a misread edge);
    wide_prior_uncertainty_m: when the first look finds no handle in the map's box, the same frames
    are searched again with the map's handle this uncertain [m] (a map whose handle height is
    grossly off; 0: no second search), and what it finds more than off_leaf_tolerance_m [m]
    beyond the map's leaf along it is refused;
    sim: the renderers' sensor and image settings (the RealSense-faithful "d435i-realistic"
    sensor by default); detect: estimator settings."""

    look_distances_m: tuple[float, ...] = (0.55, 0.65, 0.45)
    look_heights_m: tuple[float, ...] = (0.10, 0.0, 0.20)
    joint_margin_rad: float = 0.15
    n_frames: int = 3
    frame_rate_hz: float = 30.0
    latency_s: float = 0.3
    settle_s: float = 0.3
    xi_m: float = 0.005
    refine: bool = True
    refine_backoff_m: float = 0.10
    refine_max_correction_m: float = 0.03
    refine_agreement_m: float = 0.008
    leaf_from_depth: bool = True
    leaf_edge: LeafEdgeConfig = field(default_factory=LeafEdgeConfig)
    max_leaf_correction_m: float = 0.05
    max_width_correction_m: float = 0.15
    wide_prior_uncertainty_m: float = 0.15
    off_leaf_tolerance_m: float = 0.02
    sim: SimConfig = field(default_factory=lambda: SimConfig(sensor="d435i-realistic"))
    detect: DetectConfig = field(default_factory=DetectConfig)


def _look_at(p_camera_W: np.ndarray, p_target_W: np.ndarray) -> np.ndarray:
    """X_WC (4, 4) of an upright optical frame at ``p_camera_W`` looking at ``p_target_W``."""
    z = p_target_W - p_camera_W
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    return make_transform(np.column_stack([x, np.cross(z, x), z]), p_camera_W)


def camera_facing_handle(X_WH: np.ndarray, distance_m: float, height_m: float = 0.0) -> np.ndarray:
    """X_WC (4, 4) of an upright camera ``distance_m`` [m] out along the handle's face normal
    (its +z, made horizontal) and ``height_m`` [m] above the grasp point, looking at it."""
    n = np.asarray(X_WH, dtype=float)[:3, 2].copy()
    n[2] = 0.0
    n /= max(np.linalg.norm(n), 1e-9)
    p = np.asarray(X_WH, dtype=float)[:3, 3]
    return _look_at(p + distance_m * n + np.array([0.0, 0.0, height_m]), p.copy())


def look_configuration(robot: RobotModel, X_WH: np.ndarray, base_xytheta: np.ndarray, q_now: np.ndarray,
                       checker: CollisionChecker | None, config: PerceptionConfig) -> tuple[np.ndarray, np.ndarray] | None:
    """Arm joints (n_arm,) that put the camera in front of the handle ``X_WH`` (its face normal
    is +z) from the base where it stands, and the camera pose X_WC they give; None when no tried
    distance is reachable and collision-free (along the joint path from ``q_now`` too)."""
    X_CE = invert(robot.camera_pose(np.zeros(3), robot.posture_q)) @ robot.ee_pose(np.zeros(3), robot.posture_q)
    ik = IKConfig(max_iters=150, tol_pos_m=1e-3, tol_rot_rad=1e-2, damping=0.02)
    lo, hi = robot.q_lower + config.joint_margin_rad, robot.q_upper - config.joint_margin_rad
    candidates = [(d, h) for d in config.look_distances_m for h in config.look_heights_m]
    for d, h in candidates:
        X_WC = camera_facing_handle(X_WH, d, h)
        res = solve_ik(robot, X_WC @ X_CE, base_xytheta, q_now, ik, q_posture=robot.posture_q)
        if not res.success or np.any(res.q < lo) or np.any(res.q > hi):
            continue
        if checker is not None:
            path = [q_now + s * (res.q - q_now) for s in np.linspace(0.0, 1.0, 12)]
            if any(checker.first_collision(base_xytheta, q, 0.0) for q in path):
                continue
        return res.q, robot.camera_pose(base_xytheta, res.q)
    return None


def render_capture(scene: SimScene, X_WC_true: np.ndarray, X_WC_believed: np.ndarray, config: PerceptionConfig,
                   rng: np.random.Generator, t0_s: float = 0.0) -> Capture:
    """``n_frames`` frames from the true camera pose, labelled with the believed one."""
    sim = replace(config.sim, render_color="full")
    X_true = np.repeat(np.asarray(X_WC_true, dtype=float)[None], config.n_frames, axis=0)
    frames = render_scene(scene, X_true, sim, rng)  # one ray cast, n_frames noise draws
    X = np.repeat(np.asarray(X_WC_believed, dtype=float)[None], config.n_frames, axis=0)
    return capture_from_arrays({
        "color": np.stack([f.color for f in frames]), "depth": np.stack([f.depth for f in frames]),
        "depth_scale": sim.depth_scale_m, "K": sim.K, "X_WC": X,
        "timestamp": t0_s + np.arange(config.n_frames) / config.frame_rate_hz})


# the MuJoCo renderer of the world each thread renders now: a worker runs one trial at a time, and
# a new world's renderer frees the last one's GL context at once (not whenever the world is
# collected). Per thread: an EGL context current in one thread cannot be made current in another
# (EGL_BAD_ACCESS), and the service runs trials in threads beside the caller's own.
_LIVE_CAMERA = threading.local()


def world_camera(world, scene: SimScene, sim: SimConfig):
    """The :class:`pipeline.physics.render.WorldCamera` of ``world`` (a PhysicsWorld) at
    ``sim``'s image size, coloured like ``scene`` (made on first use; the previous world's closed)."""
    from pipeline.physics.render import WorldCamera

    live = _LIVE_CAMERA
    ref, camera = getattr(live, "world", None), getattr(live, "camera", None)
    owner = ref() if ref is not None else None
    if owner is not world or camera is None or (camera.width, camera.height) != (sim.image_width, sim.image_height):
        if camera is not None:
            camera.close()
            live.camera = None
        camera = WorldCamera(world.model, sim.image_width, sim.image_height)
        camera.set_appearance(scene.materials, scene.params.face)
        live.world, live.camera = weakref.ref(world), camera
    return camera


def render_capture_mujoco(world, scene: SimScene, X_WC_true: np.ndarray, X_WC_believed: np.ndarray,
                          config: PerceptionConfig, rng: np.random.Generator, t0_s: float = 0.0) -> Capture:
    """``n_frames`` frames of the physics ``world`` as it is now, rendered by MuJoCo from the true
    camera pose and labelled with the believed one; ``scene`` (the ray-cast scene of the same
    door) gives the colours and the sensor's per-scene draws. One rasterisation, n_frames noise
    draws (the camera is held still), as :func:`render_capture`."""
    sim = replace(config.sim, render_color="full")
    dressing = getattr(world, "dressing", None)
    if dressing is not None and dressing.glossy and scene.sensor is not None and not scene.sensor.glossy_leaf:
        # a lacquered leaf mirrors the projector back: the sensor's specular hole on it (pipeline.sim.sensor)
        scene = replace(scene, sensor=replace(scene.sensor, glossy_leaf=True))
    view = world_camera(world, scene, sim).render(world.data, X_WC_true, sim.K)
    dirs = camera_rays(sim.image_width, sim.image_height, sim.K)
    clean = view.color.reshape(-1, 3).astype(np.float32)
    X_true = np.asarray(X_WC_true, dtype=float)
    geometry = sensor_geometry(view.depth_m, sim)
    frames = [apply_sensor_model(scene, X_true, sim, view.depth_m, view.part, dirs, clean, rng, geometry)
              for _ in range(config.n_frames)]
    X = np.repeat(np.asarray(X_WC_believed, dtype=float)[None], config.n_frames, axis=0)
    return capture_from_arrays({
        "color": np.stack([c for _, c in frames]), "depth": np.stack([d for d, _ in frames]),
        "depth_scale": sim.depth_scale_m, "K": sim.K, "X_WC": X,
        "timestamp": t0_s + np.arange(config.n_frames) / config.frame_rate_hz})


def estimate_handle(capture: Capture, prior: DoorSpec, detector, config: PerceptionConfig) -> HandleEstimate:
    """The handle estimate from a capture with the a-priori door as the map (never raises on a
    failed estimate: ``found`` says)."""
    return detect_handle(capture, prior, detector, config.detect)
