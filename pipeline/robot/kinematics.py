"""Jacobian-inverse IK (the paper's method) as damped least squares, with joint limits and a
null-space posture term; the base can join as a planar joint (whole-body IK).

One step (tangent space, nv = 3 base + n_arm):
    e   = log6(X_EW(q) · X_WE*)            pose error in E [m, rad]
    J_e = -Jlog6(·) J_E(q)                 Jacobian of that error
    v   = W⁻¹ J_eᵀ (J_e W⁻¹ J_eᵀ + λ² I)⁻¹ (-e)   + (I - J⁺ J_e) k (q_posture ⊖ q)
W weighs the base against the arm; joints that sit at a limit and are pushed outward are frozen
(their column removed) and the step is solved again, so the result never leaves the limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from pipeline.robot.model import RobotModel

__all__ = ["IKConfig", "IKResult", "solve_ik", "pose_error"]


@dataclass(frozen=True)
class IKConfig:
    """max_iters: iterations; tol_pos_m [m], tol_rot_rad [rad]: convergence thresholds;
    damping: λ of the DLS [m or rad]; max_step_rad: largest tangent step per iteration [rad or m];
    posture_gain: null-space pull toward the posture per iteration [1];
    base_weight: cost of base motion relative to arm motion (W = diag(base_weight · 1₃, 1ₙ)) [1];
    move_base: include the base's (x, y, θ) as unknowns (whole-body IK); seed: unused (the solver is
    deterministic), kept for the stage convention."""

    max_iters: int = 100
    tol_pos_m: float = 1e-5
    tol_rot_rad: float = 1e-5
    damping: float = 1e-3
    max_step_rad: float = 0.4
    posture_gain: float = 0.05
    base_weight: float = 4.0
    move_base: bool = False
    seed: int = 0


@dataclass(frozen=True)
class IKResult:
    """success: converged within tolerance; base_xytheta (3,), q (n_arm,) the solution [m, rad];
    pos_error_m, rot_error_rad: residual; iterations: steps taken."""

    success: bool
    base_xytheta: np.ndarray
    q: np.ndarray
    pos_error_m: float
    rot_error_rad: float
    iterations: int


def pose_error(X_A: np.ndarray, X_B: np.ndarray) -> tuple[float, float]:
    """(‖p_A − p_B‖ [m], angle(R_Aᵀ R_B) [rad])."""
    dp = float(np.linalg.norm(X_A[:3, 3] - X_B[:3, 3]))
    c = (np.trace(X_A[:3, :3].T @ X_B[:3, :3]) - 1.0) / 2.0
    return dp, float(np.arccos(np.clip(c, -1.0, 1.0)))


def solve_ik(robot: RobotModel, X_W_target: np.ndarray, base_xytheta: np.ndarray, q_init: np.ndarray,
             config: IKConfig = IKConfig(), frame: str | None = None,
             q_posture: np.ndarray | None = None, base_posture_xytheta: np.ndarray | None = None,
             secondary=None, min_iters_secondary: int = 6) -> IKResult:
    """Bring ``frame`` (default E) to X_W_target (4, 4) from (base_xytheta, q_init).

    With ``config.move_base`` the base moves too; its posture (default: the start) enters the
    null-space term like the arm's ``q_posture`` (default: robot.posture_q).
    ``secondary(model, data, qp) -> (nv,) | None``: an extra tangent velocity (e.g. away from
    walls) applied in the task's null space, after the joint Jacobians of ``qp`` are computed;
    while it is active the solver runs at least ``min_iters_secondary`` iterations.
    """
    model, data = robot.model, robot.data
    fid = robot.ee_frame_id if frame is None else model.getFrameId(frame)
    oMdes = pin.SE3(np.asarray(X_W_target, dtype=float))
    base0, q0 = robot.check_inputs(base_xytheta, q_init)
    qp = robot.to_pin(base0, np.clip(q0, robot.q_lower, robot.q_upper))
    q_post = robot.posture_q if q_posture is None else np.asarray(q_posture, dtype=float)
    base_post = base0 if base_posture_xytheta is None else np.asarray(base_posture_xytheta, dtype=float)
    qp_post = robot.to_pin(base_post, q_post)

    nv = model.nv
    iv = robot.arm_v_index
    w_inv = np.zeros(nv)
    w_inv[iv] = 1.0
    if config.move_base:
        w_inv[:3] = 1.0 / config.base_weight
    lo, hi = robot.q_lower, robot.q_upper
    lam2 = config.damping ** 2
    eye6 = np.eye(6)
    e_p = e_r = np.inf
    it = 0
    for it in range(1, config.max_iters + 1):
        pin.computeJointJacobians(model, data, qp)  # also places the joints
        oMf = pin.updateFramePlacement(model, data, fid)
        iMd = oMf.actInv(oMdes)
        err = pin.log6(iMd).vector
        e_p, e_r = float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))
        extra = secondary(model, data, qp) if secondary is not None else None
        if e_p < config.tol_pos_m and e_r < config.tol_rot_rad and (extra is None or it > min_iters_secondary):
            it -= 1
            break
        J = pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL)
        Je = -pin.Jlog6(iMd.inverse()) @ J
        posture = config.posture_gain * pin.difference(model, qp, qp_post)
        if extra is not None:
            posture = posture + extra
        q_arm = qp[robot._idx_q]
        active = w_inv.copy()
        for _ in range(3):  # freeze joints that the step would push through a limit
            JW = Je * active
            A = JW @ Je.T + lam2 * eye6
            v = -JW.T @ np.linalg.solve(A, err)
            # posture in the exact null space of the weighted task (an undamped projector, so the
            # posture never pulls the hand off the target): W^½ (I − J_s⁺ J_s) W^½ posture
            sq = np.sqrt(active)
            Js = Je * sq
            y = sq * posture
            v += sq * (y - Js.T @ np.linalg.solve(Js @ Js.T + 1e-9 * eye6, Js @ y))
            n = np.max(np.abs(v))
            if n > config.max_step_rad:
                v *= config.max_step_rad / n
            q_next = q_arm + v[iv]
            blocked = ((q_next < lo) & (v[iv] < 0)) | ((q_next > hi) & (v[iv] > 0))
            blocked &= active[iv] > 0
            if not np.any(blocked):
                break
            active[iv[blocked]] = 0.0
        qp = pin.integrate(model, qp, v)
        qp[robot._idx_q] = np.minimum(np.maximum(qp[robot._idx_q], lo), hi)  # np.clip's values, per iteration
    base, q = robot.from_pin(qp)
    # final residual measured on the returned configuration
    pin.forwardKinematics(model, data, qp)
    X = pin.updateFramePlacement(model, data, fid).homogeneous
    e_p, e_r = pose_error(X, oMdes.homogeneous)
    ok = e_p < max(config.tol_pos_m, 1e-12) * 1.5 and e_r < config.tol_rot_rad * 1.5
    return IKResult(success=bool(ok), base_xytheta=base, q=q, pos_error_m=e_p, rot_error_rad=e_r, iterations=it)
