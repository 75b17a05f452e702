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

from pipeline.control.mecanum import MecanumConfig, forward_kinematics, inverse_kinematics, saturate_wheel_speeds
from pipeline.control.pid import PidConfig, pid_init, pid_step

__all__ = ["TrackConfig", "TrackResult", "track_path", "wheel_odometry", "wrap_angle"]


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

    rng = np.random.default_rng(config.seed)
    pose = np.array(path[0] if start_xytheta is None else start_xytheta, dtype=float)
    if pose.shape != (3,) or not np.all(np.isfinite(pose)):
        raise ValueError(f"start_xytheta: expected 3 finite numbers, got {start_xytheta!r}")
    wheel_speed = np.zeros(4)
    wheel_state, position_state, heading_state = pid_init(4), pid_init(2), pid_init(1)
    lag = np.exp(-dt / config.motor_time_constant_s)

    n = len(t)
    poses, setpoints, speeds, commands = (np.zeros((n, 3)), np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 4)))
    for k in range(n):  # closed loop in time; every step is vectorised over wheels and axes
        poses[k] = pose
        speeds[k] = wheel_speed
        error_xy = reference[k, :2] - pose[:2]
        error_theta = wrap_angle(reference[k, 2] - pose[2])
        correction_xy, _, position_state = pid_step(config.position_pid, position_state, error_xy, dt)
        correction_theta, _, heading_state = pid_step(config.heading_pid, heading_state, np.array([error_theta]), dt)
        v_W = ref_velocity_W[k, :2] + correction_xy
        c, s = np.cos(pose[2]), np.sin(pose[2])
        twist_M = np.array([c * v_W[0] + s * v_W[1], -s * v_W[0] + c * v_W[1],
                            ref_velocity_W[k, 2] + correction_theta[0]])
        setpoint = saturate_wheel_speeds(inverse_kinematics(twist_M, config.base), config.base.max_wheel_speed_rad_s)
        measured = wheel_speed + config.encoder_noise_rad_s * rng.standard_normal(4)
        command, _, wheel_state = pid_step(config.wheel_pid, wheel_state, setpoint - measured, dt)
        setpoints[k], commands[k] = setpoint, command
        # Plant over one period: exact first-order motor response, then slipping wheels move the base.
        wheel_speed = lag * wheel_speed + (1.0 - lag) * config.motor_no_load_speed_rad_s * command
        ground_speed = wheel_speed * (1.0 + config.slip_std * rng.standard_normal(4))
        vx, vy, wz = forward_kinematics(ground_speed, config.base)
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
