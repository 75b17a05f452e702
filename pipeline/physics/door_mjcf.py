"""The door for MuJoCo: a leaf on a hinge with damping, dry friction, an optional closer and stops,
jointed handles with return springs, a latch, the frame, and the map's walls near the door.

Bodies (all built from the door spec, so physics and planner agree on the geometry):
- ``door_frame`` at X_WD (static); its child ``leaf`` turns on ``door_hinge`` about D's z, the
  joint's positive direction being the opening one for either swing; range [0, open stop]: the
  lower limit is the door stop on the closed side;
- per face, the handle: a lever on a hinge at its spindle (positive = the planner's turn, free end
  down) and a knob on a hinge about its axis, both with a preloaded return spring and a stop at
  the end of their travel; a push bar on a short slide toward the leaf with a spring; a pull bar
  rigid on the leaf;
- the latch: a joint equality holding ``door_hinge`` at 0, switched by
  :class:`pipeline.physics.world.PhysicsWorld`; with the standard profile its bolt's friction
  binds the handle under load (:mod:`pipeline.physics.door_mechanics`), a locked latch bolt
  leaves the handle only its play;
- walls: the occupancy map's occupied cells near the door (the doorway band cleared, as in the
  planner) extruded to boxes; the frame's jambs (the planner's own, from the door spec) and head.
Handle shapes follow ``pipeline.sim.scene.handle_mesh`` (the renderer's) in the grasp frame H.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from pipeline.geometry.se3 import rotation_to_quat_wxyz
from pipeline.io.door_spec import DoorSpec, HandleSpec
from pipeline.io.ros_map import OccupancyMap
from pipeline.physics.dynamics import DoorDynamics
from pipeline.physics.robot_mjcf import ENV_CONTYPE, ROBOT_CONTYPE
from pipeline.planning.world import PlanningWorld, WorldConfig, jamb_boxes_W

__all__ = ["DoorPhysicsConfig", "add_door", "add_walls", "handle_joint_name", "LATCH", "HINGE"]

HINGE = "door_hinge"
LATCH = "latch"
_BOX, _CAPSULE, _SPHERE = mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_SPHERE


@dataclass(frozen=True)
class DoorPhysicsConfig:
    """wall_height_m: extrusion of occupied cells [m]; wall_window_m: walls within this distance
    of the door and the robot's start are kept [m]; handle_mass_kg [kg]; handle_friction: the
    handles' sliding friction [1]; stop_solref: (time constant [s], damping ratio) of the stops
    and the latch."""

    wall_height_m: float = 2.5
    wall_window_m: float = 3.0
    handle_mass_kg: float = 0.3
    handle_friction: float = 0.8
    stop_solref: tuple[float, float] = (0.005, 1.0)


def handle_joint_name(face: str) -> str:
    return f"handle_{'pos' if face == '+y' else 'neg'}"


def _env_geom(body: mujoco.MjsBody, name: str, gtype, size, pos, quat=None, fromto=None, mass=0.0,
              rgba=(0.7, 0.7, 0.7, 1.0), friction: float = 0.8) -> mujoco.MjsGeom:
    g = body.add_geom(name=name, type=gtype, size=list(size), rgba=list(rgba))
    if fromto is not None:
        g.fromto = list(fromto)
    else:
        g.pos = list(pos)
        if quat is not None:
            g.quat = list(quat)
    g.contype, g.conaffinity = ENV_CONTYPE, ROBOT_CONTYPE
    g.friction = [friction, 0.005, 0.0001]
    if mass > 0:
        g.mass = mass
    return g


def _handle_geoms(body: mujoco.MjsBody, handle: HandleSpec, tag: str, config: DoorPhysicsConfig) -> None:
    """The handle's collision shapes in its body frame, which is the grasp frame H."""
    s, r, L = handle.standoff or 0.05, handle.radius or 0.01, handle.length or 0.0
    m, f = config.handle_mass_kg, config.handle_friction
    metal = (0.75, 0.75, 0.78, 1.0)
    if handle.type == "lever":
        _env_geom(body, f"{tag}_neck", _CAPSULE, [1.1 * r], None, fromto=[-L / 2, 0, -s + 1.1 * r, -L / 2, 0, 0],
                  mass=0.3 * m, rgba=metal, friction=f)
        _env_geom(body, f"{tag}_grip", _CAPSULE, [r], None, fromto=[-L / 2, 0, 0, L / 2 - r, 0, 0], mass=0.7 * m,
                  rgba=metal, friction=f)
    elif handle.type == "knob":
        _env_geom(body, f"{tag}_neck", _CAPSULE, [0.35 * r], None, fromto=[0, 0, -s + 0.35 * r, 0, 0, -0.5 * r],
                  mass=0.2 * m, rgba=metal, friction=f)
        _env_geom(body, f"{tag}_grip", _SPHERE, [r], [0, 0, 0], mass=0.8 * m, rgba=metal, friction=f)
    else:
        _env_geom(body, f"{tag}_grip", _CAPSULE, [r], None, fromto=[-L / 2 + r, 0, 0, L / 2 - r, 0, 0],
                  mass=0.7 * m, rgba=metal, friction=f)
        inset = min(0.04, 0.2 * L)
        for k, x in enumerate((-L / 2 + inset, L / 2 - inset)):
            _env_geom(body, f"{tag}_post{k}", _CAPSULE, [0.8 * r], None, fromto=[x, 0, -s + 0.8 * r, x, 0, 0],
                      mass=0.15 * m, rgba=metal, friction=f)


