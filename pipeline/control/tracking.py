"""Closed-loop simulation of the mecanum base tracking a planar path with per-wheel PID.

Two loops, both the paper's PID law (Eq. 1, ``pipeline.control.pid``):
outer, at the control rate, pose error in W -> body twist (feed-forward path velocity plus PID
correction) -> wheel-speed setpoints by inverse kinematics, saturated uniformly at the wheels'
speed limit; inner, per wheel, speed error -> motor command |u| <= 1 with anti-windup.
Plant: first-order motor lag (time constant, no-load speed at full command), multiplicative
wheel slip noise on each wheel's ground speed and encoder noise, both seeded; the base moves by
the forward kinematics of the slipping wheels.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.control.mecanum import MecanumConfig, fk_matrix, forward_kinematics, ik_matrix, saturate_wheel_speeds
from pipeline.control.pid import PidConfig, pid_init, pid_step

__all__ = ["TrackConfig", "TrackResult", "track_path", "wheel_odometry", "wrap_angle", "MecanumDrive", "DriveStep"]


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles [rad] wrapped into [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


@dataclass(frozen=True)
class TrackConfig:
    """Controller and plant of :func:`track_path`.

    wheel_pid: per-wheel speed loop, error [rad/s] -> command [-1, 1]. position_pid: pose loop,
    error [m] -> correction [m/s] (u_max caps it). heading_pid: error [rad] -> correction [rad/s].
    control_period_s [s]; motor_time_constant_s [s]; motor_no_load_speed_rad_s: wheel speed at
    full command [rad/s]; slip_std: 1-sigma relative slip of each wheel's ground speed per
    control period [-]; encoder_noise_rad_s: 1-sigma speed-measurement noise [rad/s];
    settle_s: time the final pose is held after the path ends [s]; seed for the noise.
    """

    base: MecanumConfig = field(default_factory=MecanumConfig)
    # PI zero on the motor pole (ki/kp = 1/tau): a first-order speed loop of ~60 rad/s bandwidth.
    wheel_pid: PidConfig = field(default_factory=lambda: PidConfig(
        kp=0.15, ki=3.0, kd=0.0005, u_max=1.0, anti_windup="back_calculation", derivative_filter_s=0.01))
    position_pid: PidConfig = field(default_factory=lambda: PidConfig(
        kp=4.0, ki=1.0, kd=0.0, u_max=0.5, anti_windup="clamp"))
    heading_pid: PidConfig = field(default_factory=lambda: PidConfig(
        kp=4.0, ki=1.0, kd=0.0, u_max=1.0, anti_windup="clamp"))
    control_period_s: float = 0.01
    motor_time_constant_s: float = 0.05
    motor_no_load_speed_rad_s: float = 20.0
    slip_std: float = 0.02
    encoder_noise_rad_s: float = 0.05
    settle_s: float = 0.5
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("control_period_s", "motor_time_constant_s", "motor_no_load_speed_rad_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: expected > 0, got {getattr(self, name)!r}")
        for name in ("slip_std", "encoder_noise_rad_s", "settle_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name}: expected >= 0, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class TrackResult:
    """Time series at the control rate, K samples.

    t_s (K,); pose_xytheta (K, 3) true base pose in W; reference_xytheta (K, 3);
    wheel_setpoint_rad_s (K, 4), wheel_speed_rad_s (K, 4) (true), command (K, 4) in [-1, 1];
    position_error_m (K,), heading_error_rad (K,) (|reference - pose|).
    """

    t_s: np.ndarray
    pose_xytheta: np.ndarray
    reference_xytheta: np.ndarray
    wheel_setpoint_rad_s: np.ndarray
    wheel_speed_rad_s: np.ndarray
    command: np.ndarray
    position_error_m: np.ndarray
    heading_error_rad: np.ndarray

    @property
    def max_position_error_m(self) -> float:
        return float(self.position_error_m.max())

    @property
    def rms_position_error_m(self) -> float:
        return float(np.sqrt(np.mean(self.position_error_m ** 2)))

    @property
    def final_position_error_m(self) -> float:
        return float(self.position_error_m[-1])

    @property
    def max_heading_error_rad(self) -> float:
        return float(self.heading_error_rad.max())

    @property
    def saturated_fraction(self) -> float:
        """Share of (sample, wheel) pairs whose command sat at the limit."""
        return float(np.mean(np.abs(self.command) >= 1.0 - 1e-9))

    def summary(self) -> dict:
        return {"max_position_error_m": self.max_position_error_m, "rms_position_error_m": self.rms_position_error_m,
                "final_position_error_m": self.final_position_error_m,
                "max_heading_error_rad": self.max_heading_error_rad, "saturated_fraction": self.saturated_fraction}


@dataclass(frozen=True)
class DriveStep:
    """One control period of :class:`MecanumDrive`. setpoint_rad_s (4,) wheel-speed setpoints;
    command (4,) motor commands in [-1, 1]; wheel_speed_rad_s (4,) the wheels' speed after the
    period; measured_rad_s (4,) what the encoders read; ground_twist_M (3,) the body twist the
    slipping wheels give the base over the period [m/s, m/s, rad/s] in M."""

    setpoint_rad_s: np.ndarray
    command: np.ndarray
    wheel_speed_rad_s: np.ndarray
    measured_rad_s: np.ndarray
    ground_twist_M: np.ndarray


class MecanumDrive:
    """The base's controller and wheel plant, one control period per :meth:`step`: pose error in W
    -> feed-forward twist + PID correction -> wheel setpoints (IK, saturated uniformly) -> per-wheel
    speed PID -> first-order motors -> slipping wheels -> body twist (FK). Noise from ``seed``."""

    def __init__(self, config: TrackConfig = TrackConfig(), rng: np.random.Generator | None = None):
        self.config = config
        self.rng = np.random.default_rng(config.seed) if rng is None else rng
        self.wheel_speed_rad_s = np.zeros(4)
        self._wheel, self._position, self._heading = pid_init(4), pid_init(2), pid_init(1)
        self._lag = float(np.exp(-config.control_period_s / config.motor_time_constant_s))
        self._ik, self._fk = ik_matrix(config.base), fk_matrix(config.base)  # constant per base

    def step(self, reference_xytheta: np.ndarray, reference_velocity_W: np.ndarray,
             estimated_xytheta: np.ndarray) -> DriveStep:
        """Drive toward ``reference_xytheta`` (3,) moving at ``reference_velocity_W`` (3,)
        [m/s, m/s, rad/s] from where the base believes it is, ``estimated_xytheta`` (3,)."""
        return self.wheels(self.twist_M(reference_xytheta, reference_velocity_W, estimated_xytheta))

    def twist_M(self, reference_xytheta: np.ndarray, reference_velocity_W: np.ndarray,
                estimated_xytheta: np.ndarray) -> np.ndarray:
        """The controller's half: feed-forward + pose PID -> the body twist (3,) in the base frame M
        (vx, vy, ω) [m/s, m/s, rad/s], rotated into M with the believed heading."""
        c_ = self.config
        dt = c_.control_period_s
        pose = estimated_xytheta
        error_xy = reference_xytheta[:2] - pose[:2]
        error_theta = wrap_angle(reference_xytheta[2] - pose[2])
        correction_xy, _, self._position = pid_step(c_.position_pid, self._position, error_xy, dt)
        correction_theta, _, self._heading = pid_step(c_.heading_pid, self._heading, np.array([error_theta]), dt)
        v_W = reference_velocity_W[:2] + correction_xy
        c, s = np.cos(pose[2]), np.sin(pose[2])
        return np.array([c * v_W[0] + s * v_W[1], -s * v_W[0] + c * v_W[1],
                         reference_velocity_W[2] + correction_theta[0]])

    def wheels(self, twist_M: np.ndarray) -> DriveStep:
        """The base driver's half: a body twist (3,) in M -> wheel setpoints (IK, saturated
        uniformly) -> per-wheel speed PID -> first-order motors -> slipping wheels -> the twist
        the ground sees (FK)."""
        c_ = self.config
        dt = c_.control_period_s
        setpoint = saturate_wheel_speeds(self._ik @ twist_M, c_.base.max_wheel_speed_rad_s)
        measured = self.wheel_speed_rad_s + c_.encoder_noise_rad_s * self.rng.standard_normal(4)
        command, _, self._wheel = pid_step(c_.wheel_pid, self._wheel, setpoint - measured, dt)
        # Plant over one period: exact first-order motor response, then slipping wheels move the base.
        self.wheel_speed_rad_s = self._lag * self.wheel_speed_rad_s + (1.0 - self._lag) * c_.motor_no_load_speed_rad_s * command
        ground_speed = self.wheel_speed_rad_s * (1.0 + c_.slip_std * self.rng.standard_normal(4))
        return DriveStep(setpoint_rad_s=setpoint, command=command, wheel_speed_rad_s=self.wheel_speed_rad_s.copy(),
                         measured_rad_s=measured, ground_twist_M=self._fk @ ground_speed)


def _validate_path(path_xytheta: np.ndarray, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    path = np.asarray(path_xytheta, dtype=float)
    times = np.asarray(times, dtype=float)
    if path.ndim != 2 or path.shape[1] != 3 or len(path) < 2:
        raise ValueError(f"path_xytheta: expected (N, 3) with N >= 2, got shape {path.shape}")
    if not np.all(np.isfinite(path)):
        raise ValueError("path_xytheta: contains NaN or inf")
    if times.shape != (len(path),) or not np.all(np.isfinite(times)):
        raise ValueError(f"times: expected ({len(path)},) finite seconds, got shape {times.shape}")
    if np.any(np.diff(times) <= 0):
        raise ValueError("times: must increase strictly")
    return path, times


def track_path(path_xytheta: np.ndarray, times: np.ndarray, config: TrackConfig = TrackConfig(),
               start_xytheta: np.ndarray | None = None) -> TrackResult:
    """Track path_xytheta (N, 3) [m, m, rad] given at times (N,) [s] from start_xytheta (3,)
    (default: the path's first pose); the final pose is held for ``config.settle_s``.
    """
    path, times = _validate_path(path_xytheta, times)
    dt = config.control_period_s
    t = np.arange(times[0], times[-1] + config.settle_s + 0.5 * dt, dt)
    theta_unwrapped = np.unwrap(path[:, 2])
    reference = np.column_stack([np.interp(t, times, path[:, 0]), np.interp(t, times, path[:, 1]),
                                 np.interp(t, times, theta_unwrapped)])
    # Feed-forward: the reference's velocity over the coming period (zero once it holds still).
    ref_velocity_W = np.vstack([np.diff(reference, axis=0) / dt, np.zeros((1, 3))])

    pose = np.array(path[0] if start_xytheta is None else start_xytheta, dtype=float)
    if pose.shape != (3,) or not np.all(np.isfinite(pose)):
        raise ValueError(f"start_xytheta: expected 3 finite numbers, got {start_xytheta!r}")
    drive = MecanumDrive(config)
    n = len(t)
    poses, setpoints, speeds, commands = (np.zeros((n, 3)), np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 4)))
    for k in range(n):  # closed loop in time; every step is vectorised over wheels and axes
        poses[k] = pose
        speeds[k] = drive.wheel_speed_rad_s
        step = drive.step(reference[k], ref_velocity_W[k], pose)
        setpoints[k], commands[k] = step.setpoint_rad_s, step.command
        vx, vy, wz = step.ground_twist_M
        heading_mid = pose[2] + 0.5 * wz * dt
        cm, sm = np.cos(heading_mid), np.sin(heading_mid)
        pose = pose + dt * np.array([cm * vx - sm * vy, sm * vx + cm * vy, wz])

    position_error = np.linalg.norm(reference[:, :2] - poses[:, :2], axis=1)
    heading_error = np.abs(wrap_angle(reference[:, 2] - poses[:, 2]))
    poses[:, 2] = wrap_angle(poses[:, 2])
    reference[:, 2] = wrap_angle(reference[:, 2])
    return TrackResult(t_s=t, pose_xytheta=poses, reference_xytheta=reference, wheel_setpoint_rad_s=setpoints,
                       wheel_speed_rad_s=speeds, command=commands, position_error_m=position_error,
                       heading_error_rad=heading_error)


def wheel_odometry(result: TrackResult, config: TrackConfig = TrackConfig()) -> np.ndarray:
    """Dead-reckoned poses (K, 3) [m, m, rad] from the wheel speeds the encoders saw, started at
    the true first pose: what a base controller publishes as odometry. It drifts from the truth
    by the slip the encoders cannot see."""
    dt = config.control_period_s
    twist = forward_kinematics(result.wheel_speed_rad_s, config.base)  # (K, 3)
    odom = np.zeros((len(twist), 3))
    odom[0] = result.pose_xytheta[0]
    for k in range(1, len(twist)):  # integration in time
        vx, vy, wz = twist[k]  # speeds[k] is what moved the base from sample k-1 to k
        heading_mid = odom[k - 1, 2] + 0.5 * wz * dt
        cm, sm = np.cos(heading_mid), np.sin(heading_mid)
        odom[k] = odom[k - 1] + dt * np.array([cm * vx - sm * vy, sm * vx + cm * vy, wz])
    odom[:, 2] = wrap_angle(odom[:, 2])
    return odom
