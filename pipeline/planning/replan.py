"""Replanning (the paper's rule): when a new handle estimate moves more than ξ under
``se3_distance`` from the one the plan was built on, rebuild T from the robot's current state
(the waypoint at ``t_now``: its base pose and arm joints) toward the corrected door.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from pipeline.geometry.se3 import invert, make_transform, needs_replan, rot_z
from pipeline.io.door_spec import DoorSpec
from pipeline.io.ros_map import OccupancyMap
from pipeline.planning.door_plan import PlanConfig, PlanResult, Waypoint, plan_door_opening
from pipeline.robot.model import RobotModel

__all__ = ["state_at", "corrected_door", "upright_handle_pose", "door_on_estimate", "replan_for_door",
           "replan_if_needed"]


def state_at(plan: PlanResult, t_now: float) -> Waypoint:
    """The last waypoint at or before ``t_now`` [s] (the first one before the plan starts)."""
    if not plan.waypoints:
        raise ValueError("plan: has no waypoints")
    times = np.array([w.t for w in plan.waypoints])
    i = int(np.searchsorted(times, float(t_now), side="right")) - 1
    return plan.waypoints[max(i, 0)]


def corrected_door(door: DoorSpec, X_WH_planned: np.ndarray, X_WH_new: np.ndarray) -> DoorSpec:
    """Move the whole door by the correction that takes the planned handle pose to the new one:
    X_WD' = X_WH_new · X_HW_planned · X_WD (the handle stays where it is on the leaf)."""
    return door.with_pose(np.asarray(X_WH_new, dtype=float) @ invert(np.asarray(X_WH_planned, dtype=float))
                          @ door.X_WD)


def upright_handle_pose(door: DoorSpec, face: str, p_WH: np.ndarray, n_W: np.ndarray) -> np.ndarray:
    """X_WH (4, 4) of the handle on ``face`` of ``door`` moved so the handle sits at the seen point
    ``p_WH`` (3,) [m] and the leaf's face looks along the seen normal ``n_W`` (3,), the hinge kept
    vertical (doors hang plumb; a camera fixes the normal well but not the roll about it, and a
    roll carried from the map would swing the far hinge by centimetres). ValueError when the
    normal is nearly vertical (no door face looks that way)."""
    handle = door.handle_on(face)
    if handle is None:
        raise ValueError(f"face: door {door.name!r} has no handle on face {face!r}")
    n = np.asarray(n_W, dtype=float).reshape(3)
    horizontal = float(np.hypot(n[0], n[1]))
    if horizontal < 0.5 * max(float(np.linalg.norm(n)), 1e-12):
        raise ValueError(f"n_W: {n.tolist()} is more than 60 deg from horizontal; not a door face normal")
    X_DH = np.asarray(handle.X_DH, dtype=float)
    n_D = handle.normal_D  # the leaf's face, not the mapped handle's own (perhaps tilted) axis
    yaw = float(np.arctan2(n[1], n[0]) - np.arctan2(n_D[1], n_D[0]))
    R_WD = rot_z(yaw)
    X_WD = make_transform(R_WD, np.asarray(p_WH, dtype=float).reshape(3) - R_WD @ X_DH[:3, 3])
    return X_WD @ X_DH


