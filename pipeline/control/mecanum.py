"""Mecanum base kinematics: body twist (vx, vy, wz) in M <-> four wheel speeds.

Standard X-configuration (rollers at 45 deg, their axes forming an X seen from above), wheels
ordered front-left, front-right, rear-left, rear-right; positive wheel speed drives the base
forward. With r the wheel radius, lx the half wheelbase and ly the half track:

    w_fl = (vx - vy - (lx + ly) wz) / r        w_fr = (vx + vy + (lx + ly) wz) / r
    w_rl = (vx + vy - (lx + ly) wz) / r        w_rr = (vx - vy + (lx + ly) wz) / r

Forward kinematics is the least-squares inverse (the four wheels over-determine three twist
components): FK(IK(twist)) == twist, and IK(FK(w)) projects w onto the slip-free wheel speeds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["WHEEL_ORDER", "MecanumConfig", "mecanum_config_from_base", "inverse_kinematics", "forward_kinematics", "saturate_wheel_speeds",
           "ik_matrix", "fk_matrix"]

WHEEL_ORDER = ("front_left", "front_right", "rear_left", "rear_right")


@dataclass(frozen=True)
class MecanumConfig:
    """Geometry and limits of the base.

    wheel_radius_m: roller-contact radius [m]; lx_m: base centre to axle along x [m];
    ly_m: base centre to wheel mid-plane along y [m]; max_wheel_speed_rad_s: the speed the
    setpoints are saturated to [rad/s].
    """

    wheel_radius_m: float = 0.076  # defaults: the reference base (pipeline/robot/urdf/xarm7_mecanum.yaml)
    lx_m: float = 0.20
    ly_m: float = 0.20
    max_wheel_speed_rad_s: float = 15.0

    def __post_init__(self) -> None:
        for name in ("wheel_radius_m", "lx_m", "ly_m", "max_wheel_speed_rad_s"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name}: expected a positive number, got {value!r}")


def mecanum_config_from_base(base: object, max_wheel_speed_rad_s: float = 15.0) -> MecanumConfig:
    """MecanumConfig from any object with ``wheel_radius_m``, ``lx_m``, ``ly_m`` (e.g. the robot
    model's base parameters), so the controller follows the robot description."""
    try:
        return MecanumConfig(wheel_radius_m=float(base.wheel_radius_m), lx_m=float(base.lx_m),  # type: ignore[attr-defined]
                             ly_m=float(base.ly_m), max_wheel_speed_rad_s=max_wheel_speed_rad_s)  # type: ignore[attr-defined]
    except AttributeError as exc:
        raise ValueError(f"base: needs wheel_radius_m, lx_m and ly_m ({exc})") from None


def ik_matrix(config: MecanumConfig) -> np.ndarray:
    """(4, 3) J with wheel_speeds = J @ [vx, vy, wz]."""
    k = config.lx_m + config.ly_m
    return np.array([[1.0, -1.0, -k], [1.0, 1.0, k], [1.0, 1.0, -k], [1.0, -1.0, k]]) / config.wheel_radius_m


def fk_matrix(config: MecanumConfig) -> np.ndarray:
    """(3, 4) pseudo-inverse of :func:`ik_matrix`: [vx, vy, wz] = F @ wheel_speeds."""
    k = config.lx_m + config.ly_m
    r = config.wheel_radius_m
    return (r / 4.0) * np.array([[1.0, 1.0, 1.0, 1.0], [-1.0, 1.0, 1.0, -1.0], [-1 / k, 1 / k, -1 / k, 1 / k]])


def inverse_kinematics(twist_M: np.ndarray, config: MecanumConfig = MecanumConfig()) -> np.ndarray:
    """Body twist (..., 3) [m/s, m/s, rad/s] in M -> wheel speeds (..., 4) [rad/s] in WHEEL_ORDER."""
    twist_M = np.asarray(twist_M, dtype=float)
    if twist_M.shape[-1] != 3:
        raise ValueError(f"twist_M: expected (..., 3) [vx, vy, wz], got shape {twist_M.shape}")
    return twist_M @ ik_matrix(config).T


def forward_kinematics(wheel_speeds: np.ndarray, config: MecanumConfig = MecanumConfig()) -> np.ndarray:
    """Wheel speeds (..., 4) [rad/s] -> body twist (..., 3) [m/s, m/s, rad/s] in M."""
    wheel_speeds = np.asarray(wheel_speeds, dtype=float)
    if wheel_speeds.shape[-1] != 4:
        raise ValueError(f"wheel_speeds: expected (..., 4) in {WHEEL_ORDER}, got shape {wheel_speeds.shape}")
    return wheel_speeds @ fk_matrix(config).T


def saturate_wheel_speeds(wheel_speeds: np.ndarray, max_speed_rad_s: float) -> np.ndarray:
    """Scale each set of wheel speeds (..., 4) uniformly so that none exceeds ``max_speed_rad_s``.

    Uniform scaling keeps the direction of the body twist (the base slows down along its path
    instead of veering, as per-wheel clipping would make it do).
    """
    wheel_speeds = np.asarray(wheel_speeds, dtype=float)
    peak = np.max(np.abs(wheel_speeds), axis=-1, keepdims=True)
    scale = np.minimum(1.0, max_speed_rad_s / np.maximum(peak, 1e-12))
    return wheel_speeds * scale
