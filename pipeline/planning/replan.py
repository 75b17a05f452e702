"""Replanning (the paper's rule): when a new handle estimate moves more than ξ under
``se3_distance`` from the one the plan was built on, rebuild T from the robot's current state
(the waypoint at ``t_now``: its base pose and arm joints) toward the corrected door.
"""

from __future__ import annotations

import numpy as np

from pipeline.geometry.se3 import invert, make_transform, needs_replan, rot_z
from pipeline.io.door_spec import DoorSpec
from pipeline.io.ros_map import OccupancyMap
from pipeline.planning.door_plan import PlanConfig, PlanResult, Waypoint, plan_door_opening
from pipeline.robot.model import RobotModel

__all__ = ["state_at", "corrected_door", "upright_handle_pose", "replan_if_needed"]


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
    now = state_at(plan, t_now)
    if now.phase not in ("approach", "pre_grasp"):
        return PlanResult(ok=False, reason=f"replan requested during '{now.phase}': the hand already holds the "
                                           "handle, the plan stays", face=plan.face, handle_type=plan.handle_type)
    new_door = corrected_door(door, X_WH_planned, X_WH_new)
    base = now.base_xytheta if base_now is None else np.asarray(base_now, dtype=float)
    q = now.a if q_now is None else np.asarray(q_now, dtype=float)
    return plan_door_opening(new_door, face or plan.face, robot, occupancy, base, q, config)