def door_on_estimate(door: DoorSpec, face: str, X_WH_seen: np.ndarray, plane_W: np.ndarray | None = None,
                     latch_distance_m: float | None = None, max_correction_m: float = 0.05,
                     max_width_correction_m: float = 0.0) -> tuple[DoorSpec, str]:
    """The door as seen: its handle at ``X_WH_seen`` (4, 4) and, where measured, the leaf's face on
    ``plane_W`` (4,) [a, b, c, d] and its latch edge ``latch_distance_m`` [m] along the leaf from
    the grasp point's foot on the face (:func:`pipeline.perception.plane.leaf_edge.latch_edge_distance`).

    The map's handle offset on the leaf (X_DH) is corrected by what was measured, so that the
    hinge and the jambs land where the leaf is, not where the map put the handle on it; a
    correction over ``max_correction_m`` [m] (more than the map can be off: a misread edge or
    plane) is not taken, except that a latch edge off by more, up to ``max_width_correction_m``
    [m], is taken as the map's leaf width being wrong: the width becomes the handle's offset from
    the hinge plus the seen distance to the latch edge (the map's hinge and handle offset kept;
    nothing near the handle shows where the hinge is). Returns the door and a note of what was
    corrected (empty: nothing was).
    """
    handle = door.handle_on(face)
    if handle is None:
        raise ValueError(f"face: door {door.name!r} has no handle on face {face!r}")
    X_WH_seen = np.asarray(X_WH_seen, dtype=float)
    X_DH = np.array(handle.X_DH, dtype=float)
    width = door.width
    notes = []
    if latch_distance_m is not None:
        x_new = door.width - float(latch_distance_m)
        dx = x_new - X_DH[0, 3]
        if abs(dx) <= max_correction_m:
            X_DH[0, 3] = x_new
            notes.append(f"handle {dx * 1e3:+.0f} mm along the leaf (latch edge seen)")
        elif abs(dx) <= max_width_correction_m:
            width = float(X_DH[0, 3] + float(latch_distance_m))
            notes.append(f"leaf width {-dx * 1e3:+.0f} mm (latch edge seen; hinge and handle kept)")
        else:
            notes.append(f"latch edge {dx * 1e3:+.0f} mm off the map refused")
    if plane_W is not None:
        plane = np.asarray(plane_W, dtype=float).reshape(4)
        norm = float(np.linalg.norm(plane[:3]))
        # the grasp point's height over the face, on the side the handle stands out to
        n_out_W = X_WH_seen[:3, :3] @ handle.X_DH[:3, :3].T @ handle.normal_D
        signed = (plane[:3] @ X_WH_seen[:3, 3] + plane[3]) / norm * float(np.sign(plane[:3] @ n_out_W) or 1.0)
        side = float(handle.normal_D[1])
        mapped = side * X_DH[1, 3] - door.thickness / 2.0  # the map's height of the grasp point over the face
        if abs(signed - mapped) <= max_correction_m:
            X_DH[1, 3] = side * (door.thickness / 2.0 + signed)
            if abs(signed - mapped) >= 5e-4:
                notes.append(f"grasp point {signed * 1e3:.0f} mm off the face, not {mapped * 1e3:.0f} (plane seen)")
        else:
            notes.append(f"grasp point {signed * 1e3:.0f} mm off the face against the map's {mapped * 1e3:.0f} "
                         "refused")
    handles = tuple(replace(h, X_DH=X_DH) if h is handle else h for h in door.handles)
    seen = replace(door, width=width, X_WD=X_WH_seen @ invert(X_DH), handles=handles)
    return seen, "; ".join(notes)


def replan_for_door(plan: PlanResult, t_now: float, new_door: DoorSpec, *, robot: RobotModel,
                    occupancy: OccupancyMap | None = None, face: str | None = None,
                    config: PlanConfig = PlanConfig(), base_now: np.ndarray | None = None,
                    q_now: np.ndarray | None = None) -> PlanResult:
    """A new plan for ``new_door`` from the robot's state (``base_now`` (3,) and ``q_now`` (n_arm,),
    else the plan's waypoint at ``t_now``); refused with a reason once the hand holds the handle."""
    now = state_at(plan, t_now)
    if now.phase not in ("approach", "pre_grasp"):
        return PlanResult(ok=False, reason=f"replan requested during '{now.phase}': the hand already holds the "
                                           "handle, the plan stays", face=plan.face, handle_type=plan.handle_type)
    base = now.base_xytheta if base_now is None else np.asarray(base_now, dtype=float)
    q = now.a if q_now is None else np.asarray(q_now, dtype=float)
    return plan_door_opening(new_door, face or plan.face, robot, occupancy, base, q, config)


def replan_if_needed(plan: PlanResult, t_now: float, X_WH_planned: np.ndarray, X_WH_new: np.ndarray, xi_m: float,
                     *, door: DoorSpec, robot: RobotModel, occupancy: OccupancyMap | None = None,
                     face: str | None = None, config: PlanConfig = PlanConfig(),
                     w_m_per_rad: float = 0.1, base_now: np.ndarray | None = None,
                     q_now: np.ndarray | None = None) -> PlanResult | None:
    """None while ``se3_distance(X_WH_planned, X_WH_new) <= xi_m``; otherwise a new plan for the
    door moved onto the new estimate, from the robot's state: ``base_now`` (3,) and ``q_now``
    (n_arm,) where an executor knows them (the robot has left the plan, e.g. to look), else the
    plan's waypoint at ``t_now``.

    Only valid before the hand touches the handle: once the grasp has begun the door's pose is
    fixed by the grasp, so a replan request then is refused with a reason.
    """
    if not needs_replan(X_WH_planned, X_WH_new, xi_m, w_m_per_rad):
        return None
    return replan_for_door(plan, t_now, corrected_door(door, X_WH_planned, X_WH_new), robot=robot,
                           occupancy=occupancy, face=face, config=config, base_now=base_now, q_now=q_now)