def _lever_sign(handle: HandleSpec) -> float:
    """+1 or -1: the sense about H's z that takes a lever's free end down (as the planner turns it)."""
    return 1.0 if np.asarray(handle.X_DH)[2, 1] <= 0.0 else -1.0


def _add_handle(leaf: mujoco.MjsBody, handle: HandleSpec, dyn: DoorDynamics, config: DoorPhysicsConfig) -> None:
    X_DH = np.asarray(handle.X_DH, dtype=float)
    tag = handle_joint_name(handle.face)
    body = leaf.add_body(name=f"{tag}_body", pos=list(X_DH[:3, 3]), quat=list(rotation_to_quat_wxyz(X_DH[:3, :3])))
    _handle_geoms(body, handle, tag, config)
    if handle.type == "pull_bar":
        return  # rigid on the leaf
    travel, k, preload = dyn.handle_travel, dyn.handle_spring_stiffness, dyn.handle_spring_preload
    if handle.type == "push_bar":
        joint = body.add_joint(name=tag, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0.0, 0.0, -1.0])
    else:
        axis_sign = _lever_sign(handle) if handle.type == "lever" else 1.0
        pivot = [-(handle.length or 0.0) / 2.0, 0.0, 0.0] if handle.type == "lever" else [0.0, 0.0, 0.0]
        joint = body.add_joint(name=tag, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0.0, 0.0, axis_sign], pos=pivot)
    # a locked latch bolt: the handle moves only through its play (5 % of its travel), short of the release
    joint.range = [0.0, 0.05 * travel if dyn.locked and dyn.lock_type == 1 else travel]
    joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
    joint.solref_limit = list(config.stop_solref)
    # spring torque -k (q - springref) with springref < 0 gives the preload at rest
    k_eff = max(k, 1e-6)
    joint.stiffness = [k_eff, 0.0, 0.0]
    joint.springref = -preload / k_eff
    joint.damping = [0.02 if handle.type != "push_bar" else 2.0, 0.0, 0.0]
    joint.armature = 1e-4 if handle.type != "push_bar" else 0.01


