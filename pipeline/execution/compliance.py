"""Wrist force/torque processing and the admittance law of compliant execution.

Wrench: the sensor reads what the flange exerts on the tool, in its frame S. The tool's own
weight (the calibrated tool load: mass and centre of mass in S, as the xArm's ``set_tcp_load``) is
removed, the sign turned to the wrench the environment exerts on the hand, the result rotated
into W and referred to the TCP, then low-pass filtered (first order).

Admittance (in contact): the commanded hand pose is the reference displaced by an offset
Δ = (Δp, Δθ) in W that yields to the measured wrench,
    D Δṗ + K Δp = F,      D_r Δθ̇ + K_r Δθ = τ,
integrated at the control rate and bounded. The gains are those of a task frame (Mason's
hybrid control, in its admittance form): stiff along the direction the reference moves in and
about the axis it turns about (the hand must push the door, turn the lever, press the bar),
soft across them, where a hinge off its assumed place or a handle off its estimate shows up as
a force. The arm's joint servos stay stiff; the compliance comes from moving their targets, as a
position-controlled arm with a wrist sensor does it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.geometry.se3 import rotation_about_axis

__all__ = ["ComplianceConfig", "WrenchFilter", "Admittance", "contact_wrench_W"]

GRAVITY_MPS2 = 9.81


@dataclass(frozen=True)
class ComplianceConfig:
    """stiffness_n_per_m [N/m], damping_ns_per_m [N·s/m]: translational admittance across the
    motion; task_stiffness_n_per_m, task_damping_ns_per_m: along it; rot_stiffness_nm_per_rad
    [N·m/rad], rot_damping_nms_per_rad [N·m·s/rad]: rotational, about axes other than the turn's;
    task_rot_stiffness_nm_per_rad, task_rot_damping_nms_per_rad: about it;
    grip_rot_stiffness_nm_per_rad, grip_rot_damping_nms_per_rad: about the grip's long axis, which a
    parallel pinch on a round handle cannot hold a torque about; max_offset_m [m],
    max_offset_rad [rad]: bounds of the offset; deadband_n [N], deadband_nm [N·m]: wrench
    below this is ignored (sensor noise); filter_time_s: low-pass time constant of the wrench [s]."""

    stiffness_n_per_m: float = 250.0
    damping_ns_per_m: float = 250.0
    task_stiffness_n_per_m: float = 3000.0
    task_damping_ns_per_m: float = 300.0
    rot_stiffness_nm_per_rad: float = 6.0
    rot_damping_nms_per_rad: float = 12.0
    task_rot_stiffness_nm_per_rad: float = 40.0
    task_rot_damping_nms_per_rad: float = 8.0
    grip_rot_stiffness_nm_per_rad: float = 0.5
    grip_rot_damping_nms_per_rad: float = 1.0
    max_offset_m: float = 0.08
    max_offset_rad: float = 0.6
    deadband_n: float = 1.0
    deadband_nm: float = 0.08
    filter_time_s: float = 0.02

    def __post_init__(self) -> None:
        for name in ("stiffness_n_per_m", "damping_ns_per_m", "task_stiffness_n_per_m", "task_damping_ns_per_m",
                     "rot_stiffness_nm_per_rad", "rot_damping_nms_per_rad", "task_rot_stiffness_nm_per_rad",
                     "task_rot_damping_nms_per_rad", "grip_rot_stiffness_nm_per_rad", "grip_rot_damping_nms_per_rad",
                     "max_offset_m", "max_offset_rad"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: expected > 0, got {getattr(self, name)!r}")


def contact_wrench_W(force_S: np.ndarray, torque_S: np.ndarray, X_WS: np.ndarray, p_WE: np.ndarray,
                     tool_mass_kg: float, tool_com_S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The wrench the environment exerts on the hand: force (3,) [N] in W and torque (3,) [N·m]
    about the TCP ``p_WE`` (3,), from a sensor reading (flange on tool, in S at pose X_WS)."""
    R_WS = X_WS[:3, :3]
    weight_S = R_WS[2] * (-GRAVITY_MPS2 * tool_mass_kg)  # R_WSᵀ (0, 0, −m g)
    # static balance: f_flange + weight + f_env = 0, torques about S likewise
    f_env_S = -(np.asarray(force_S) + weight_S)
    t_env_S = -(np.asarray(torque_S) + _cross(tool_com_S, weight_S))
    f_W = R_WS @ f_env_S
    t_W_at_S = R_WS @ t_env_S
    return f_W, t_W_at_S + _cross(X_WS[:3, 3] - p_WE, f_W)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b for 3-vectors (np.cross costs ~20 µs of dispatch per call, at 100 Hz in the loop)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _deadband(v: np.ndarray, band: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return np.zeros(3) if n <= band else v * (1.0 - band / n)


class WrenchFilter:
    """First-order low-pass of the contact wrench (force, torque)."""

    def __init__(self, time_constant_s: float, dt_s: float):
        self.alpha = 1.0 if time_constant_s <= 0 else float(dt_s / (time_constant_s + dt_s))
        self.force, self.torque = np.zeros(3), np.zeros(3)

    def update(self, force: np.ndarray, torque: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.force = self.force + self.alpha * (force - self.force)
        self.torque = self.torque + self.alpha * (torque - self.torque)
        return self.force, self.torque


def _first_order(x: np.ndarray, u: np.ndarray, axes: list[tuple[np.ndarray, tuple[float, float]]],
                 soft: tuple[float, float], dt_s: float) -> np.ndarray:
    """Exact one-period step of D ẋ + K x = u (stable at any gain), with (K, D) given per unit axis
    in ``axes`` (each orthogonalised against the ones before) and ``soft`` in the remaining
    directions."""
    def step(x_, u_, k, d):
        a = np.exp(-dt_s * k / d)
        return a * x_ + (1.0 - a) * u_ / k

    out = np.zeros(3)
    rest_x, rest_u = np.asarray(x, dtype=float).copy(), np.asarray(u, dtype=float).copy()
    done: list[np.ndarray] = []
    for axis, (k, d) in axes:
        a = np.asarray(axis, dtype=float)
        for b in done:
            a = a - (a @ b) * b
        n = float(np.linalg.norm(a))
        if n < 1e-6:
            continue
        a = a / n
        done.append(a)
        xa, ua = (rest_x @ a) * a, (rest_u @ a) * a
        rest_x, rest_u = rest_x - xa, rest_u - ua
        out += step(xa, ua, k, d)
    return out + step(rest_x, rest_u, *soft)


class Admittance:
    """The offset Δ = (Δp (3,) [m], Δθ (3,) [rad], a rotation vector) in W (see module doc)."""

    def __init__(self, config: ComplianceConfig):
        self.config = config
        self.dp, self.dtheta = np.zeros(3), np.zeros(3)

    def reset(self) -> None:
        self.dp, self.dtheta = np.zeros(3), np.zeros(3)

    def update(self, force_W: np.ndarray, torque_W: np.ndarray, dt_s: float, motion_dir_W: np.ndarray | None = None,
               turn_axis_W: np.ndarray | None = None, grip_axis_W: np.ndarray | None = None) -> None:
        """One period: the offset yields to the wrench, stiffly along the unit ``motion_dir_W``
        (3,) (or along each row of a (k, 3) array of them) and about the unit ``turn_axis_W`` (3,),
        and freely about ``grip_axis_W`` (3,), the axis a pinch cannot hold a torque about (None: soft)."""
        c = self.config
        f = _deadband(np.asarray(force_W, dtype=float), c.deadband_n)
        t = _deadband(np.asarray(torque_W, dtype=float), c.deadband_nm)
        soft_t, soft_r = (c.stiffness_n_per_m, c.damping_ns_per_m), (c.rot_stiffness_nm_per_rad, c.rot_damping_nms_per_rad)
        task = (c.task_stiffness_n_per_m, c.task_damping_ns_per_m)
        along = [] if motion_dir_W is None else [(a, task) for a in np.reshape(motion_dir_W, (-1, 3))]
        about = [] if turn_axis_W is None else [(turn_axis_W, (c.task_rot_stiffness_nm_per_rad,
                                                               c.task_rot_damping_nms_per_rad))]
        if grip_axis_W is not None:
            about.append((grip_axis_W, (c.grip_rot_stiffness_nm_per_rad, c.grip_rot_damping_nms_per_rad)))
        self.dp = _first_order(self.dp, f, along, soft_t, dt_s)
        self.dtheta = _first_order(self.dtheta, t, about, soft_r, dt_s)
        n = float(np.linalg.norm(self.dp))
        if n > c.max_offset_m:
            self.dp *= c.max_offset_m / n
        n = float(np.linalg.norm(self.dtheta))
        if n > c.max_offset_rad:
            self.dtheta *= c.max_offset_rad / n

    def apply(self, X_WE_ref: np.ndarray) -> np.ndarray:
        """The commanded hand pose: the reference displaced by Δ."""
        X = np.array(X_WE_ref, dtype=float, copy=True)
        angle = float(np.linalg.norm(self.dtheta))
        if angle > 1e-12:
            X[:3, :3] = rotation_about_axis(self.dtheta / angle, angle) @ X[:3, :3]
        X[:3, 3] += self.dp
        return X
