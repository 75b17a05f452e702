"""Pre-grasp, grasp and the gripper: settle, close on the handle and judge the fingers' width;
let go and back off; the regrasp of a retry; a close look's correction applied to the plan."""

from __future__ import annotations

import numpy as np

from pipeline.execution.door_model import OnlineDoorModel
from pipeline.execution.phases.follow import follow
from pipeline.execution.phases.interrupts import Stop
from pipeline.geometry.se3 import make_transform
from pipeline.robot.kinematics import IKConfig, solve_ik

__all__ = ["grasp", "close_gripper", "open_gripper", "back_off", "stop_pressing", "regrasp", "retarget"]


def grasp(ex) -> None:
    """Pre-grasp (with a close look's correction when the trial refines), the hand into the grasp,
    settle, close; raises a stop when the fingers close on nothing."""
    c = ex.config
    follow(ex, ex.end_of("pre_grasp") or ex.tau)
    if ex._refine is not None and not ex.retries:
        correction = ex._refine(ex)
        if correction is not None:
            retarget(ex, correction)
    grasp_end = ex.end_of("grasp") or ex.tau
    follow(ex, grasp_end)
    ex.phase = "grasp"
    X_goal = ex.robot.ee_pose(ex.base_est, ex.q_cmd)
    for _ in range(int(round(c.grasp_settle_s / ex.dt))):
        if np.linalg.norm(ex.measured_hand()[:3, 3] - X_goal[:3, 3]) < c.grasp_settle_m:
            break
        ex.hold(ex.dt)
    if not close_gripper(ex):
        raise Stop("grasp missed: the gripper closed on nothing", "grasp")
    ex.record.event(ex.time_s, f"grasped (fingers at {ex.state.gripper_width_m * 1e3:.0f} mm)")
    sample = ex.ref.sample(ex.tau)
    X_plan = ex.robot.ee_pose(sample.base_xytheta, sample.q)
    ex.door_model.start(ex.measured_hand(), X_plan)
    ex.admittance.reset()
    ex._last_X_ref = None


def close_gripper(ex) -> bool:
    """Close on the handle; True when the fingers stopped on something of the handle's size."""
    c = ex.config
    ex.grip_target_m, ex.grip_force = 0.0, c.grip_force_n
    width_prev, still = ex.state.gripper_width_m, 0
    for _ in range(int(round(c.grip_close_s / ex.dt))):
        ex.hold(ex.dt, ex.phase)
        width = ex.state.gripper_width_m
        still = still + 1 if abs(width - width_prev) < 1e-4 else 0
        width_prev = width
        if still >= 10:
            break
    held = ex.state.gripper_width_m >= c.min_grip_fraction * 2.0 * (ex.handle.radius or 0.01)
    ex.holding = held
    return held


def open_gripper(ex) -> None:
    ex.holding = False
    ex.grip_target_m = ex.io.gripper_stroke_m
    ex.hold(ex.config.grip_open_s, ex.phase)


def back_off(ex, distance_m: float) -> None:
    """Move the hand straight back along its approach axis (E's −z) by ``distance_m``."""
    X0 = ex.measured_hand()
    n = max(1, int(np.ceil(distance_m / 0.1 / ex.dt)))  # at 0.1 m/s
    for k in range(1, n + 1):
        X = X0 @ make_transform(None, [0.0, 0.0, -distance_m * k / n])
        ex._tick(ex._solve(X, ex.q_cmd), ex.base_ref, np.zeros(3))


def stop_pressing(ex) -> None:
    """Before the fingers open: the arm's targets where the encoders say it is, so a hand that
    pushed or pulled against a leaf that did not give lets go of that force (holding off: a slip
    now is no news)."""
    ex.q_cmd, ex.holding = ex.read_q(), False


def regrasp(ex) -> None:
    stop_pressing(ex)
    open_gripper(ex)
    back_off(ex, ex.config.backoff_m)
    start = ex.ref.phase_span("grasp")[0]
    ex.joint_move(ex.ref.sample(start).q, "pre_grasp")
    ex.tau = start
    ex.door_model = OnlineDoorModel(ex.planned_door, ex.config.door_model)
    ex.admittance.reset()


def retarget(ex, correction: np.ndarray) -> None:
    """Apply a close look's correction to the rest of the plan (grasp onward, the base not
    moved) and bring the hand to the corrected pre-grasp pose."""
    ex.pre_correction = np.asarray(correction, dtype=float)
    sample = ex.ref.sample(ex.tau)
    X_pre = ex.pre_correction @ ex.robot.ee_pose(sample.base_xytheta, sample.q)
    res = solve_ik(ex.robot, X_pre, ex.base_est, ex.q_cmd,
                   IKConfig(max_iters=80, tol_pos_m=1e-4, tol_rot_rad=1e-3, damping=0.01), q_posture=sample.q)
    if not res.success:
        ex.pre_correction = np.eye(4)
        ex.record.event(ex.time_s, "refine: the corrected pre-grasp is out of reach; kept the plan")
        return
    ex.joint_move(res.q, "pre_grasp")
    ex.hold(0.2, "pre_grasp")