def add_door(spec: mujoco.MjSpec, door: DoorSpec, dyn: DoorDynamics,
             config: DoorPhysicsConfig = DoorPhysicsConfig()) -> None:
    """Add leaf, handles, frame and latch of ``door`` (dynamics ``dyn``) to ``spec``'s world."""
    for handle in door.handles:
        if handle.type == "flush":
            raise ValueError(f"door {door.name!r}: its {handle.face} handle is flush (in the leaf plane); the physics "
                             f"model has grips for levers, knobs and bars only, and the planner does not open flush "
                             f"handles")
    X_WD = np.asarray(door.X_WD, dtype=float)
    frame = spec.worldbody.add_body(name="door_frame", pos=list(X_WD[:3, 3]),
                                    quat=list(rotation_to_quat_wxyz(X_WD[:3, :3])))
    w, t, h = door.width, door.thickness, door.height
    leaf = frame.add_body(name="leaf")
    hinge = leaf.add_joint(name=HINGE, type=mujoco.mjtJoint.mjJNT_HINGE,
                           axis=[0.0, 0.0, 1.0 if door.swing == "ccw" else -1.0])
    hinge.range = [0.0, dyn.open_stop_rad]
    hinge.limited = mujoco.mjtLimited.mjLIMITED_TRUE
    hinge.solref_limit = list(config.stop_solref)
    hinge.damping = [dyn.hinge_damping_nms, 0.0, 0.0]
    hinge.frictionloss = dyn.hinge_friction_nm
    if dyn.closer_preload_nm > 0:
        k = dyn.closer_stiffness_nm_per_rad
        hinge.stiffness = [k, 0.0, 0.0]
        hinge.springref = -dyn.closer_preload_nm / k
    _env_geom(leaf, "leaf_panel", _BOX, [w / 2, t / 2, h / 2], [w / 2, 0.0, h / 2], mass=dyn.leaf_mass_kg,
              rgba=(0.6, 0.45, 0.3, 1.0))
    for handle in door.handles:
        _add_handle(leaf, handle, dyn, config)
    latch = spec.add_equality(name=LATCH, type=mujoco.mjtEq.mjEQ_JOINT, name1=HINGE)
    latch.data = np.zeros(latch.data.shape)
    latch.solref = list(config.stop_solref)

    # frame: the planner's jambs (the same boxes) and a head above the leaf; environment only
    X_DW = np.linalg.inv(X_WD)
    for name, X_WJ, size in jamb_boxes_W(door, WorldConfig()):
        X_DJ = X_DW @ X_WJ
        _env_geom(frame, name, _BOX, [size[0] / 2, size[1] / 2, size[2] / 2], X_DJ[:3, 3],
                  quat=rotation_to_quat_wxyz(X_DJ[:3, :3]))
    jw, g = WorldConfig().jamb_width_m, WorldConfig().jamb_gap_m
    depth = max(WorldConfig().jamb_depth_m, t + 0.02) / 2.0
    _env_geom(frame, "frame_head", _BOX, [w / 2 + g + jw, depth, jw / 2], [w / 2, 0.0, h + g + jw / 2])


def add_walls(spec: mujoco.MjSpec, door: DoorSpec, occupancy: OccupancyMap | None, start_xy: np.ndarray,
              config: DoorPhysicsConfig = DoorPhysicsConfig()) -> int:
    """Extrude the map's walls near the door (and the robot's start) into static boxes, with the
    planner's own wall extraction (doorway band cleared). Returns the number of boxes."""
    if occupancy is None:
        return 0
    world = PlanningWorld(door, occupancy, start_xy, WorldConfig(wall_height_m=config.wall_height_m,
                                                                 window_margin_m=config.wall_window_m,
                                                                 doorway_carve_inset_m=0.0))
    rects = world.wall_rectangles()
    for k, quad in enumerate(rects):
        ex, ey = quad[1] - quad[0], quad[3] - quad[0]
        centre = quad.mean(axis=0)
        yaw = float(np.arctan2(ex[1], ex[0]))
        quat = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        _env_geom(spec.worldbody, f"wall_{k}", _BOX,
                  [np.linalg.norm(ex) / 2, np.linalg.norm(ey) / 2, config.wall_height_m / 2],
                  [centre[0], centre[1], config.wall_height_m / 2], quat=quat, rgba=(0.85, 0.85, 0.8, 1.0))
    return len(rects)
