"""The references and task frames in contact (grasp, turn, unlatch, swing, release): the plan's
hand pose re-targeted by the online door model and turned further on a retry, the admittance's
stiff directions, and the guarded motion's clock rate."""

from __future__ import annotations

import numpy as np

from pipeline.execution.reference import CONTACT_PHASES
from pipeline.geometry.se3 import invert, make_transform, rot_z
from pipeline.planning.door_plan import handle_pose_D
from pipeline.robot.model import planar_to_transform, transform_to_planar

__all__ = ["extra_turn_W", "unlatch_task_frame", "contact_targets", "task_directions", "guarded_rate",
           "cap_base_velocity"]


def extra_turn_W(ex, sample) -> np.ndarray:
    """Left correction (4, 4) in W that turns the handle past the plan (lever, knob) or
    presses the bar further (push bar), as far as the plan's own turn has gone."""
    h = ex.handle
    if h.type in ("lever", "knob") and ex.turn_max > 0:
        beta = sample.handle_angle_rad
        extra = ex.extra_turn * beta / ex.turn_max
        if abs(extra) < 1e-9:
            return np.eye(4)
        X_DH0 = handle_pose_D(h, beta)
        X_DH1 = handle_pose_D(h, beta + extra)
    elif h.type == "push_bar" and sample.phase in ("unlatch", "swing"):
        X_DH0 = np.asarray(h.X_DH, dtype=float)
        X_DH1 = handle_pose_D(h, 0.0, ex.extra_depress)
    else:
        return np.eye(4)
    sign = 1.0 if ex.planned_door.swing == "ccw" else -1.0
    X_WL = ex.planned_door.X_WD @ make_transform(rot_z(sign * sample.door_angle_rad))
    return X_WL @ X_DH1 @ invert(X_DH0) @ invert(X_WL)


def unlatch_task_frame(ex, door_angle_rad: float) -> tuple[np.ndarray, np.ndarray | None]:
    """(stiff directions (k, 3), stiff axis (3,) or None) in W while the bolt clears the strike:
    the hand holds the leaf open against a closer, so stiff along the believed leaf's normal
    whichever way the reference moves (D's +y swung with the leaf), and holds the handle turned
    against its spring, so stiff about the handle's axis and, for a lever, along the arc its
    grip point turned on (else the spring lifts the hand and the bolt drops back)."""
    sign = 1.0 if ex.planned_door.swing == "ccw" else -1.0
    a = sign * door_angle_rad
    normal = ex.planned_door.X_WD[:3, :3] @ np.array([-np.sin(a), np.cos(a), 0.0])
    arc = ex.handle_motion_dir
    if arc is None or ex.handle.type != "lever":
        return normal[None, :], ex.handle_axis
    arc = arc - (arc @ normal) * normal
    n = float(np.linalg.norm(arc))
    if n < 0.5:  # the turn did not move the hand across the leaf's normal
        return normal[None, :], ex.handle_axis
    return np.stack([normal, arc / n]), ex.handle_axis


def contact_targets(ex, sample) -> tuple[np.ndarray, np.ndarray]:
    """(X_WE reference (4, 4), base reference (3,)) in contact."""
    X_plan = ex.robot.ee_pose(sample.base_xytheta, sample.q)
    started = ex.door_model.grasp_p_W is not None
    # before the grasp, a close look's correction; after it, the measured grasp carries it
    T, T_base = ex.door_model.corrections(sample.door_angle_rad) if started else (ex.pre_correction, np.eye(4))
    X_ref = T @ extra_turn_W(ex, sample) @ X_plan
    depth = ex.config.knob_grasp_depth_m if ex.handle.type == "knob" else ex.config.grasp_depth_m
    if sample.phase == "grasp" and depth > 0:
        start, end = ex.ref.phase_span("grasp")
        s = float(np.clip((sample.t - start) / max(end - start, 1e-9), 0.0, 1.0))
        X_ref = X_ref @ make_transform(None, [0.0, 0.0, depth * s])
    base_ref = transform_to_planar(T_base @ planar_to_transform(sample.base_xytheta))
    return X_ref, base_ref


def task_directions(ex, X_ref: np.ndarray) -> None:
    """Unit direction the hand reference moves in and axis it turns about (kept while it
    stands still), for the admittance's stiff axes."""
    prev = ex._last_X_ref
    ex._last_X_ref = X_ref
    if prev is None:
        return
    dp = X_ref[:3, 3] - prev[:3, 3]
    if np.linalg.norm(dp) > 1e-3 * ex.dt:  # moving faster than 1 mm/s
        ex.motion_dir = dp / np.linalg.norm(dp)
    R = prev[:3, :3].T @ X_ref[:3, :3]
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    if np.linalg.norm(w) > 0.01 * ex.dt:  # turning faster than 0.01 rad/s
        ex.turn_axis = prev[:3, :3] @ (w / np.linalg.norm(w))


def guarded_rate(ex, phase: str) -> float:
    if phase not in CONTACT_PHASES:
        return 1.0
    c = ex.config
    f = float(np.linalg.norm(ex.force_W))
    return float(np.clip((c.pause_force_n - f) / (c.pause_force_n - c.slow_force_n), 0.0, 1.0))


def cap_base_velocity(ex, vel: np.ndarray) -> np.ndarray:
    """Feed-forward within the base's speed limits (a re-targeted reference may jump)."""
    b = ex.robot.base
    v = np.asarray(vel, dtype=float).copy()
    n = float(np.linalg.norm(v[:2]))
    if n > b.max_linear_speed_mps:
        v[:2] *= b.max_linear_speed_mps / n
    v[2] = float(np.clip(v[2], -b.max_angular_speed_radps, b.max_angular_speed_radps))
    return v
